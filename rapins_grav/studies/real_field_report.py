"""The numbers of docs/real_field.md, printed by the commands written next to them there.

    python -m rapins_grav.studies.real_field_report checks          # the model checks (EGM96 to 360: cached once)
    python -m rapins_grav.studies.real_field_report runs --out out/real_field [--seeds 1 2 3]

`checks`: published coefficients, NGA's EGM96 test points, the synthesis against gravitas' own accelerations and an
independent radial integral, EGM96 vs EGM2008 at degree 120 (two independent paths), EGM2008 against brahe's own
kernel, the model's deflections against the project's FFT deflections of the grid, the Tscherning-Rapp omission
beyond 120 and 360, and the sea-surface vs ellipsoid difference of the anomaly grid.

`runs`: scenarios/real_egm96_philippine_sea.toml at each seed, two variants at the first seed (no residual; the
residual rescaled to 10 mGal) and scenarios/survey_lawnmower.toml with the same six estimators (the synthetic
comparison), each written by `rapins-grav run` into OUT/<name> (a folder that already has its summary.json is read,
not run again, unless --rerun); then the two markdown tables of the document.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from rapins_grav.mission import estimators as registry

ROOT = Path(__file__).resolve().parents[2]
REGION = (20.0, 30.0, 128.0, 136.0)      # the map of scenarios/real_egm96_philippine_sea.toml
ESTIMATORS = list(registry.names())    # every registered estimator (mission.estimators) on the synthetic survey

# EGM96 coefficient file (Lemoine et al. 1998), fully normalized: (n, m): (C, S)
EGM96_PUBLISHED = {(2, 0): (-4.84165371736e-4, 0.0), (2, 1): (-1.86987635955e-10, 1.19528012031e-9),
                   (2, 2): (2.43914352398e-6, -1.40016683654e-6), (3, 0): (9.57254173792e-7, 0.0),
                   (3, 1): (2.02998882184e-6, 2.48513158716e-7)}
# NGA's EGM96 package, README / OUTINTPT.DAT: lat, lon (deg), geoid N (m)
NGA_EGM96_POINTS = [("St. Louis", 38.6281550, 269.7791550, -31.628),
                    ("central Brazil", -14.6212170, 305.0211140, -2.969),
                    ("Mongolia", 46.8743190, 102.4487290, -43.575),
                    ("central Australia", -23.6174460, 133.8747120, 15.871),
                    ("Spanish Mediterranean coast", 38.6254730, 359.9995000, 50.066),
                    ("Gulf of Guinea", -0.4667440, 0.0023000, 17.329)]


def _rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def gravitas_point_values(lat, lon, h, nmax):
    """|g + centrifugal| - gamma (mGal) and the plumb line's deflections (arcsec) straight from gravitas'
    accelerations at geodetic height h: no coefficients involved."""
    import gravitas

    from rapins_grav.gravity import model_synthesis as MS
    from rapins_grav.ins import earth

    phi, lam = np.radians(lat), np.radians(lon)
    e2 = earth.E2_WGS84
    rn = earth.A_WGS84 / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    x = np.column_stack([(rn + h) * np.cos(phi) * np.cos(lam), (rn + h) * np.cos(phi) * np.sin(lam),
                         (rn * (1 - e2) + h) * np.sin(phi)])
    g = gravitas.earth_acceleration(np.ascontiguousarray(x / 1e3), nmax) * 1e3
    g = g + earth.OMEGA_EARTH ** 2 * np.column_stack([x[:, 0], x[:, 1], 0 * x[:, 0]])
    gam = earth.normal_gravity(phi, np.full(lat.size, float(h)))
    east = np.column_stack([-np.sin(lam), np.cos(lam), 0 * lam])
    north = np.column_stack([-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)])
    up = np.column_stack([np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)])
    g_up = np.einsum("ij,ij->i", g, up)
    xi = np.einsum("ij,ij->i", g, north) / g_up * MS.ARCSEC_PER_RAD
    eta = np.einsum("ij,ij->i", g, east) / g_up * MS.ARCSEC_PER_RAD
    return (np.linalg.norm(g, axis=1) - gam) / 1e-5, xi, eta


def radial_integral_geoid(lat, lon, nmax):
    """N from T(r0) = r0 int_0^1 (-dT/dr)(r0/s) s^-2 ds on gravitas' radial accelerations (64-node Gauss-Legendre,
    exact for a degree <= 120 model; normal field from numpy's Legendre polynomials)."""
    import gravitas

    from rapins_grav.gravity import model_recovery as MR
    from rapins_grav.gravity import models as M
    from rapins_grav.gravity import model_synthesis as MS
    from rapins_grav.ins import earth

    r0, psi = MS.geocentric(lat, 0.0)
    x, w = np.polynomial.legendre.leggauss(64)
    s, w = 0.5 * (x + 1), 0.5 * w
    zon = MS.normal_zonals(10)
    t = np.empty(lat.size)
    for i in range(lat.size):
        u = np.array([math.cos(psi[i]) * math.cos(math.radians(lon[i])),
                      math.cos(psi[i]) * math.sin(math.radians(lon[i])), math.sin(psi[i])])
        r = r0[i] / s
        g_r = (gravitas.earth_acceleration(np.ascontiguousarray(r[:, None] * u[None, :] / 1e3), nmax) * 1e3) @ u
        q = earth.A_WGS84 / r
        du_dr = -earth.GM_WGS84 / r ** 2 * (1 + sum(
            (k + 1) * q ** k * zon[k] * math.sqrt(2 * k + 1)
            * np.polynomial.legendre.legval(math.sin(psi[i]), np.eye(k + 1)[k]) for k in zon))
        t[i] = np.sum(w * -(g_r - du_dr) * r0[i] / s ** 2) - (MR.gravitas_gm() - earth.GM_WGS84) / r0[i]
    return t / earth.normal_gravity(np.radians(lat), 0.0) + M.MODELS["egm96"].zero_degree_geoid_m


def _detrended_difference(fft, model, sel):
    f = fft.sel(**sel)
    mo = model.interp(lat=f.lat, lon=f.lon).values
    la, lo = np.meshgrid(f.lat.values, f.lon.values, indexing="ij")
    a = np.column_stack([np.ones(la.size), la.ravel(), lo.ravel()])

    def fit(v):
        return a @ np.linalg.lstsq(a, v.ravel(), rcond=None)[0]

    fv = f.values
    d = (fv.ravel() - fit(fv)) - (mo.ravel() - fit(mo))
    return _rms(d), _rms(mo.ravel() - fit(mo)), float(np.mean(fv - mo)), float(np.corrcoef(fv.ravel(), mo.ravel())[0, 1])


def checks(out=sys.stdout) -> dict:
    """Run the checks of the real-field models against published values and independent implementations, printing
    each section to `out`; returns the measured differences by name (units as printed)."""
    from rapins_grav.gravity import models as M

    p = lambda *a: print(*a, file=out)  # noqa: E731
    res = {}
    c360 = M.coefficients("egm96", 360, progress=True)
    c120 = c360.truncated(120)
    c08 = M.coefficients("egm2008", 120)
    _check_coefficients(p, res, c360, c08)
    _check_synthesis(p, res, c120, c08)
    _check_deflections_and_residuals(p, res)
    _check_sea_surface(p, res, c360)
    return res


def _check_coefficients(p, res, c360, c08) -> None:
    """The coefficient files against their published values and NGA's EGM96 test points (geoid, mm)."""
    from rapins_grav.gravity import model_synthesis as MS

    p("== published coefficients (EGM96: Lemoine et al. 1998; EGM2008: Pavlis et al. 2012)")
    for (n, m), (cv, sv) in EGM96_PUBLISHED.items():
        p(f"  EGM96 C{n}{m} {c360.C[n, m]:.11e} (published {cv:.11e})   S{n}{m} {c360.S[n, m]:.11e} (published {sv:.11e})")
    res["c20_rel"] = abs(c360.C[2, 0] / EGM96_PUBLISHED[(2, 0)][0] - 1)
    p(f"  EGM96 C20 relative difference {res['c20_rel']:.1e}; GM {c360.gm_m3_s2:.9e} (gravitas), a {c360.radius_m} m")
    p(f"  EGM2008 C20 {c08.C[2, 0]:.14e}, GM {c08.gm_m3_s2:.9e}, a {c08.radius_m} m, degree {c08.max_degree}")

    p("== NGA's EGM96 test points (README of NGA's EGM96 package, OUTINTPT.DAT), degree 360: ours - NGA")
    la, lo = np.array([q[1] for q in NGA_EGM96_POINTS]), np.array([q[2] for q in NGA_EGM96_POINTS])
    d = MS.synthesize_points(c360, la, lo, 0.0)["geoid"] - np.array([q[3] for q in NGA_EGM96_POINTS])
    for (name, *_), v in zip(NGA_EGM96_POINTS, d):
        p(f"  {name:28s} {1e3 * v:+8.0f} mm")
    res["nga_mm"] = (1e3 * d).tolist()


def _check_synthesis(p, res, c120, c08) -> None:
    """The synthesis against gravitas' and brahe's own accelerations, an independent radial integral of the geoid,
    and the two independent paths (EGM96 by gravitas, EGM2008 by brahe) against each other."""
    from rapins_grav.gravity import model_synthesis as MS

    p("== synthesis vs gravitas' own accelerations, degree 120, 40 points in the region, h = 0")
    rng = np.random.default_rng(3)
    plat, plon = rng.uniform(REGION[0], REGION[1], 40), rng.uniform(REGION[2], REGION[3], 40)
    dg, xi, eta = gravitas_point_values(plat, plon, 0.0, 120)
    s = MS.synthesize_points(c120, plat, plon, 0.0)
    res["gravitas_points"] = (float(np.max(np.abs(s["disturbance"] - dg))), float(np.max(np.abs(s["xi"] - xi))),
                              float(np.max(np.abs(s["eta"] - eta))))
    p("  max |difference|: disturbance {:.1e} mGal, xi {:.1e}\", eta {:.1e}\"".format(*res["gravitas_points"]))

    p("== geoid vs an independent radial integral of gravitas' accelerations, degree 120, 8 points")
    rng = np.random.default_rng(1)
    glat, glon = rng.uniform(-60, 60, 8), rng.uniform(0, 360, 8)
    res["radial_integral_m"] = float(np.max(np.abs(radial_integral_geoid(glat, glon, 120)
                                                   - MS.synthesize_points(c120, glat, glon, 0.0)["geoid"])))
    p(f"  max |difference| {res['radial_integral_m']:.1e} m")

    p("== two independent paths: EGM96 (gravitas) vs EGM2008 (brahe), both to 120, the region at 5'")
    lat = np.arange(REGION[0], REGION[1] + 1e-9, 5 / 60)
    lon = np.arange(REGION[2], REGION[3] + 1e-9, 5 / 60)
    a, b = MS.synthesize(c120, lat, lon), MS.synthesize(c08, lat, lon)
    for k, u in (("anomaly", "mGal"), ("disturbance", "mGal"), ("geoid", "m"), ("xi", "arcsec"), ("eta", "arcsec")):
        dd = a[k] - b[k]
        res[f"paths_{k}"] = _rms(dd)
        p(f"  {k:12s} rms {_rms(dd):.3f} {u} (max {np.max(np.abs(dd)):.2f}) of a {np.std(b[k]):.1f} {u} signal")

    p("== EGM2008 synthesis vs brahe's own kernel (compute_spherical_harmonics), 20 points, h = 0")
    try:
        import brahe

        from rapins_grav.ins import earth

        g = brahe.GravityModel.from_model_type(brahe.GravityModelType.EGM2008_120)
        rng = np.random.default_rng(5)
        blat, blon = rng.uniform(REGION[0], REGION[1], 20), rng.uniform(REGION[2], REGION[3], 20)
        dgb = []
        for la1, lo1 in zip(blat, blon):
            phi, lam = math.radians(la1), math.radians(lo1)
            rn = earth.A_WGS84 / math.sqrt(1 - earth.E2_WGS84 * math.sin(phi) ** 2)
            x = np.array([rn * math.cos(phi) * math.cos(lam), rn * math.cos(phi) * math.sin(lam),
                          rn * (1 - earth.E2_WGS84) * math.sin(phi)])
            acc = np.asarray(g.compute_spherical_harmonics(x, 120, 120)) + earth.OMEGA_EARTH ** 2 * np.array(
                [x[0], x[1], 0.0])
            dgb.append((np.linalg.norm(acc) - earth.normal_gravity(phi, 0.0)) / 1e-5)
        res["brahe_kernel_mgal"] = float(np.max(np.abs(MS.synthesize_points(c08, blat, blon, 0.0)["disturbance"]
                                                       - np.array(dgb))))
        p(f"  max |difference| of the disturbance {res['brahe_kernel_mgal']:.1e} mGal")
    except ImportError:
        p("  brahe is not installed (pip install 'rapins-grav[models]')")


def _check_deflections_and_residuals(p, res) -> None:
    """The model's deflections against the FFT deflections of its grid, the Tscherning-Rapp omission, and the
    residual realizations' sigma and correlation against their targets."""
    from rapins_grav.gravity import models as M
    from rapins_grav.gravity import model_grids as MG
    from rapins_grav.gravity import residual as R
    from rapins_grav.gravity.real_environment import deflections_of_grid

    p("== the model's deflections vs the FFT deflections of the grid (deflections_of_grid), EGM96 to 360 at 2',")
    p("   1.5 deg inside the region, after removing the regional mean and tilt")
    ds = MG.model_grid(M.GridRequest("egm96", REGION, 2.0, "anomaly", 360))
    fx, fe = deflections_of_grid(ds["dg"])
    sel = dict(lat=slice(REGION[0] + 1.5, REGION[1] - 1.5), lon=slice(REGION[2] + 1.5, REGION[3] - 1.5))
    for fft, name in ((fx, "xi"), (fe, "eta")):
        r, sig, mean, corr = _detrended_difference(fft, ds[name], sel)
        res[f"fft_{name}"] = (r, sig, mean, corr)
        p(f"  {name:4s} rms difference {r:.2f}\" of {sig:.1f}\" ({100 * r / sig:.1f} %); mean FFT - model "
          f"{mean:+.1f}\"; correlation {corr:.3f}")

    p("== Tscherning & Rapp (1974) model 4: what a model omits")
    c = R.tscherning_rapp_degree_variances(np.arange(0, 1_000_001))
    p(f"  sum of the degree variances (c_2 = 7.5 mGal^2): {np.sum(c):.0f} mGal^2 (published 1795)")
    for n in (120, 360):
        spec = R.ResidualSpec("tscherning_rapp", None, None, n)
        sp = R.choose_spacing_m(spec)
        p(f"  beyond degree {n}: {math.sqrt(float(np.sum(c[n + 1:]))):.1f} mGal, half-value distance "
          f"{R.half_value_distance_km(spec, sp):.1f} km")

    p("== residual realizations, 4 seeds on a 400 km x 200 km corridor at 25 N (the test's set-up)")
    la = np.radians(np.linspace(25.0, 26.8, 4000))
    lo = np.radians(np.linspace(128.0, 132.0, 4000))
    for spec in (R.ResidualSpec("tscherning_rapp", None, None, 360), R.ResidualSpec("markov2", 4.0, 6.0)):
        var, corr = [], []
        for seed in range(4):
            rds, st = R.synthesize_residual(spec, la, lo, seed=seed)
            v = rds["dg"].values
            var.append(np.var(v))
            dx = math.radians(float(rds.lon[1] - rds.lon[0])) * 6378137.0 * math.cos(math.radians(25.9))
            lag = int(round(st.half_value_km * 1e3 / dx))
            a = v - v.mean()
            corr.append(float(np.mean(a[:, :-lag] * a[:, lag:]) / np.mean(a * a)))
        p(f"  {spec.kind:15s} sigma {math.sqrt(np.mean(var)):.2f} mGal of a {st.sigma_mgal:.2f} target "
          f"({100 * (math.sqrt(np.mean(var)) / st.sigma_mgal - 1):+.1f} %), correlation at the half-value distance "
          f"({st.half_value_km:.1f} km) {np.mean(corr):.3f}; finest spacing {st.spacing_m:.0f} m resolves "
          f"{100 * st.resolved_fraction:.3f} % of the variance")


def _check_sea_surface(p, res, c360) -> None:
    """The anomaly at the sea surface (the geoid) against the one on the ellipsoid (mGal)."""
    from rapins_grav.gravity import model_synthesis as MS

    p("== the anomaly at the sea surface (the geoid) vs on the ellipsoid, EGM96 to 360, the region at 2'")
    lat2 = np.arange(REGION[0], REGION[1] + 1e-9, 2 / 60)
    lon2 = np.arange(REGION[2], REGION[3] + 1e-9, 2 / 60)
    f0, f1 = MS.synthesize(c360, lat2, lon2, 0.0), MS.synthesize(c360, lat2, lon2, 50.0)
    grad = (f1["anomaly"] - f0["anomaly"]) / 50.0                     # mGal / m
    dd = grad * f0["geoid"]
    p(f"  geoid {f0['geoid'].min():.0f}..{f0['geoid'].max():.0f} m above the ellipsoid; vertical gradient "
      f"{1e3 * _rms(grad):.2f} mGal/km rms ({1e3 * np.max(np.abs(grad)):.1f} max); sea surface - ellipsoid "
      f"{_rms(dd):.3f} mGal rms, {np.max(np.abs(dd)):.3f} max")


# ------------------------------------------------------------------------------------------------------ runs

def run_specs(seeds) -> list[tuple[str, str, list[str], int]]:
    """(folder name, scenario, --set overrides, seed) of every run of the document's tables."""
    real = str(ROOT / "scenarios" / "real_egm96_philippine_sea.toml")
    survey = str(ROOT / "scenarios" / "survey_lawnmower.toml")
    specs = [(f"real_s{s}", real, [], int(s)) for s in seeds]
    s0 = int(seeds[0])
    specs += [(f"real_nores_s{s0}", real, ['gravity.residual_model="none"'], s0),
              (f"real_res10_s{s0}", real, ["gravity.residual_sigma_mgal=10.0"], s0),
              (f"survey_s{s0}", survey, [f"fusion.estimators={json.dumps(ESTIMATORS)}"], s0)]
    return specs


def _commands(specs, out: Path) -> list[str]:
    cmds = []
    for name, scen, sets, seed in specs:
        extra = "".join(f" --set '{s}'" for s in sets)
        cmds.append(f"rapins-grav run {Path(scen).relative_to(ROOT)} --seed {seed} --out {out / name}{extra}")
    return cmds


def runs(out: Path, seeds, *, rerun: bool = False, figures: bool = False, stream=sys.stdout) -> dict:
    from rapins_grav.mission.outputs import run_to_folder

    specs = run_specs(seeds)
    summaries = {}
    for (name, scen, sets, seed), cmd in zip(specs, _commands(specs, out)):
        f = out / name / "summary.json"
        if rerun or not f.exists():
            print(f"[real_field_report] {cmd}", file=sys.stderr, flush=True)
            run_to_folder(scen, out / name, seed=seed, overrides=sets + [f"output.figures={str(figures).lower()}"])
        summaries[name] = json.loads(f.read_text())
    print(markdown(summaries, seeds), file=stream)
    return summaries


def _erms(s, k):
    e = s[k]["position_error_m"]
    return f"{e['rms']:.0f} / {e['max']:.0f} / {e['final']:.0f}"


def markdown(summaries: dict, seeds) -> str:
    s0 = int(seeds[0])
    cols = [(f"real_s{s0}", "EGM96 + TR residual (the scenario)"), (f"real_nores_s{s0}", "EGM96, no residual"),
            (f"real_res10_s{s0}", "EGM96 + residual rescaled to 10 mGal"),
            (f"survey_s{s0}", "synthetic `survey_lawnmower` (philippine_sea_rough, 1' map, 2 mGal)")]
    cols = [(k, t) for k, t in cols if k in summaries]
    S = [summaries[k] for k, _ in cols]
    from rapins_grav.mission.palette import label

    rows = [(label(n), lambda s, n=n: _erms(s, n)) for n in ("ins", *registry.outputs())]
    rows += [
            ("PCRB rms, batch / filtering", lambda s: f"{s['batch']['pcrb_m_rms']:.0f} / {s['online']['pcrb_m_rms']:.0f}"),
            ("NEES mean, batch / online", lambda s: f"{s['batch']['nees_mean']:.2f} / {s['online']['nees_mean']:.2f}"),
            ("95 % coverage, batch / online", lambda s: f"{s['batch']['coverage_95']:.2f} / {s['online']['coverage_95']:.2f}"),
            ("monitor: failed windows (batch)",
             lambda s: f"{s['batch']['monitor']['failed_windows']} of {s['batch']['monitor']['windows']}"),
            ("HPL median (risk 1e-3), misleading epochs",
             lambda s: f"{s['batch']['hpl_m']['median'] / 1e3:.2f} km, {s['batch']['hpl_m']['misleading_epochs']}"),
            ("map - truth along the track, rms (mGal)", lambda s: f"{s['gravity']['map_minus_true_rms_mgal']:.1f}"),
            ("truth std along the track (mGal)", lambda s: f"{s['gravity']['truth_std_mgal']:.1f}"),
            ("residual synthesis (s, nodes)", lambda s: (f"{s['gravity']['residual']['synthesis_s']:.2f}, "
                                                        f"{s['gravity']['residual']['synthesis_nodes']:,}")
             if s["gravity"].get("residual") else "-")]
    out = [f"Horizontal position error, m (rms / max / final), seed {s0}:", "",
           "| estimator | " + " | ".join(t for _, t in cols) + " |", "|---|" + "---:|" * len(cols)]
    for label, f in rows:
        out.append(f"| {label} | " + " | ".join(f(s) for s in S) + " |")
    keys = ("ins", *registry.outputs())     # the INS alone first, the batch smoother second (the gain below)
    out += ["", "The scenario over the seeds (rms, m):", "",
            "| seed | INS | " + " | ".join(e.short_label for e in registry.registered())
            + " | NEES batch / online | 95 % coverage batch / online | monitor failed windows | HPL median, "
            "misleading epochs |", "|---:|" + "---:|" * (len(keys) + 4)]
    per = []
    for sd in seeds:
        s = summaries.get(f"real_s{int(sd)}")
        if s is None:
            continue
        v = [s[k]["position_error_m"]["rms"] for k in keys]
        per.append(v)
        out.append(f"| {int(sd)} | " + " | ".join(f"{x:.0f}" for x in v)
                   + f" | {s['batch']['nees_mean']:.2f} / {s['online']['nees_mean']:.2f} | "
                   f"{s['batch']['coverage_95']:.2f} / {s['online']['coverage_95']:.2f} | "
                   f"{s['batch']['monitor']['failed_windows']} / {s['batch']['monitor']['windows']} | "
                   f"{s['batch']['hpl_m']['median'] / 1e3:.1f} km, {s['batch']['hpl_m']['misleading_epochs']} |")
    if per:
        m = np.mean(np.array(per), axis=0)
        out.append("| mean | " + " | ".join(f"{x:.0f}" for x in m) + " | | | | |")
        gain = [1 - r[1] / r[0] for r in per]
        out += ["", "batch gain over the INS per seed: " + ", ".join(f"{100 * g:+.0f} %" for g in gain)
                + f"; of the mean rms: {100 * (1 - m[1] / m[0]):.0f} %"]
    if f"survey_s{s0}" in summaries:
        s = summaries[f"survey_s{s0}"]
        out.append(f"synthetic survey, seed {s0}: batch gain "
                   f"{100 * (1 - s['batch']['position_error_m']['rms'] / s['ins']['position_error_m']['rms']):.0f} %")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.real_field_report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("checks", help="the model checks")
    r = sub.add_parser("runs", help="the real-data scenario's tables")
    r.add_argument("--out", type=Path, default=Path("out/real_field"))
    r.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    r.add_argument("--rerun", action="store_true", help="run again even where a summary.json exists")
    r.add_argument("--figures", action="store_true", help="write each run's figures too")
    a = ap.parse_args(argv)
    if a.what == "checks":
        checks()
    else:
        runs(a.out, a.seeds, rerun=a.rerun, figures=a.figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
