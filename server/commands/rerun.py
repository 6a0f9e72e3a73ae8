"""`hilbench rerun RUN_ID|RECORDING [RUN_ID|RECORDING] [--reference]`: a recorded run in Rerun's viewer,
with the bench's blueprint; with --reference its variable-step reference and the errors against it,
computed here; two runs side by side with their differences (run_pair.py), aligned at their starts, at
the snapshot the second was branched from, or by distance driven (--align). With
--web the rerun program serving the web viewer is a child that ends with this command however it ends
(Ctrl-C, SIGTERM, or killed: the kernel's parent-death signal)."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from server.errors import UserInputError

VIEWER_MEMORY_LIMIT = "25%"  # of the machine's memory, for the native viewer


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("rerun", help="open a recorded run (and its reference) in the Rerun viewer")
    parser.add_argument("source", metavar="RUN_ID|RECORDING", nargs="+",
                        help="a run id of the registry, or a recording (.mf4, .csv; an .rrd opens as it is); "
                             "two of them: both on one time axis, with their differences "
                             "(RMS and max per signal, event times printed)")
    parser.add_argument("--align", choices=("start", "snapshot", "distance"), default="start",
                        help="two runs: from their starts (default), from the snapshot the second run was "
                             "branched from, or by distance driven (cycle runs)")
    parser.add_argument("--reference", action="store_true",
                        help="with a run id: run its variable-step reference from its start with its stamped "
                             "commands, and show it and the errors beside the run (slower than real time)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--rrd", metavar="PATH", help="write an .rrd file instead of opening a viewer")
    where.add_argument("--web", action="store_true",
                       help="serve Rerun's web viewer on loopback and print its address (Ctrl-C ends it) "
                            "instead of the native viewer")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.paths import data_dir
    from server.service.registry import RUN_ID, RunRegistry
    from server.sim.scenarios.recording import read_recording
    from server.viz.config import DEFAULT_MEMORY_LIMIT
    from server.viz.recorded import log_recording, recording_names
    from server.viz.rerun_file import rrd_output
    from server.viz.rerun_server import start_native_viewer, start_web_server
    from server.viz.run_pair import align, log_pair, pair_figures, pair_markdown, pair_recording_id
    from server.viz.run_recording import RerunTarget, RunRecording

    signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM ends it as Ctrl-C does: the viewer stopped first
    registry = RunRegistry(data_dir())
    if len(args.source) > 2:
        raise UserInputError(f"hilbench rerun takes one run or recording, or two to compare, got "
                             f"{len(args.source)}")
    pair = len(args.source) == 2
    is_run = RUN_ID.match(args.source[0]) is not None
    if args.reference and (pair or not is_run):
        raise UserInputError("--reference needs a run id, one (a recording has no spec or commands to rerun)")
    paths = [_recording_path(registry, s) if RUN_ID.match(s) else Path(s) for s in args.source]
    for path in paths:
        if not path.is_file():
            raise UserInputError(f"recording {path}: no such file")
    path = paths[0]
    if path.suffix.lower() == ".rrd" and not pair:
        if args.rrd is not None:
            raise UserInputError("the source is an .rrd already; open it without --rrd")
        return _open_rrd(path, args.web)
    if pair and any(p.suffix.lower() == ".rrd" for p in paths):
        raise UserInputError("two runs are compared from their recordings (run ids, .mf4, .csv), not .rrd")
    recordings = [read_recording(p) for p in paths]
    ids = [s if RUN_ID.match(s) else p.stem for s, p in zip(args.source, paths, strict=True)]
    recording = recordings[0]
    if args.align != "start" and not pair:
        raise UserInputError("--align applies to two runs")
    alignment = align(*recordings, args.align, _snapshot_s(registry, args.source, recordings)
                      if args.align == "snapshot" else None) if pair else None
    run_id = pair_recording_id(*ids, args.align) if pair else ids[0]
    viewer = None
    with tempfile.TemporaryDirectory(prefix="hilbench-rerun-") as tmp:
        if args.rrd is not None:
            target = RerunTarget(save_dir=rrd_output(args.rrd).parent)
        else:
            viewer = (start_web_server("127.0.0.1", DEFAULT_MEMORY_LIMIT, Path(tmp)) if args.web else
                      _native_viewer(start_native_viewer, Path(tmp)))
            target = RerunTarget(grpc_url=viewer.grpc_url)
        out_name = Path(args.rrd).name if args.rrd is not None else None
        shown = RunRecording(run_id, recording_names(recording), target, out_name)
        if pair:
            figures = pair_figures(*recordings, *ids, alignment)
            log_pair(shown, *recordings, figures, alignment)
            print(pair_markdown(figures))
        else:
            log_recording(shown, recording)
        if args.reference:
            _log_reference(registry, run_id, shown, Path(tmp))
        shown.close()
        if args.rrd is not None:
            print(f"hilbench rerun: wrote {args.rrd}", file=sys.stderr)
        elif args.web:
            print(f"hilbench rerun: Rerun web viewer at {viewer.viewer_url} (Ctrl-C ends it)",
                  file=sys.stderr, flush=True)
            _wait_for_interrupt(viewer)
    return 0


def _snapshot_s(registry, sources: list[str], recordings: list) -> float:
    """With --align snapshot: the instant in run A of the snapshot run B was branched from."""
    from server.service.registry import RUN_ID
    from server.viz.run_pair import snapshot_in_a

    if not all(RUN_ID.match(s) for s in sources):
        raise UserInputError("--align snapshot needs two run ids (a recording file has no parent run)")
    row_b = registry.get(sources[1])
    return snapshot_in_a(recordings[0], sources[0], sources[1], row_b.parent_run, row_b.parent_snapshot)


def _recording_path(registry, run_id: str) -> Path:
    row = registry.get(run_id)
    if row is None:
        raise UserInputError(f"no run {run_id!r} in the registry at {registry.path}")
    if row.recording is None:
        raise UserInputError(f"run {run_id} has no recording yet (status {row.status})")
    return Path(row.recording)


def _native_viewer(start, folder: Path):
    try:
        return start(VIEWER_MEMORY_LIMIT, folder)
    except UserInputError as exc:
        raise UserInputError(f"the native viewer did not start (it needs a display): {exc}; "
                             "use --web or --rrd PATH") from None


def _log_reference(registry, run_id: str, shown, folder: Path) -> None:
    """The run's reference from its start (or, for a branch, from the snapshot it started at)."""
    from server.service.window import WindowComparison, plan_recorded_window, resolve_start
    from server.sim.reference.plant import CLOSED_LOOP_RTOL
    from server.viz.recorded import log_window
    from server.viz.run_recording import figures_markdown

    row = registry.get(run_id)
    end_s = float(row.summary.get("time_s", 0.0))
    plan = plan_recorded_window(registry, run_id, end_s - row.duration_s, end_s, max_s=None)
    window = WindowComparison(resolve_start(plan.start, folder / "log"), folder / "window", CLOSED_LOOP_RTOL,
                              plan.report_from_s)
    try:
        figures = log_window(shown, window, plan.end_step, plan.commands, compare=False,
                             progress=lambda t: print(f"... reference at {t:.1f} s of {end_s:.1f} s",
                                                      file=sys.stderr, flush=True))
    finally:
        window.close()
    print(figures_markdown(figures))


def _open_rrd(path: Path, web: bool) -> int:
    from server.viz.config import DEFAULT_MEMORY_LIMIT
    from server.viz.rerun_server import rerun_program, start_web_server

    if not web:
        subprocess.Popen([str(rerun_program()), str(path)])  # the native viewer, on its own
        return 0
    with tempfile.TemporaryDirectory(prefix="hilbench-rerun-") as tmp:
        viewer = start_web_server("127.0.0.1", DEFAULT_MEMORY_LIMIT, Path(tmp), files=(path.resolve(),))
        print(f"hilbench rerun: Rerun web viewer at {viewer.viewer_url} (Ctrl-C ends it)", file=sys.stderr,
              flush=True)
        _wait_for_interrupt(viewer)
    return 0


def _interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt


def _wait_for_interrupt(viewer) -> None:
    """Until Ctrl-C or SIGTERM (or the viewer's program ends by itself), then the program stopped."""
    try:
        while viewer.process.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
