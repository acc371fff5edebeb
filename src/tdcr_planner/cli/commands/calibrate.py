"""``tdcr-planner calibrate``: fit the shape model (model.toml) to a run recorded with body markers.

Input and method: :mod:`tdcr_planner.estimation.calibration`; output fields:
:mod:`tdcr_planner.estimation.calibrated_model`. Rows with bad time, encoder or tip
cells are reported on stderr with their line number (exit code 1, the model
is still written); a log that cannot calibrate (a marker column missing or
extra, a marker never seen, a marker cell that is not a number) is refused
with one line naming the column (exit 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import CliError, add_robot_option, load_robot, make_output_folder


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit the shape model to a recorded run with body markers (CSV)")
    add_robot_option(p)
    p.add_argument("--log", type=Path, required=True, metavar="calib.csv",
                   help="experiment log (the estimate input) plus marker columns m1_x, m1_y, m1_z, ..., mK_z "
                        "(mm; three empty cells: marker not seen)")
    p.add_argument("--marker-arc-lengths", required=True, metavar="s1,...,sK",
                   help="arc length of each marker from the start of segment 1, mm")
    p.add_argument("--out", type=Path, required=True, metavar="model.toml", help="calibrated model to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...estimation.calibration import calibrate
    from ...io.files import atomic_write_text

    robot = load_robot(args.robot)
    if args.out.resolve() == args.log.resolve():
        raise CliError(f"--out {args.out} is the input log: give another file")
    model, log = calibrate(robot, args.log, args.marker_arc_lengths)
    for problem in log.problems:
        print(f"tdcr-planner: warning: {args.log}: {problem}", file=sys.stderr)
    atomic_write_text(make_output_folder(args.out), model.to_toml())
    c = model.calibration
    print(f"calibrate: {c['rows']} rows with markers, {len(log.arc_lengths)} markers; body fit "
          f"{c['marker_fit_rmse_mm']:.3f} mm RMS, prior alone {c['prior_cv_rmse_mm']:.3f} mm RMS "
          f"(cross-validated; degree {model.degree}, ridge {model.ridge:g}); residual decay "
          f"{model.decay:.3f} per row -> {args.out}", file=sys.stderr)
    return 1 if log.problems else 0
