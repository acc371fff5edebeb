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

from ..cli import CliError, add_robot_option, add_shape_model_option, load_robot, make_output_folder
from ..io import atomic_writer
from ..progress import progress_bar

#: Most backbone points per output row (each is three columns).
MAX_POINTS = 1000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate the backbone shape over a recorded run (CSV)")
    add_robot_option(p)
    p.add_argument("--log", type=Path, required=True, metavar="FILE.csv",
                   help="experiment log: t, q11, q12, q21, q22, z_T, tip_x, tip_y, tip_z, "
                        "dir_x, dir_y, dir_z")
    p.add_argument("--out", type=Path, required=True, metavar="shapes.csv", help="output CSV")
    add_shape_model_option(p)
    p.add_argument("--points", type=int, default=6, metavar="N",
                   help="backbone points per row, at arc lengths i L / N, i = 1..N (default 6)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ConfigError
    from ..estimation.calibrated import make_estimator
    from ..estimation.csvlog import LogProblem, estimate_rows, iter_experiment_log, shapes_header

    if not 1 <= args.points <= MAX_POINTS:
        raise CliError(f"--points must be in 1..{MAX_POINTS}, got {args.points}")
    robot = load_robot(args.robot)
    estimator = make_estimator(robot, args.shape_model)
    if args.out.resolve() == args.log.resolve():
        raise CliError(f"--out {args.out} is the input log: give another file")
    try:
        raw = args.log.open("rb")
    except FileNotFoundError:
        raise ConfigError(f"{args.log}: file not found") from None
    counts = {"rows": 0, "problems": 0, "skipped": 0}

    def rows(stream, progress):
        """The usable rows, reporting each problem on stderr as it is met."""
        for k, item in enumerate(stream):
            if k % 1000 == 0:
                progress.update(raw.tell() - progress.n)
            if isinstance(item, LogProblem):
                counts["problems"] += 1
                counts["skipped"] += item.skipped
                progress.write(f"tdcr-planner: warning: {args.log}: {item}", file=sys.stderr)
            else:
                counts["rows"] += 1
                yield item

    # Streamed in both directions, so memory does not grow with the log: rows are read, estimated and
    # written one at a time; the output appears (renamed from a temporary file) only when complete.
    size = args.log.stat().st_size
    make_output_folder(args.out)
    with raw, progress_bar(size, "estimate", unit="B") as progress, \
            atomic_writer(args.out, "w", encoding="utf-8", newline="") as out:
        out.write(",".join(shapes_header(args.points, estimator.state_names)) + "\n")
        for line, t, status, *numbers in estimate_rows(robot, rows(iter_experiment_log(raw, str(args.log),
                                                                                        robot), progress),
                                                       args.points, estimator):
            # t as read, to full precision: 6 significant digits turned clock times (1.7e9 s) into one value
            cells = [str(line), repr(float(t)), str(status)] + [f"{v:.6f}" for v in numbers]
            out.write(",".join(cells) + "\n")
        progress.update(size - progress.n)
    print(f"estimate: {counts['rows']} rows estimated, {counts['skipped']} skipped, "
          f"{counts['problems'] - counts['skipped']} used as missing measurements -> {args.out}",
          file=sys.stderr)
    return 1 if counts["problems"] else 0
