"""Command line: `rapins-grav run | map | predict | plan | sweep | bench | export-mgd77`. Bad input or environment:
one line on stderr and exit status 2; a run without a valid result (a diverged estimate): one line and exit
status 1."""

from __future__ import annotations

import argparse
import os
import sys
import time


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): 'PROG: error: MESSAGE (see PROG --help)', exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")


def _after_alignment(ins: dict) -> str:
    """' (from 15 min: P / R)' when the summary has the maxima after the initial alignment transient."""
    p, r = ins.get("pitch_error_arcsec_max_from_15min"), ins.get("roll_error_arcsec_max_from_15min")
    if p is None or r is None:
        return ""
    return f" (whole record, the initial tilt included; from 15 min: {p:.1f} / {r:.1f})"


def _print_summary(summary: dict, out_dir, t_command: float | None = None) -> None:
    """The end-of-run table: the INS errors and the environment, then one row per estimator with its horizontal
    error (rms / max / final), its bound (PCRB rms), rms / PCRB, NEES mean and the gain over the INS alone (INS rms /
    estimator rms); last the command's wall time since `t_command` (a time.perf_counter() value; default the
    summary's `command` time) with its parts: start-up, the run's stages, the outputs, and any rest as "other"."""
    from rapins_grav.mission.palette import label

    nan = float("nan")
    ins = summary["ins"]
    pe = ins["position_error_m"]
    rows = [("scenario", summary["scenario"]), ("seed", summary["seed"]), ("duration", f"{summary['duration_h']:g} h"),
            ("INS drift rate (LS slope)", f"{ins['drift_rate_nmi_per_h']:.2f} nmi/h"),
            ("max pitch / roll error", f"{ins['pitch_error_arcsec_max']:.1f} / {ins['roll_error_arcsec_max']:.1f} "
                                       f"arcsec" + _after_alignment(ins)),
            ("max azimuth error", f"{ins['azimuth_error_arcmin_max']:.1f} arcmin")]
    if "gravity" in summary:
        g = summary["gravity"]
        rows.append(("environment", str(g.get("environment", "?"))))
        rows.append(("field / map", f"truth std {g.get('truth_std_mgal', nan):.1f} mGal, map - truth rms "
                                    f"{g.get('map_minus_true_rms_mgal', nan):.2f} mGal along the track"))
        rows.append(("gravimeter - truth mean / std", f"{g['meas_minus_true_mgal']['mean']:.2f} / "
                                                      f"{g['meas_minus_true_mgal']['std']:.2f} mGal"))
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    table = [("horizontal error, m", "rms", "max", "final", "PCRB", "rms/PCRB", "NEES", "gain"),
             (label("ins"), f"{pe['rms']:.0f}", f"{pe['max']:.0f}", f"{pe['final']:.0f}", "", "", "", "1.0 x")]
    # the estimators' blocks in the summary's order: batch, online, then the others
    for block in [k for k, v in summary.items() if isinstance(v, dict) and "position_error_m" in v and k != "ins"]:
        b = summary[block]
        e = b["position_error_m"]
        pcrb = b.get("pcrb_m_rms", nan)
        table.append((f"{label(block)} [{block}]", f"{e['rms']:.0f}", f"{e['max']:.0f}", f"{e['final']:.0f}",
                      f"{pcrb:.0f}", f"{e['rms'] / pcrb if pcrb else nan:.2f}", f"{b.get('nees_mean', nan):.2f}",
                      f"{pe['rms'] / e['rms'] if e['rms'] else nan:.1f} x"))
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    for r in table:
        print("  " + f"{r[0]:<{widths[0]}}" + "".join(f"  {c:>{wd}}" for c, wd in zip(r[1:], widths[1:])))
    if len(table) > 2:
        print("  (PCRB: smoothing bound for the batch smoother, filtering bound for the causal estimators; NEES of 2 "
              "dof, expect 2; gain = INS rms / rms)")
    ts = summary["timing_s"]
    parts = [(name, ts[k]) for name, k in (("start-up", "startup"), ("run", "total_run"), ("outputs", "outputs"))
             if k in ts]
    total = time.perf_counter() - t_command if t_command is not None else ts.get("command", ts.get("total_run", nan))
    rest = total - sum(v for _, v in parts)
    if "imports" in ts and parts and parts[0][0] == "start-up":
        parts[0] = (f"start-up {parts[0][1]:.2f} s (imports {ts['imports']:.2f} s)", parts[0][1])
    print(f"  run time {total:.2f} s (" + ", ".join(k if k.endswith(")") else f"{k} {v:.2f} s" for k, v in parts)
          + (f", other {rest:.2f} s" if rest >= 0.005 else "") + f"); outputs {out_dir}")
    print("  (start-up: interpreter, imports, loading and checking the scenario; run: the stages in timing_s of "
          "summary.json; outputs: result.nc and the figures)")


def cmd_run(args) -> int:
    from rapins_grav.mission.config import check_seed
    from rapins_grav.mission.outputs import run_to_folder

    if args.seed is not None:
        check_seed(args.seed, "--seed")
    t_command = getattr(args, "t_command", None)
    result, out = run_to_folder(args.scenario, args.out, seed=args.seed, overrides=args.set, progress=not args.quiet,
                                t_command=t_command, parallel=True)
    _print_summary(result.summary, out, t_command)
    return 0


def cmd_bench(args) -> int:
    from rapins_grav.studies.benchmark import main as bench_main

    return bench_main(args)


def build_parser() -> argparse.ArgumentParser:
    from rapins_grav.version import __version__

    p = Parser(prog="rapins-grav", description="Gravity-aided passive navigation with a rate azimuth platform INS "
               "(RAPINS), a platform gravimeter and a GTSAM smoother. Exit status: 0 done, 1 a run without a valid "
               "result, 2 bad input (one line on stderr).")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario and write result.nc, summary.json and figures")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", help="output folder (default out/<scenario name>); checked before the run starts")
    r.add_argument("--seed", type=int, help="run seed, 0 <= seed < 2**63 (default: simulation.seed of the scenario)")
    r.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="override a scenario value (TOML syntax), may repeat")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    from rapins_grav.cli.map import add_map_commands

    add_map_commands(sub)
    b = sub.add_parser("bench", help="time the hot paths (navigator, error model, map look-ups, smoothers, a "
                       "mission, a small sweep) as rates beside references measured in the same call")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--real", action="store_true", help="the real-field figures instead: an EGM96 grid, the residual "
                   "of scenarios/real_egm96_philippine_sea.toml")
    b.add_argument("--cold", action="store_true", help="with --real: also time the EGM96 grid from an empty cache")
    b.add_argument("--memory", action="store_true", help="instead: the peak resident memory of one mission, run "
                   "in a subprocess (default scenarios/transit_72h.toml)")
    b.add_argument("--scenario", help="with --memory: the scenario TOML file")
    b.add_argument("--hours", type=float, help="with --memory: the mission length (duration_h)")
    b.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="with --memory: override a scenario value, may repeat")
    b.add_argument("--outputs", action="store_true", help="with --memory: also write result.nc, summary.json "
                   "and the figures")
    b.add_argument("--limit-gb", type=float, help="with --memory: exit 1 if the peak exceeds this many GiB")
    b.add_argument("--plot", metavar="PATH", help="with --memory: draw the resident memory against the run's time, "
                   "stages marked, into PATH (PNG; the samples beside it as .json)")
    b.add_argument("--interval-s", type=float, help="with --memory: the RSS sampling interval (default 0.5 s)")
    b.set_defaults(func=cmd_bench)
    from rapins_grav.cli.predict import add_predict_commands

    add_predict_commands(sub)
    from rapins_grav.cli.export import add_export_command

    add_export_command(sub)
    try:
        from rapins_grav.cli.sweep import add_sweep_command
        add_sweep_command(sub)
    except ImportError:
        pass
    return p


def _traceback_if_asked() -> None:
    """RAPINS_GRAV_TRACEBACK=1: the last-resort nets below re-raise (for debugging) instead of printing one line."""
    import os

    if os.environ.get("RAPINS_GRAV_TRACEBACK"):
        raise


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _numerical(err: BaseException) -> bool:
    """An absurd value deep in the numerics: overflow, a floating-point trap or numpy's LinAlgError (numpy is not
    imported for that: a command that never imported it cannot have raised it)."""
    np = sys.modules.get("numpy")
    return isinstance(err, (OverflowError, FloatingPointError)) or (np is not None
                                                                    and isinstance(err, np.linalg.LinAlgError))


def command_start() -> float:
    """The time.perf_counter() value at which this process started (Linux: from /proc/self/stat, 10 ms ticks), so
    that a command's time includes the interpreter's start-up and the imports; elsewhere (or an implausible age
    over a minute), now."""
    now = time.perf_counter()
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])   # field 22, starttime (after comm)
        with open("/proc/uptime", encoding="ascii") as fh:
            uptime_s = float(fh.read().split()[0])
        age_s = uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return now
    return now - age_s if 0.0 <= age_s < 60.0 else now


def main(argv=None) -> int:
    from rapins_grav.errors import InputError, RunFailed

    # the command line of this process (argv None): its time counts from the process's start; main called with
    # arguments from Python (the tests, a notebook) counts from here
    t_command = command_start() if argv is None else time.perf_counter()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        args.t_command = t_command
        return int(args.func(args) or 0)
    except SystemExit as exc:  # argparse (--help, --version, a usage error): its status, also in-process
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        print(f"rapins-grav: error: {_one_line(exc.code)}", file=sys.stderr)
        return 2
    except InputError as err:
        print(f"rapins-grav: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except RunFailed as err:
        print(f"rapins-grav: error: {_one_line(err)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rapins-grav: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: not an error
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as err:  # an OS problem with a file that no check caught: still one sentence naming it
        _traceback_if_asked()
        from rapins_grav.files import os_reason

        where = f"{err.filename}: " if err.filename else ""
        print(f"rapins-grav: error: {where}{os_reason(err)}", file=sys.stderr)
        return 2
    except Exception as err:
        if not _numerical(err):
            raise
        _traceback_if_asked()
        print(f"rapins-grav: error: the run failed: a numerical error ({type(err).__name__}: {_one_line(err)}); "
              "check the scenario for values far out of range", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
