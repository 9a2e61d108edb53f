"""`rapins-grav sweep`: Monte Carlo sweeps over a parameter grid (local processes or a Dask cluster).

Exit status: 0 every run of the sweep finished ok; 3 the sweep finished but some runs failed (the count is printed
on stderr; a run whose worker process died twice counts as failed); 2 bad input; 1 another error; 130 interrupted
(rerun the same command to resume).
"""

from __future__ import annotations

from rapins_grav.errors import InputError

EXIT_RUNS_FAILED = 3


def cmd_sweep(args) -> int:
    if args.runs is not None and args.runs < 1:
        raise InputError(f"expected a positive number of runs, got {args.runs}", key="--runs")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"expected a positive number of workers, got {args.workers}", key="--workers")
    from rapins_grav.studies.sweep import load_sweep, run_sweep

    from rapins_grav.files import check_output_dir

    spec = load_sweep(args.sweep, runs=args.runs)
    out = args.out or f"out/sweeps/{spec.name}"
    check_output_dir(out, "--out")
    try:
        oc = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, progress=not args.quiet,
                       retry_failed=args.retry_failed)
    except RuntimeError as err:
        import sys
        print(f"rapins-grav: {err}", file=sys.stderr)
        return 1
    rate = oc.n_ran / oc.elapsed_s * 60.0 if oc.elapsed_s > 0 and oc.n_ran else float("nan")
    print(f"  sweep {spec.name}: {spec.n_points} points x {spec.runs} runs = {oc.n_total} runs; "
          f"{oc.n_done_before} already done, {oc.n_ran} run now in {oc.elapsed_s:.1f} s ({rate:.1f} runs/min), "
          f"{oc.n_failed} failed")
    for f in oc.files:
        print(f"  wrote {f}")
    if oc.n_failed:
        import sys
        print(f"rapins-grav: {oc.n_failed} of {oc.n_total} runs failed (their errors are in sweep.csv and "
              f"{oc.out_dir}/runs/); rerun with --retry-failed to redo them", file=sys.stderr)
        return EXIT_RUNS_FAILED
    return 0


def add_sweep_command(sub) -> None:
    """Register `rapins-grav sweep` on the CLI's subparsers."""
    s = sub.add_parser("sweep", help="Monte Carlo sweep over a parameter grid (local processes or a Dask cluster)")
    s.add_argument("sweep", help="sweep TOML file (base scenario, [grid], [set], runs, seed)")
    s.add_argument("--runs", type=int, help="runs per grid point (default: 'runs' of the sweep file)")
    s.add_argument("--workers", type=int, help="local worker processes (default: os.cpu_count())")
    s.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address, e.g. tcp://10.0.0.5:8786")
    s.add_argument("--out", help="output folder (default out/sweeps/<sweep name>); rerun to resume")
    s.add_argument("--retry-failed", action="store_true", help="redo runs recorded as failed")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)
