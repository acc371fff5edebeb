"""``tdcr-planner estimate``: offline UKF shape estimation over an experiment log (CSV in, CSV out).

Input and output columns: :mod:`tdcr_planner.estimation.csvlog`. Rows with
bad values are reported on stderr with their line number and skipped (bad
time or encoders) or used as missing measurements (bad tip pose); the output
is still written, and the exit code is then 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..cli import CliError, add_robot_option, load_robot
from ..io import atomic_write_text


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate the backbone shape over a recorded run (CSV)")
    add_robot_option(p)
    p.add_argument("--log", type=Path, required=True, metavar="FILE.csv",
                   help="experiment log: t, q11, q12, q21, q22, z_T, tip_x, tip_y, tip_z, "
                        "dir_x, dir_y, dir_z")
    p.add_argument("--out", type=Path, required=True, metavar="shapes.csv", help="output CSV")
    p.add_argument("--points", type=int, default=6, metavar="N",
                   help="backbone points per row, at arc lengths i L / N, i = 1..N (default 6)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..estimation.csvlog import estimate_rows, read_experiment_log, shapes_header

    if args.points < 1:
        raise CliError(f"--points must be >= 1, got {args.points}")
    robot = load_robot(args.robot)
    rows, problems = read_experiment_log(args.log)
    for problem in problems:
        print(f"tdcr-planner: warning: {args.log}: {problem}", file=sys.stderr)
    lines = [",".join(shapes_header(args.points))]
    for out in estimate_rows(robot, rows, args.points):
        line, t, status, *numbers = out
        # t as read, to full precision: 6 significant digits turned clock times (1.7e9 s) into one value
        lines.append(",".join([str(line), repr(float(t)), str(status)] + [f"{v:.6f}" for v in numbers]))
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    skipped = sum(p.skipped for p in problems)
    print(f"estimate: {len(rows)} rows estimated, {skipped} skipped, "
          f"{len(problems) - skipped} used as missing measurements -> {args.out}", file=sys.stderr)
    return 1 if problems else 0
