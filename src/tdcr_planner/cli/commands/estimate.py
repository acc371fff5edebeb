"""``tdcr-planner estimate``: offline UKF shape estimation over an experiment log (CSV in, CSV out).

Input and output columns: :mod:`tdcr_planner.estimation.csvlog`. Rows with
bad values (absurd ones and encoders outside the robot's limits included) are
reported on stderr with their line number and skipped (bad time or encoders)
or used as missing measurements (bad tip pose); the output is still written,
and the exit code is then 1. The log is streamed (memory does not grow with
its size), with a progress bar on a terminal.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ...io.files import atomic_writer
from ...io.ranges import flag
from ...io.wording import plural
from .. import CliError, add_robot_option, add_shape_model_option, load_robot, make_output_folder
from ..progress import add_quiet_option, progress_bar

Row = dict[str, float]  # a run-log row: column -> value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate the backbone shape over a recorded run (CSV)")
    add_robot_option(p)
    p.add_argument("--log", type=Path, required=True, metavar="FILE.csv",
                   help="experiment log: t, q11, q12, q21, q22, z_T, tip_x, tip_y, tip_z, "
                        "dir_x, dir_y, dir_z")
    p.add_argument("--out", type=Path, required=True, metavar="shapes.csv", help="output CSV")
    add_shape_model_option(p)
    p.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                   help="also write the estimated shapes as an MCAP recording (the body on /tdcr/scene, "
                        "the tip on /tdcr/tip/estimated; Foxglove, ros2 bag)")
    p.add_argument("--points", type=flag("--points", "estimate"), default=6, metavar="N",
                   help="backbone points per row, at arc lengths i L / N, i = 1..N (default 6)")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ...errors import ConfigError
    from ...estimation.calibrated_model import make_estimator
    from ...estimation.csvlog import (
        format_shape_rows,
        iter_log_chunks,
        observation_arc_lengths,
        shapes_header,
    )
    from ...estimation.offline import estimate_chunks

    robot = load_robot(args.robot)
    estimator = make_estimator(robot, args.shape_model)
    if args.out.resolve() == args.log.resolve():
        raise CliError(f"--out {args.out} is the input log: give another file")
    try:
        raw = args.log.open("rb")
    except FileNotFoundError:
        raise ConfigError(f"{args.log}: file not found") from None
    counts = {"rows": 0, "problems": 0, "skipped": 0, "no_tip": 0}

    def chunks(progress):
        """The log in chunks, reporting each chunk's problems on stderr as it is read."""
        for chunk in iter_log_chunks(raw, str(args.log), robot):
            progress.update(raw.tell() - progress.n)
            counts["rows"] += len(chunk.line)
            counts["no_tip"] += int(np.isnan(chunk.z[:, 0]).sum())  # empty tip cells or a bad tip pose
            for problem in chunk.problems:
                counts["problems"] += 1
                counts["skipped"] += problem.skipped
                progress.write(f"tdcr-planner: warning: {args.log}: {problem}", file=sys.stderr)
            yield chunk

    # Streamed in both directions, so memory does not grow with the log: chunks of rows are read,
    # estimated and written in turn; the output appears (renamed from a temporary file) only when complete.
    size = args.log.stat().st_size
    make_output_folder(args.out)
    s = observation_arc_lengths(robot, args.points)
    with raw, progress_bar(size, "estimate", quiet=args.quiet, unit="B") as progress, \
            atomic_writer(args.out, "w", encoding="utf-8", newline="") as out, _recording(args, robot) as rec:
        out.write(",".join(shapes_header(args.points, estimator.state_names)) + "\n")
        for block in estimate_chunks(robot, chunks(progress), s, estimator):
            out.write(format_shape_rows(block.line, block.t, block.status, block.numbers))
            if rec is not None:
                rec(_shape_rows(block, len(estimator.state_names), args.points))
        progress.update(size - progress.n)
    print(f"estimate: {counts['rows']} rows estimated, {counts['skipped']} skipped, "
          f"{counts['problems'] - counts['skipped']} used as missing measurements; "
          f"{plural(counts['no_tip'], 'row')} without a tip pose -> {args.out}",
          file=sys.stderr)
    return 1 if counts["problems"] else 0


@contextmanager
def _recording(args: argparse.Namespace, robot) -> Iterator[Callable[[Iterable[Row]], None] | None]:
    """``write(rows)`` of run-log rows into ``--mcap`` while the block runs; None without it."""
    if args.mcap is None:
        yield None
        return
    from ...recording.mcap_log import McapLog
    from ...recording.run_messages import RunMessages
    from ...world.scene import Scene

    make_output_folder(args.mcap)
    builder = RunMessages(robot, Scene(), period=1.0)  # no obstacles: the period paces nothing
    with McapLog(args.mcap, overwrite=True) as log:  # as --out is replaced
        def write(rows: Iterable[Row]) -> None:
            for row in rows:
                log.write(builder.messages(row))

        yield write


def _shape_rows(block, n_state: int, n_points: int) -> Iterator[Row]:
    """The run-log rows (``est_body_i_*``, ``est_tip_*``, mm) of a block of estimated shapes."""
    points = block.numbers[:, n_state:n_state + 3 * n_points].reshape(len(block.t), n_points, 3)
    for line, t, body in zip(block.line, block.t, points, strict=True):
        row = {"cycle": float(line), "t": float(t)}
        row.update({f"est_body_{i}_{c}": float(v) for i, p in enumerate(body)
                    for c, v in zip("xyz", p, strict=True)})
        row.update({f"est_tip_{c}": float(v) for c, v in zip("xyz", body[-1], strict=True)})
        yield row
