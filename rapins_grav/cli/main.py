"""Command line: `rapins-grav run | map | bench`. Bad input: one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import sys


def _print_summary(summary: dict, out_dir) -> None:
    ins = summary["ins"]
    pe = ins["position_error_m"]
    rows = [("scenario", summary["scenario"]), ("seed", summary["seed"]), ("duration", f"{summary['duration_h']:g} h"),
            ("INS position error rms / max / final", f"{pe['rms']:.0f} / {pe['max']:.0f} / {pe['final']:.0f} m"),
            ("INS drift rate (LS slope)", f"{ins['drift_rate_nmi_per_h']:.2f} nmi/h"),
            ("max pitch / roll error", f"{ins['pitch_error_arcsec_max']:.1f} / {ins['roll_error_arcsec_max']:.1f} arcsec"),
            ("max azimuth error", f"{ins['azimuth_error_arcmin_max']:.1f} arcmin")]
    if "gravity" in summary:
        g = summary["gravity"]
        rows.append(("gravimeter - truth mean / std", f"{g['meas_minus_true_mgal']['mean']:.2f} / "
                                                      f"{g['meas_minus_true_mgal']['std']:.2f} mGal"))
    estimators = [k for k, v in summary.items() if isinstance(v, dict) and "position_error_m" in v and k != "ins"]
    for block in estimators:  # fused, online, then any baseline estimator
        if block in summary:
            b = summary[block]
            rows.append((f"{block} position error rms / max / final",
                         f"{b['position_error_m']['rms']:.0f} / {b['position_error_m']['max']:.0f} / "
                         f"{b['position_error_m']['final']:.0f} m"))
            rows.append((f"{block} PCRB rms, NEES mean", f"{b.get('pcrb_m_rms', float('nan')):.0f} m, "
                                                         f"{b.get('nees_mean', float('nan')):.2f}"))
    rows.append(("run time", f"{summary['timing_s'].get('total_run', float('nan')):.2f} s"))
    rows.append(("outputs", str(out_dir)))
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")


def cmd_run(args) -> int:
    from rapins_grav.mission.outputs import run_to_folder

    result, out = run_to_folder(args.scenario, args.out, seed=args.seed, overrides=args.set, progress=not args.quiet)
    _print_summary(result.summary, out)
    return 0


def cmd_bench(args) -> int:
    from rapins_grav.studies.benchmark import main as bench_main

    return bench_main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rapins-grav", description="Gravity-aided passive navigation with a rate "
                                "azimuth platform INS (RAPINS), a platform gravimeter and a GTSAM smoother.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario and write result.nc, summary.json and figures")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", help="output folder (default out/<scenario name>)")
    r.add_argument("--seed", type=int, help="run seed (default: simulation.seed of the scenario)")
    r.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="override a scenario value (TOML syntax), may repeat")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    from rapins_grav.cli.map import add_map_commands

    add_map_commands(sub)
    b = sub.add_parser("bench", help="time the hot paths (navigator, error model, map look-ups, smoothers, a "
                       "mission, a small sweep) as rates beside references measured in the same call")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--memory", action="store_true", help="instead: the peak resident memory of one mission, run "
                   "in a subprocess (default scenarios/transit_72h.toml)")
    b.add_argument("--scenario", help="with --memory: the scenario TOML file")
    b.add_argument("--hours", type=float, help="with --memory: the mission length (duration_h)")
    b.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="with --memory: override a scenario value, may repeat")
    b.add_argument("--outputs", action="store_true", help="with --memory: also write result.nc, summary.json "
                   "and the figures")
    b.add_argument("--limit-gb", type=float, help="with --memory: exit 1 if the peak exceeds this many GiB")
    b.set_defaults(func=cmd_bench)
    try:
        from rapins_grav.cli.sweep import add_sweep_command
        add_sweep_command(sub)
    except ImportError:
        pass
    return p


def main(argv=None) -> int:
    from rapins_grav.errors import InputError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as err:
        print(f"rapins-grav: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rapins-grav: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: not an error
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
