"""``tdcr-planner export``: a run log or a plan as an MCAP recording (ROS 2 messages) for Foxglove.

``export run.csv --mcap run.mcap`` converts a run log with its ``.meta.json`` (robot, scene,
period): the channels of :data:`tdcr_planner.recording.run_messages.CHANNELS`, one message per
cycle on each, the values of the log. ``export plan.json --mcap plan.mcap`` writes the plan as
the timed motion ``run`` would track (``--rate``, the default speeds): the commanded actuation
and the planned body among the obstacles; what only a run measures is NaN.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...io.ranges import flag
from .. import CliError, make_output_folder
from ..progress import add_quiet_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a run log or a plan as an MCAP recording (ROS 2, Foxglove)")
    p.add_argument("input", type=Path, help="run.csv (with its .meta.json) or plan.json")
    p.add_argument("--mcap", type=Path, required=True, metavar="FILE", help="MCAP file to write")
    p.add_argument("--rate", type=flag("--rate"), default=None,
                   help="control rate a plan is timed at, Hz (default 25; a run log keeps its own)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --mcap")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...recording.mcap_log import export_run_log, read_mcap

    src, out = args.input, args.mcap
    if not src.exists():
        raise CliError(f"{src}: file not found")
    if out.exists() and out.resolve() == src.resolve():
        raise CliError(f"--mcap {out} is the input file: give another file")
    suffix = src.suffix.lower()
    if suffix == ".mcap":
        read_mcap(src)  # a damaged recording is refused as such, a complete one as the wrong input
        raise CliError(f"{src} is already an MCAP recording: export takes a run log (.csv) or a plan (.json)")
    if suffix not in (".csv", ".json"):
        raise CliError(f"{src}: export takes a run log (.csv) or a plan (.json)")
    if suffix == ".csv" and args.rate is not None:
        raise CliError("--rate applies to a plan; a run log keeps the rate it ran at")
    make_output_folder(out)
    n = export_run_log(src, out, overwrite=args.overwrite) if suffix == ".csv" else _export_plan(args)
    if not args.quiet:
        print(f"export: {n} cycles -> {out}", file=sys.stderr)
    return 0


def _export_plan(args: argparse.Namespace) -> int:
    """The plan ``args.input`` timed at ``--rate`` as rows (reference = command); the cycles written."""
    from ...control.reference import Reference
    from ...io.runlog import ACTUATION_COLUMNS
    from ...pipeline import DEFAULT_RATE_HZ
    from ...planning.plan import Plan
    from ...recording.mcap_log import write_rows

    plan = Plan.load(args.input)
    period = 1.0 / (DEFAULT_RATE_HZ if args.rate is None else args.rate)
    ref = Reference.from_plan(plan, period)
    rows = ({"cycle": k, "t": k * period, **{f"{p}_{a}": float(v) for p in ("ref", "cmd")
                                             for a, v in zip(ACTUATION_COLUMNS, q, strict=True)}}
            for k, q in enumerate(ref.actuation[:ref.cycles]))
    write_rows(args.mcap, plan.robot, plan.scene, period, rows, overwrite=args.overwrite)
    return ref.cycles
