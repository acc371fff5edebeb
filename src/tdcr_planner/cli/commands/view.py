"""``tdcr-planner view``: a self-contained interactive 3D page of a plan or a run."""

from __future__ import annotations

import argparse
from pathlib import Path

from ...io.ranges import flag
from .. import CliError, add_json_option, make_output_folder, print_written
from ..progress import add_quiet_option, fraction_progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="interactive 3D page (HTML, works offline) of a plan or a run")
    p.add_argument("input", type=Path, help="plan.json or run.csv")
    p.add_argument("--out", type=Path, required=True, help="HTML file to write")
    p.add_argument("--max-frames", type=flag("--max-frames"),
                   default=200, help="animation frames at most (default 200)")
    add_json_option(p, "what was written")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...pipeline import view

    if args.max_frames < 2:
        raise CliError(f"--max-frames must be >= 2, got {args.max_frames}")
    if not args.input.exists():
        raise CliError(f"{args.input}: file not found")
    with fraction_progress("view", quiet=args.quiet) as progress:
        view(args.input, make_output_folder(args.out), args.max_frames, progress)
    print_written(args, max_frames=args.max_frames)
    return 0
