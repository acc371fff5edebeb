"""Campaigns: run specs and keys, the OMPL-schema database, the Dask engine, resume, report, reproduce."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.campaign import (
    Engine,
    MethodConfig,
    PlannerStatus,
    ResultsDB,
    RunOutcome,
    RunRow,
    build_runs,
    parse_methods,
    parse_scenes,
    run_campaign,
    summarise,
    write_report,
)
from tdcr_planner.campaign import engine as engine_module
from tdcr_planner.campaign.database import OMPL_RUN_COLUMNS, OUR_RUN_COLUMNS
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError
from tdcr_planner.world.scene import load_scene

#: Short, repeatable runs: the paper preset has no time budget; few generations.
FAST = "code:preset=paper:maxiter=4"
#: What OMPL's ompl_benchmark_statistics (2.0.2) creates: table -> its base columns.
OMPL_TABLES = {"experiments": ["id", "name", "totaltime", "timelimit", "memorylimit", "runcount", "version",
                               "hostname", "cpuinfo", "date", "seed", "setup"],
               "plannerConfigs": ["id", "name", "settings"], "enums": ["name", "value", "description"],
               "runs": ["id", "experimentid", "plannerid"], "progress": ["runid", "time"]}


def unreachable_scene():
    """case1 with a goal far out of the robot's reach: plan() raises UnreachableError."""
    return replace(load_scene("case1").with_endpoints(goal=[0.0, 0.0, 2000.0]), name="unreachable")


def key_results(db: Path) -> dict[str, tuple]:
    """run_key -> every result column that does not depend on the machine's speed."""
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT run_key, status, solved, solution_length, gamma, certified_clearance, "
                            "goal_error, fitness, error FROM runs").fetchall()
    return {r[0]: r[1:] for r in rows}


def test_parse_methods_options_and_errors():
    m = parse_methods("code,de:preset=paper,code:preset=paper:maxiter=50:key-frames=5")
    assert [c.name for c in m] == ["code", "de:preset=paper", "code:key_frames=5:maxiter=50:preset=paper"]
    assert m[2].options == {"preset": "paper", "maxiter": 50, "key_frames": 5}
    for text, message in (("nope", "unknown method 'nope'"), ("code:preset", "options are KEY=VALUE"),
                          ("code:preset=fast", "unknown preset 'fast'"),
                          ("de:speed=3", "de has no option 'speed'"),
                          ("code,code", "given twice"), ("code,,de", "empty method name")):
        with pytest.raises(ConfigError, match=message):
            parse_methods(text)


def test_parse_scenes_and_run_keys(tmp_path):
    robot = Robot.default()
    (tmp_path / "a.toml").write_text(load_scene("case2").to_toml())
    (tmp_path / "b.toml").write_text(load_scene("case1").to_toml())
    scenes = parse_scenes([str(tmp_path), "case3", "generated:sparse:2:5"], robot)
    assert [s.name for s in scenes] == ["case2", "case1", "case3", "sparse-000", "sparse-001"]  # files sorted
    for bad, message in (("generated:sparse", "generated:FAMILY:COUNT"),
                         ("generated:round:2", "unknown family"),
                         ("generated:sparse:0", r"COUNT must be in 1\.\.100000, got 0"),
                         ("generated:sparse:1000000000:0", r"COUNT must be in 1\.\.100000, got 1000000000"),
                         (str(tmp_path / "none"), "no such file")):
        with pytest.raises(ConfigError, match=message):
            parse_scenes([bad], robot)
    runs = build_runs(robot, scenes[:2], parse_methods("code,de"), 2, time_budget_s=3.0, seed=7)
    assert len(runs) == 8 and len({r.key for r in runs}) == 8 and [r.seed for r in runs[:2]] == [7, 8]
    # The key names the content: a scene's name does not change it, the budget and the seed do.
    renamed = replace(load_scene("case2"), name="other")
    again = build_runs(robot, [renamed], parse_methods("code"), 1, time_budget_s=3.0, seed=7)[0]
    assert again.key == runs[0].key
    assert build_runs(robot, [renamed], parse_methods("code"), 1, seed=7)[0].key != runs[0].key


def test_a_campaign_time_budget_does_not_cut_the_paper_presets_full_search():
    from tdcr_planner.campaign import execute_run

    robot, scene = Robot.default(), load_scene("case1")
    methods = parse_methods("code,code:preset=paper:maxiter=3")
    cut, paper = build_runs(robot, [scene], methods, 1, time_budget_s=1e-3)
    assert cut.options == {"time_budget_s": 1e-3} and paper.options == {"preset": "paper", "maxiter": 3}
    # Its run is the same run, and key, whatever the campaign's budget.
    assert paper.key == build_runs(robot, [scene], methods[1:2], 1)[0].key
    outcome = execute_run(paper)  # a 1 ms budget would have stopped it after one generation
    assert [a["nit"] for a in outcome.plan.info["attempts"]] == [3]


def test_benchmark_says_which_methods_its_time_budget_leaves_uncut(tmp_path, capsys):
    argv = ["benchmark", "--scenes", "case1", "--methods", "code:preset=paper:maxiter=2", "--workers", "1",
            "--time-budget", "5", "--db", str(tmp_path / "r.db")]
    assert main(argv) == 0
    assert ("--time-budget 5 s does not apply to code:maxiter=2:preset=paper: the paper preset is the "
            "paper's one full search") in capsys.readouterr().err


def test_database_has_ompl_schema_and_a_failing_run_is_recorded(tmp_path):
    db = tmp_path / "results.db"
    result = run_campaign(Robot.default(), [load_scene("case1"), unreachable_scene()], parse_methods(FAST),
                          db, runs=2, engine=Engine(workers=1))
    assert (result.total, result.ran, result.failed, result.crashed) == (4, 4, 2, 2)
    conn = sqlite3.connect(db)  # plain sqlite3, as OMPL's tools and Planner Arena open it
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert set(OMPL_TABLES) <= tables
    for table, columns in OMPL_TABLES.items():
        have = [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]
        assert have[:len(columns)] == columns
    run_columns = {r[1]: r[2] for r in conn.execute("PRAGMA table_info(runs)")}
    assert all(run_columns[c] == t for c, t in OMPL_RUN_COLUMNS.items())
    assert {"certified_clearance", "gamma", "goal_error", "plan_path"} <= set(run_columns)
    assert conn.execute("SELECT description FROM enums WHERE name = 'status' AND value = 6").fetchone() == \
        ("Exact solution",)
    rows = conn.execute("SELECT e.name, r.status, r.solved, r.error, r.plan_path, r.certified_clearance, "
                        "r.solution_clearance FROM runs r JOIN experiments e ON e.id = r.experimentid "
                        "ORDER BY r.id").fetchall()
    good = [r for r in rows if r[0] == "case1"]
    bad = [r for r in rows if r[0] != "case1"]
    assert all(r[1] in (PlannerStatus.EXACT_SOLUTION, PlannerStatus.APPROXIMATE_SOLUTION) and r[5] == r[6]
               and (tmp_path / r[4]).is_file() for r in good)
    assert all(r[1] == PlannerStatus.CRASH and r[2] == 0 and "UnreachableError" in r[3] and r[4] is None
               for r in bad) and len(bad) == 2
    progress = conn.execute("SELECT iterations, time, best_cost FROM progress "
                            "ORDER BY runid, time").fetchall()
    assert [p[0] for p in progress] == [1, 2, 3, 4] * 2  # one row per generation of each planned run
    assert all(a[1] < b[1] for a, b in zip(progress[:3], progress[1:4], strict=True))
    # The best certified cost so far: None until the first certified incumbent, then non-increasing.
    costs = [p[2] for p in progress[:4]]
    known = [c for c in costs if c is not None]
    assert costs[len(costs) - len(known):] == known and all(np.diff(known) <= 1e-9)
    conn.close()
    from ompl.tools import computeViews  # OMPL's own script reads it

    computeViews(str(db), False)
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT COUNT(*) FROM bestPlannerConfigs").fetchone()[0] == 1
    with pytest.raises(ConfigError, match="pass --resume"):
        run_campaign(Robot.default(), [load_scene("case1")], parse_methods(FAST), db,
                     engine=Engine(workers=1))


def _crash_or_hang(item: int) -> int:
    if item == 1:
        os._exit(3)  # the worker process dies
    if item == 2:
        time.sleep(60)
    return item * 10


def _profiling(dask_worker) -> bool:
    return any(dask_worker.periodic_callbacks[name].is_running()
               for name in ("profile", "profile-cycle") if name in dask_worker.periodic_callbacks)


def _timers(dask_worker=None, dask_scheduler=None) -> dict:
    server = dask_worker if dask_worker is not None else dask_scheduler
    callbacks = server.periodic_callbacks
    return {name: callbacks[name].callback_time for name in engine_module._TIMERS_MS if name in callbacks}


def _stealing(dask_scheduler) -> bool:
    return "stealing" in dask_scheduler.extensions


@pytest.mark.slow
def test_local_cluster_of_two_matches_serial_and_retries_dead_workers_and_timeouts(tmp_path):
    robot = Robot.default()
    scenes = [load_scene("case1"), load_scene("case2"), unreachable_scene()]
    methods = parse_methods(f"{FAST},de:preset=paper:maxiter=4")
    run_campaign(robot, scenes, methods, tmp_path / "serial.db", engine=Engine(workers=1))
    with Engine(workers=2) as engine:
        par = run_campaign(robot, scenes, methods, tmp_path / "dask.db", engine=engine)
        assert par.engine == "local Dask cluster of 2 worker processes" and par.ran == 6
        # every worker's heap is tuned (engine._tune_heap: the planners ran 1.2-1.4x slower without)
        # and its profiler stopped
        assert set(engine._client.run(engine_module._setup_worker).values()) == {True}
        assert set(engine._client.run(_profiling).values()) == {False}
        # the housekeeping timers of the workers, the nannies and the scheduler slowed, no work stealing
        quiet = {name: float(ms) for name, ms in engine_module._TIMERS_MS.items()}
        servers = [*engine._client.run(_timers).values(), *engine._client.run(_timers, nanny=True).values()]
        assert servers == [quiet] * 4
        assert engine._client.run_on_scheduler(_timers) == {k: quiet[k] for k in ("tick", "monitor")}
        assert not engine._client.run_on_scheduler(_stealing)
        engine.timeout_s = 2.0  # for the item that hangs; the plans above may take longer on a busy machine
        got = list(engine.run(_crash_or_hang, [0, 1, 2, 3]))
    assert key_results(tmp_path / "serial.db") == key_results(tmp_path / "dask.db")
    final = {r.index: r for r in got if r.final}
    assert final[0].value == 0 and final[3].value == 30
    assert (final[1].failure, final[1].attempt) == ("crash", 2)
    assert (final[2].failure, final[2].attempt) == ("timeout", 2)
    assert sorted((r.index, r.failure) for r in got if not r.final) == [(1, "crash"), (2, "timeout")]


@pytest.mark.slow
def test_timed_out_runs_are_recorded_and_retried_once(tmp_path):
    db = tmp_path / "t.db"
    with Engine(workers=2, timeout_s=0.5) as engine:
        res = run_campaign(Robot.default(), [load_scene("case3")], parse_methods("code:preset=paper"), db,
                           engine=engine)
    assert (res.ran, res.retried, res.failed, res.crashed) == (1, 1, 1, 1)
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT status, attempts, time FROM runs").fetchone() == \
            (PlannerStatus.TIMEOUT, 2, None)
        assert conn.execute("SELECT attempt, status FROM failed_attempts").fetchall() == \
            [(1, PlannerStatus.TIMEOUT)]


@pytest.mark.slow
def test_resume_after_a_killed_campaign_completes_without_duplicates(tmp_path):
    db = tmp_path / "r.db"
    campaign = ["benchmark", "--scenes", "case1", "case2", "case3", "generated:sparse:3:1", "--methods",
                "code:preset=paper:maxiter=30", "--runs", "2", "--db", str(db), "--quiet"]
    script = Path(sys.executable).with_name("tdcr-planner")
    proc = subprocess.Popen([str(script), *campaign, "--workers", "2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            try:
                with sqlite3.connect(db) as conn:
                    if conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0] >= 2:
                        break
            except sqlite3.OperationalError:  # not created yet, or being written
                pass
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client and its workers, mid-campaign
        proc.wait()
    with sqlite3.connect(db) as conn:
        before = dict(conn.execute("SELECT run_key, id FROM runs").fetchall())
    assert 2 <= len(before) < 12
    assert main([*campaign, "--workers", "1"]) == 2  # refused without --resume
    assert main([*campaign, "--workers", "1", "--resume"]) == 0
    with sqlite3.connect(db) as conn:
        keys = [r[0] for r in conn.execute("SELECT run_key FROM runs")]
        after = dict(conn.execute("SELECT run_key, id FROM runs").fetchall())
    assert len(keys) == len(set(keys)) == 12
    assert all(after[k] == i for k, i in before.items())  # the runs done before the kill are kept as were


def test_report_rebuilds_summary_and_figures(tmp_path, capsys):
    db = tmp_path / "rep.db"
    run_campaign(Robot.default(), [load_scene("case1"), unreachable_scene()],
                 [MethodConfig("code", {"preset": "paper", "maxiter": 4})], db, runs=2,
                 engine=Engine(workers=1))
    with ResultsDB(db) as results:
        summary = summarise(results.rows())
    s = summary["code:maxiter=4:preset=paper"]
    assert (s["runs"], s["crashes"], s["scenes"]) == (4, 2, 2)
    rate = s["success_rate"]
    assert rate["value"] == s["successes"] / 4 and rate["low"] <= rate["value"] <= rate["high"]
    out = tmp_path / "report"
    assert main(["benchmark", "--report", str(db), "--out", str(out)]) == 0
    wrote = json.loads(capsys.readouterr().out)["wrote"]
    assert sorted(Path(f).name for f in wrote) == ["anytime.json", "cost_time.png", "gamma.png", "length.png",
                                                   "success.png", "success_time.png", "summary.json",
                                                   "summary.md", "time.png"]
    text = (out / "summary.md").read_text()
    assert "`code:maxiter=4:preset=paper` | 2 | 4 |" in text and "bootstrap 95% intervals" in text
    assert write_report(db, out)["summary"] == json.loads((out / "summary.json").read_text())
    assert main(["benchmark", "--report", str(tmp_path / "missing.db"), "--out", str(out)]) == 2
    assert "no such database file" in capsys.readouterr().err


def test_an_ompl_methods_progress_is_stored_and_drawn_by_the_report(tmp_path):
    db = tmp_path / "anytime.db"
    methods = [MethodConfig("cspace-rrtconnect", {"time_budget_s": 4.0, "simplify_s": 0.5}),
               MethodConfig("code", {"preset": "paper", "maxiter": 4})]
    run_campaign(Robot.default(), [load_scene("case1")], methods, db, engine=Engine(workers=1))
    with ResultsDB(db) as results:
        rows, progress = results.rows(), results.progress()
    ompl = next(r for r in rows if r["planner"].startswith("cspace"))
    assert ompl["solved"]
    mine = progress[ompl["id"]]
    costs = [c for _, _, c in mine if c is not None]
    assert costs and all(np.diff(costs) <= 1e-9)  # simplification only shortens
    assert [t for t, _, _ in mine] == sorted(t for t, _, _ in mine) and mine[-1][0] <= ompl["time"]
    code = next(r for r in rows if r["planner"].startswith("code"))
    assert len(progress[code["id"]]) == 4  # a generation each
    if code["solved"]:  # the last row's cost is the written plan's, certified
        assert progress[code["id"]][-1][2] == pytest.approx(code["fitness"])
    out = tmp_path / "report"
    write_report(db, out)
    curves = json.loads((out / "anytime.json").read_text())
    c = curves[ompl["planner"]]
    assert c["success_rate"][0] == 0.0 and c["success_rate"][-1] == 1.0
    assert c["median_best_cost"][-1] == pytest.approx(costs[-1])
    assert (out / "success_time.png").is_file() and (out / "cost_time.png").is_file()


def test_summary_lists_methods_in_the_campaigns_order_whatever_order_they_finished_in(tmp_path):
    db = tmp_path / "order.db"
    methods = parse_methods(f"{FAST},de:preset=paper:maxiter=4")
    run_campaign(Robot.default(), [load_scene("case1")], methods, db, engine=Engine(workers=1))
    with sqlite3.connect(db) as conn:  # CoDE's run finishing last, as on a cluster it may
        conn.execute("UPDATE runs SET id = id + 1000 WHERE plannerid = (SELECT MIN(id) FROM plannerConfigs)")
    with ResultsDB(db) as results:
        assert list(summarise(results.rows())) == [m.name for m in methods]


def test_a_rows_keys_are_those_its_typed_dict_names(tmp_path):
    spec = build_runs(Robot.default(), [load_scene("case1")], [MethodConfig("code")], 1)[0]
    with ResultsDB(tmp_path / "keys.db") as db:
        db.record(spec, RunOutcome(spec.key, PlannerStatus.CRASH, False, 0.0, error="E: x"),
                  db.experiment_id(spec, 1), db.planner_id(spec), 1, None)
        (row,) = db.rows()
    columns = {"id", "experimentid", "plannerid", "planner", "scene", *OMPL_RUN_COLUMNS, *OUR_RUN_COLUMNS}
    assert set(row) == set(RunRow.__required_keys__) == columns
    assert (row["planner"], row["scene"], row["solved"], row["solution_length"]) == ("code", "case1", 0, None)


def test_benchmark_cli_errors(tmp_path, capsys):
    for args, message in ((["--methods", "code"], "needs --scenes"),
                          (["--scenes", "case1", "--workers", "0"], "argument --workers: 0 is out of range"),
                          (["--scenes", "case1", "--runs", "0", "--workers", "1"], "argument --runs: 0"
                              " is out of range"),
                          (["--scenes", "nowhere.toml"], "no such file or folder"),
                          (["--scenes", "case1", "--methods", "code:bogus=1"], "no option 'bogus'")):
        assert main(["benchmark", "--db", str(tmp_path / "x.db"), *args]) == 2
        assert message in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_on_two_workers_gives_the_serial_results(tmp_path, capsys):
    assert main(["reproduce", "table2", "--quick", "--out", str(tmp_path / "serial")]) == 0
    assert main(["reproduce", "table2", "--quick", "--workers", "2", "--out", str(tmp_path / "dask")]) == 0
    capsys.readouterr()
    serial, dask = (json.loads((tmp_path / d / "table2.json").read_text()) for d in ("serial", "dask"))
    assert serial["ours"]["code"]["mean"] == dask["ours"]["code"]["mean"]
    assert serial["ours"]["de"]["best"] == dask["ours"]["de"]["best"]
