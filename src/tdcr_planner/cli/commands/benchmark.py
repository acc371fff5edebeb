"""``tdcr-planner benchmark``: a planning campaign on Dask into an OMPL benchmark database, or its report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ...io.ranges import flag
from .. import CliError, add_engine_options, add_robot_option, load_robot, make_output_folder
from ..progress import add_quiet_option, progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("benchmark", help="plan many scenes x methods x seeds (on Dask) into an OMPL-schema "
                       "SQLite database; or --report one")
    p.add_argument("--scenes", nargs="+", metavar="DIR|FILE|generated:FAMILY:COUNT[:SEED]",
                   help="scene folders (every *.toml), scene files, built-in names (case1..), or generated "
                   "families (sparse, dense, narrow, bent; SEED default 0)")
    p.add_argument("--methods", default="code", metavar="METHOD[:KEY=VALUE...],...",
                   help="planner configurations, e.g. code,code:preset=paper,de:preset=paper,rrtstar "
                   "(default: code)")
    p.add_argument("--runs", type=flag("--runs"),
                   default=1, metavar="K", help="seeds per scene and method (default 1)")
    p.add_argument("--seed", type=flag("--seed"),
                   default=0, help="first seed; runs use SEED .. SEED+K-1 (default 0)")
    p.add_argument("--time-budget", type=flag("--time-budget"), default=None, metavar="S",
                   help="every method's time budget, s (default: each method's own); not the paper "
                   "preset's (code:preset=paper, de:preset=paper): the paper's one full search")
    p.add_argument("--db", type=Path, default=Path("results.db"),
                   help="SQLite results database (default: results.db)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in --db, skipping its finished runs")
    p.add_argument("--plans", type=Path, default=None, metavar="DIR",
                   help="folder of the plan files (default: <db stem>_plans beside the database)")
    add_engine_options(p, "this machine's cores; 1: in this process, one run after another")
    p.add_argument("--run-timeout", type=flag("--run-timeout"), default=None, metavar="S",
                   help="stop a run on a cluster after S s, record it and retry it once (default 300)")
    p.add_argument("--report", type=Path, default=None, metavar="DB",
                   help="only rebuild the summary and figures of this database into --out")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write summary.md, summary.json and the figures here")
    add_quiet_option(p)
    add_robot_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...campaign import (
        DEFAULT_RUN_TIMEOUT_S,
        Engine,
        ResultsDB,
        markdown_summary,
        parse_methods,
        parse_scenes,
        run_campaign,
        summarise,
        write_report,
    )

    if args.report is not None:
        if args.out is None:
            raise CliError("--report needs --out DIR")
        report = write_report(args.report, make_output_folder(args.out, folder=True))
        print(json.dumps({"report": str(args.report), "wrote": report["files"]}))
        return 0
    if not args.scenes:
        raise CliError("benchmark needs --scenes (or --report DB --out DIR)")
    robot = load_robot(args.robot)
    methods = parse_methods(args.methods)
    scenes = parse_scenes(args.scenes, robot)
    timeout = args.run_timeout if args.run_timeout is not None else DEFAULT_RUN_TIMEOUT_S
    uncut = [m.name for m in methods if m.full_search]
    if args.time_budget is not None and uncut and not args.quiet:
        print(f"tdcr-planner: --time-budget {args.time_budget:g} s does not apply to {', '.join(uncut)}: "
              "the paper preset is the paper's one full search", file=sys.stderr)
    for out, folder in ((args.db, False), (args.plans, True), (args.out, True)):
        if out is not None:
            make_output_folder(out, folder)
    engine = Engine(workers=args.workers, scheduler=args.scheduler, timeout_s=timeout)
    bar = progress_bar(None, "benchmark", quiet=args.quiet, unit="run")
    failed = 0

    def on_start(todo: int, skipped: int) -> None:
        bar.reset(total=todo)
        if skipped:
            bar.set_description(f"benchmark ({skipped} done before)")

    def on_run(spec, outcome) -> None:
        nonlocal failed
        failed += not outcome.solved
        bar.update(1)
        bar.set_postfix_str(f"failed {failed}")

    with bar:
        result = run_campaign(robot, scenes, methods, args.db, runs=args.runs, time_budget_s=args.time_budget,
                              seed=args.seed, engine=engine, resume=args.resume, plans_dir=args.plans,
                              on_start=on_start, on_run=on_run, progress=False)  # the bar above
    if args.out is not None:
        write_report(args.db, args.out)
    with ResultsDB(args.db) as db:
        print(markdown_summary(summarise(db.rows()), f"Campaign summary: {args.db.name}"))
    print(json.dumps({"db": str(args.db), "runs": result.total, "ran": result.ran, "skipped": result.skipped,
                      "failed": result.failed, "crashed": result.crashed, "retried": result.retried,
                      "wall_s": round(result.wall_s, 2),
                      "engine": result.engine}))
    return 0
