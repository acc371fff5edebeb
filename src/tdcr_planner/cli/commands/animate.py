"""``tdcr-planner animate``: an animated GIF of a run (or a plan)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ...io.ranges import flag
from .. import CliError, add_json_option, make_output_folder, print_written
from ..progress import add_quiet_option, fraction_progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("animate", help="animated GIF of a run log (or a plan)")
    p.add_argument("input", type=Path, help="run.csv or plan.json")
    p.add_argument("--out", type=Path, required=True, help="GIF file to write")
    p.add_argument("--max-frames", type=flag("--max-frames"),
                   default=120, help="frames at most (default 120)")
    p.add_argument("--fps", type=flag("--fps"), default=15, help="frames per second (default 15)")
    add_json_option(p, "what was written")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...viz.animate import write_gif
    from ...viz.views import view_data

    if not args.input.exists():
        raise CliError(f"{args.input}: file not found")
    data = view_data(args.input)
    with fraction_progress("animate", quiet=args.quiet) as progress:
        write_gif(data, make_output_folder(args.out), args.max_frames, args.fps, progress)
    print_written(args, max_frames=args.max_frames, fps=args.fps)
    return 0
