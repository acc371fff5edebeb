"""``tdcr-planner reproduce``: rerun one of the paper's tables (or all) into a folder.

A folder that holds an earlier run's files of the table (its ``OUTPUTS``: a
second run with fewer seeds would leave the first one's plans and logs beside
its own) is refused, exit 2, naming what is there; ``--overwrite`` removes those
files first and says so. Other files in the folder are left alone.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ...io.files import to_jsonable
from ...io.ranges import flag
from ...io.wording import plural
from .. import CliError, add_engine_options, add_plant_option, make_output_folder
from ..progress import add_quiet_option, fraction_progress

#: The tables that simulate the robot, and so take ``--plant``.
PLANT_TABLES = ("table4", "table5")


def register(sub: argparse._SubParsersAction) -> None:
    from ...experiments import TABLES

    p = sub.add_parser("reproduce", help="reproduce a table of the paper (Markdown, JSON, figures)")
    p.add_argument("table", help=f"one of: {', '.join(sorted(TABLES))}, all")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--runs", type=flag("--runs"),
                   default=None, help="seeds per method (default: the table's own)")
    p.add_argument("--quick", action="store_true", help="fewer seeds and iterations, for a first look")
    add_engine_options(p, "the tables' runs one after another in this process; the same results either way")
    add_plant_option(p)  # table4 and table5 only
    p.add_argument("--overwrite", action="store_true",
                   help="remove the table's files of an earlier run in --out first "
                        "(default: refuse the folder)")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...campaign.engine import Engine
    from ...experiments import TABLES, get_table

    if args.plant is not None and args.table not in PLANT_TABLES:
        raise CliError(f"--plant applies to {' and '.join(PLANT_TABLES)}, not {args.table}")
    if args.table != "all" and args.table not in TABLES:
        raise CliError(f"unknown table {args.table!r} (valid: {', '.join(sorted(TABLES))}, all)")
    workers = 1 if args.workers is None and args.scheduler is None else args.workers
    options = {} if args.plant is None else {"plant": args.plant}
    _clear_earlier_results(args.table, args.out, args.overwrite)
    make_output_folder(args.out, folder=True)
    with Engine(workers=workers, scheduler=args.scheduler) as engine, \
            fraction_progress(f"reproduce {args.table}", quiet=args.quiet) as progress:
        if args.table == "all":
            from ...experiments.report import reproduce_all

            summary = reproduce_all(args.out, args.runs, args.quick, progress, engine=engine)
        else:
            summary = get_table(args.table)(args.out, args.runs, args.quick, progress, engine=engine,
                                            **options)
    print(json.dumps(to_jsonable({"table": args.table, "out": str(args.out), **summary}), indent=1))
    # A failed table of `all` is in REPORT.md with its error; the exit code says so too.
    return 4 if args.table == "all" and summary["failed"] else 0


def _clear_earlier_results(table: str, out: Path, overwrite: bool) -> None:
    """Refuse ``out`` if it holds an earlier run's files of ``table``; with ``overwrite``, remove them."""
    from ...experiments import earlier_results

    found = earlier_results(table, out)
    if not found:
        return
    files = [f for group in found.values() for f in group]
    what = ", ".join(g if len(fs) == 1 and str(fs[0].relative_to(out)) == g else f"{len(fs)} x {g}"
                     for g, fs in found.items())
    if not overwrite:
        raise CliError(f"--out {out} holds the results of an earlier `reproduce {table}` ({what}); "
                       "a new run would mix its files with them: give another --out, or --overwrite "
                       "to remove them first")
    for f in files:
        f.unlink()
    print(f"tdcr-planner: --overwrite: removed {plural(len(files), 'file')} of an earlier "
          f"`reproduce {table}` from {out} ({what})", file=sys.stderr)
