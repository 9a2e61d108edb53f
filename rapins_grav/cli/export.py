"""`rapins-grav export-mgd77 RUN OUT.m77t`: a simulated run's truth track and truth gravity as an MGD77T file
(mission.recorded_route.track_of_run, gravity.mgd77t.write_mgd77t), so that it can be run back as a recorded track
or handed to other tools."""

from __future__ import annotations

from pathlib import Path

from rapins_grav.errors import InputError
from rapins_grav.files import check_output_file, check_readable

DEFAULT_EPOCH = "2000-01-01T00:00:00Z"


def cmd_export_mgd77(args) -> int:
    import numpy as np
    import xarray as xr

    from rapins_grav.gravity.mgd77t import write_mgd77t
    from rapins_grav.mission.recorded_route import track_of_run

    run = Path(args.run)
    nc = run / "result.nc" if run.is_dir() else run
    check_readable(nc, "run folder or result.nc")
    out = check_output_file(args.out, "OUT")
    if out.suffix.lower() != ".m77t":
        raise InputError("expected a file name ending in .m77t", file=str(out), key="OUT")
    try:
        np_epoch = np.datetime64(args.epoch.removesuffix("Z"), "us")
    except ValueError:
        raise InputError(f"expected an ISO-8601 UTC time, got {args.epoch!r}", key="--epoch") from None
    try:
        ds = xr.open_dataset(nc, decode_times=False)
    except Exception as exc:  # noqa: BLE001 - any reader failure is one sentence
        raise InputError(f"cannot be read as a run's result.nc ({type(exc).__name__})", file=str(nc)) from None
    gap = None
    if args.gap_h is not None:
        a, b = args.gap_h
        if not (0.0 <= a < b):
            raise InputError(f"expected 0 <= START < END hours, got {a:g} {b:g}", key="--gap-h")
        gap = (a * 3600.0, b * 3600.0)
    with ds:
        track = track_of_run(ds.load(), epoch_utc=str(np_epoch) + "Z", survey_id=args.survey_id, source=str(nc),
                             leave_out_s=gap)
    write_mgd77t(out, track)
    print(f"  {track.n_records} records ({track.duration_s / 3600.0:.4g} h from {track.epoch_utc}) written to {out}")
    return 0


def add_export_command(subparsers):
    e = subparsers.add_parser("export-mgd77", help="write a run's truth track and truth gravity as an MGD77T file")
    e.add_argument("run", help="a run's output folder (or its result.nc)")
    e.add_argument("out", help="the MGD77T file to write (.m77t)")
    e.add_argument("--epoch", default=DEFAULT_EPOCH, help=f"UTC time of the run's t = 0 (default {DEFAULT_EPOCH}: "
                   "a simulated run has no date)")
    e.add_argument("--survey-id", default="SIM", help="SURVEY_ID of the records, at most 8 characters (default SIM)")
    e.add_argument("--gap-h", type=float, nargs=2, metavar=("START", "END"), help="leave out the records between "
                   "START and END hours (a data gap, for tests and examples)")
    e.set_defaults(func=cmd_export_mgd77)
    return e
