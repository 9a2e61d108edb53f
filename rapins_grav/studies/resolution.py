"""How map resolution alone limits what a map can tell: RMS of (map - truth) along a survey track (docs/gravity.md).

For each area preset, the truth field is synthesized once (the run pipeline's cache), error-free map products are
made at node spacings 0.25'..5' (`gravity.maps.make_map`: Gaussian anti-alias low-pass with half-power wavelength
2 x spacing, bicubic reading), and the map is compared with the truth along a 24 h survey lawnmower at 5 m/s (the
kind of track the area presets are sized for). No map error is added: this is the resolution (omission +
interpolation) part of the map error budget only; an altimetry map adds its own 2-3 mGal on top.

    python -m rapins_grav.studies.resolution --out docs/figures/map_resolution_error.png

prints a Markdown table (mGal) and writes the figure atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

RESOLUTIONS_ARCMIN = (0.25, 0.5, 1.0, 2.0, 5.0)
AREAS = ("philippine_sea_rough", "abyssal_plain", "seamount_chain")

# A survey-like track in the middle of the presets' common box (28.6-31.4 N, 133.4-136.6 E): 6 east-west lines of
# 80 km, 10 km apart, at 5 m/s for 24 h (432 km, swept forth and back), sampled every 60 s.
SURVEY_ROUTE = {"kind": "lawnmower", "start_lat_deg": 29.75, "start_lon_deg": 134.6, "depth_m": 100.0,
                "speed_m_s": 5.0, "heading_deg": 90.0, "line_length_km": 80.0, "line_spacing_km": 10.0,
                "line_count": 6, "turn_rate_deg_s": 0.5}
SURVEY_DURATION_H = 24.0
SURVEY_SAMPLE_S = 60.0


def survey_track_deg(route: dict | None = None, duration_h: float = SURVEY_DURATION_H,
                     sample_s: float = SURVEY_SAMPLE_S) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) in degrees of the survey track, sampled every `sample_s` seconds for `duration_h` hours."""
    from rapins_grav.ins.route_plan import build_trajectory
    from rapins_grav.mission.route_table import route_spec

    where = "resolution survey route"
    tr = build_trajectory(route_spec(dict(route or SURVEY_ROUTE), where), dt_s=sample_s,
                          duration_s=duration_h * 3600.0, source=where)
    return np.degrees(tr.lat_rad), np.degrees(tr.lon_rad)


def resolution_table(areas=AREAS, resolutions_arcmin=RESOLUTIONS_ARCMIN, track_deg=None) -> dict:
    """{area: {"rms_mgal": (R,) RMS of map - truth along the track, "truth_std_mgal": std of the truth there,
    "seconds": compute time}} for error-free maps at each resolution (arcmin)."""
    from rapins_grav.gravity.environment import _truth
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import resolution_error_curve

    lat, lon = survey_track_deg() if track_deg is None else track_deg
    out = {}
    for area in areas:
        t0 = time.perf_counter()
        truth = _truth(area)
        rms = resolution_error_curve(truth, resolutions_arcmin, lat, lon, map_error_mgal=0.0)
        tv = MapSampler.from_dataarray(truth["dg"], name=area).sample(np.radians(lat), np.radians(lon))[0]
        out[area] = {"rms_mgal": rms, "truth_std_mgal": float(np.std(tv)), "seconds": time.perf_counter() - t0}
    return out


def markdown_table(table: dict, resolutions_arcmin=RESOLUTIONS_ARCMIN) -> str:
    """The table as Markdown: one row per resolution, one column per area (mGal)."""
    areas = list(table)
    lines = ["| map spacing | " + " | ".join(f"{a} (mGal)" for a in areas) + " |",
             "|---:|" + "---:|" * len(areas)]
    for i, r in enumerate(resolutions_arcmin):
        lines.append(f"| {r:g}' ({r * 1.852:.2f} km) | "
                     + " | ".join(f"{table[a]['rms_mgal'][i]:.3g}" for a in areas) + " |")
    lines.append("| truth std along track | " + " | ".join(f"{table[a]['truth_std_mgal']:.1f}" for a in areas)
                 + " |")
    return "\n".join(lines)


def plot_table(table: dict, path, resolutions_arcmin=RESOLUTIONS_ARCMIN) -> Path:
    """All areas on one log-log figure (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    from rapins_grav.atomic import atomic_write

    res = np.asarray(resolutions_arcmin, float)
    fig, ax = plt.subplots(figsize=(6.4, 4.3), dpi=110)
    for k, (area, row) in enumerate(table.items()):
        c = f"C{k}"
        ax.loglog(res, row["rms_mgal"], "o-", color=c,
                  label=f"{area} (truth σ {row['truth_std_mgal']:.0f} mGal)")
    ax.axhspan(2.0, 3.0, color="0.85", zorder=0, label="altimetry map error, 2-3 mGal")
    plain = FuncFormatter(lambda x, _: f"{x:g}")
    ax.set_xticks(res)
    ax.xaxis.set_major_formatter(plain)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_major_formatter(plain)
    ax.set_xlabel("map node spacing (arcmin)")
    ax.set_ylabel("RMS(map − truth) along track (mGal)")
    ax.set_title("Resolution error of error-free maps, 24 h survey at 5 m/s", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rapins_grav.studies.resolution", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/figures/map_resolution_error.png", help="output PNG")
    p.add_argument("--areas", nargs="+", default=list(AREAS), help="area presets (maps/NAME.toml)")
    args = p.parse_args(argv)
    from rapins_grav.errors import InputError

    try:
        table = resolution_table(args.areas)
        plot_table(table, args.out)
    except InputError as err:
        print(f"resolution: error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(table))
    print(f"\nfigure: {args.out}; time " + ", ".join(f"{a} {r['seconds']:.1f} s" for a, r in table.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
