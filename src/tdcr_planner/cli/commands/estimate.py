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
from pathlib import Path

from ...io.files import atomic_writer
from ...io.ranges import flag
from ...io.wording import plural
from .. import CliError, add_robot_option, add_shape_model_option, load_robot, make_output_folder
from ..progress import add_quiet_option, progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate the backbone shape over a recorded run (CSV)")
    add_robot_option(p)
    p.add_argument("--log", type=Path, required=True, metavar="FILE.csv",
                   help="experiment log: t, q11, q12, q21, q22, z_T, tip_x, tip_y, tip_z, "
                        "dir_x, dir_y, dir_z")
    p.add_argument("--out", type=Path, required=True, metavar="shapes.csv", help="output CSV")
    add_shape_model_option(p)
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
            atomic_writer(args.out, "w", encoding="utf-8", newline="") as out:
        out.write(",".join(shapes_header(args.points, estimator.state_names)) + "\n")
        for block in estimate_chunks(robot, chunks(progress), s, estimator):
            out.write(format_shape_rows(block.line, block.t, block.status, block.numbers))
        progress.update(size - progress.n)
    print(f"estimate: {counts['rows']} rows estimated, {counts['skipped']} skipped, "
          f"{counts['problems'] - counts['skipped']} used as missing measurements; "
          f"{plural(counts['no_tip'], 'row')} without a tip pose -> {args.out}",
          file=sys.stderr)
    return 1 if counts["problems"] else 0
