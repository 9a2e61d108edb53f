"""`rapins-grav map make`: a map product from an area's truth (SPEC, with its optional [map] defaults), or a global
model's grid (--model); see `cli.map`."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from rapins_grav.errors import InputError
from rapins_grav.files import check_output_file, read_text
from rapins_grav.mission.config import check_seed


_MAP_KEYS = {"resolution_arcmin", "map_error_mgal", "map_error_corr_km", "seed"}
def _finite(value, key: str, file: str | None = None, positive: bool = False, nonneg: bool = False):
    """A finite number (> 0 if `positive`, >= 0 if `nonneg`) or InputError naming `key`."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0) or (nonneg and value < 0):
        want = "a positive" if positive else ("a non-negative" if nonneg else "a")
        raise InputError(f"expected {want} finite number, got {value!r}", file=file, key=key)
    return float(value)


def _load_spec(spec: str):
    """(AreaSpec, [map] table) from a preset name or TOML path. The [map] table is taken out before the area is
    validated, so area files may carry map defaults."""
    from rapins_grav.gravity import area as area_mod

    path = area_mod.resolve_area_path(spec)
    if not path.is_file():
        return area_mod.load_area(spec), {}   # load_area raises the InputError listing the presets
    try:
        data = tomllib.loads(read_text(path, "area TOML file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc}).", file=str(path)) from None
    map_table = data.pop("map", {})
    if not isinstance(map_table, dict):
        raise InputError("expected a table.", file=str(path), key="map")
    for k, v in map_table.items():
        if k not in _MAP_KEYS:
            raise InputError(f"is not a known key (allowed: {', '.join(sorted(_MAP_KEYS))}).", file=str(path),
                             key=f"map.{k}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (k == "seed" and not isinstance(v, int)):
            raise InputError(f"expected {'an integer' if k == 'seed' else 'a number'}, got {v!r}.",
                             file=str(path), key=f"map.{k}")
        if k == "seed":
            check_seed(v, "map.seed", str(path))
        else:
            _finite(v, f"map.{k}", str(path), positive=k != "map_error_mgal", nonneg=True)
    area = area_mod.area_from_dict(data, source=str(path), default_name=path.stem)
    return area, map_table


def cmd_make_model(args) -> int:
    """`map make --model ...`: a model grid, validated before anything is computed or written."""
    import time

    from rapins_grav.gravity import models
    from rapins_grav.gravity import model_grids

    if args.spec is not None:
        raise InputError("give either SPEC (an area) or --model, not both", key="--model")
    for opt, v in (("--resolution-arcmin", args.resolution_arcmin), ("--truth-out", args.truth_out),
                   ("--map-error-mgal", args.map_error_mgal), ("--map-error-corr-km", args.map_error_corr_km),
                   ("--seed", args.seed)):
        if v is not None:
            raise InputError("applies to an area's map product (SPEC), not to --model", key=opt)
    for opt, v in (("--region", args.region), ("--spacing-arcmin", args.spacing_arcmin)):
        if v is None:
            raise InputError("is required with --model", key=opt)
    keys = {"model": "--model", "region_deg": "--region", "spacing_arcmin": "--spacing-arcmin",
            "quantity": "--quantity", "max_degree": "--max-degree", "height_m": "--height-m"}
    req = models.GridRequest(args.model, tuple(args.region), args.spacing_arcmin, args.quantity, args.max_degree,
                             args.height_m).resolved(keys=keys)
    models.provider_version(models.MODELS[req.model])
    check_output_file(args.out, "--out")
    out = Path(args.out)
    t0 = time.perf_counter()
    ds = model_grids.model_grid(req, workers=args.workers, progress=True)
    model_grids.write_model_grid(ds, out)
    v = ds["dg"].values
    print(f"wrote {out}: {ds.sizes['lat']} x {ds.sizes['lon']} nodes at {req.spacing_arcmin:g}', "
          f"{ds.attrs['model_title']} to degree {req.max_degree}, {req.quantity} on the ellipsoid"
          f"{'' if req.height_m == 0 else f' + {req.height_m:g} m'}: mean {v.mean():.2f}, std {v.std():.2f}, "
          f"min {v.min():.1f}, max {v.max():.1f} mGal; interpolation error {ds.attrs['interp_error_mgal']:.3g} "
          f"mGal; {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_make(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise InputError(f"expected a positive number of worker processes, got {args.workers}", key="--workers")
    if args.model is not None:
        return cmd_make_model(args)
    for opt, v in (("--region", args.region), ("--spacing-arcmin", args.spacing_arcmin),
                   ("--max-degree", args.max_degree), ("--workers", args.workers)):
        if v is not None:
            raise InputError("applies to --model only", key=opt)
    if args.spec is None:
        raise InputError("give SPEC (an area TOML or preset name) or --model", key="SPEC")
    _finite(args.resolution_arcmin, "--resolution-arcmin", positive=True)
    _finite(args.map_error_mgal, "--map-error-mgal", nonneg=True)
    _finite(args.map_error_corr_km, "--map-error-corr-km", positive=True)
    if args.seed is not None:
        check_seed(args.seed, "--seed")
    check_output_file(args.out, "--out")
    if args.truth_out:
        check_output_file(args.truth_out, "--truth-out")
        if Path(args.truth_out).resolve() == Path(args.out).resolve():
            raise InputError("is the same file as --out", file=args.truth_out, key="--truth-out")
    area, mt = _load_spec(args.spec)
    res = args.resolution_arcmin if args.resolution_arcmin is not None else mt.get("resolution_arcmin")
    if res is None:
        raise InputError("no map resolution: pass --resolution-arcmin or set [map] resolution_arcmin",
                         file=area.source, key="map.resolution_arcmin")
    err = args.map_error_mgal if args.map_error_mgal is not None else float(mt.get("map_error_mgal", 0.0))
    corr = args.map_error_corr_km if args.map_error_corr_km is not None else float(mt.get("map_error_corr_km", 10.0))
    seed = args.seed if args.seed is not None else int(mt.get("seed", 0))
    from rapins_grav.gravity.field import synthesize_truth
    from rapins_grav.gravity.maps import make_map, write_maps

    truth = synthesize_truth(area)
    m = make_map(truth, resolution_arcmin=float(res), map_error_mgal=float(err), map_error_corr_km=float(corr),
                 seed=int(seed))
    write_maps([(m, args.out)] + ([(truth, args.truth_out)] if args.truth_out else []))  # all or none
    print(f"wrote {args.out}: {m.sizes['lat']} x {m.sizes['lon']} nodes at {float(res):g}', "
          f"lat {float(m.lat[0]):.4f}..{float(m.lat[-1]):.4f}, lon {float(m.lon[0]):.4f}..{float(m.lon[-1]):.4f} deg, "
          f"map error {err:g} mGal / {corr:g} km, interp error {m.attrs['interp_error_mgal']:.3f} mGal")
    if args.truth_out:
        print(f"wrote {args.truth_out}: truth {truth.sizes['lat']} x {truth.sizes['lon']} nodes")
    return 0
