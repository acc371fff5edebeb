"""`tdcr-planner run`: summary, exit codes, log and plot files, input errors."""

from __future__ import annotations

import json

import pytest

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.runlog import read_run_log


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("plans") / "case1.json"
    via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA).save(path)
    return path


def test_hybrid_run_is_safe_and_writes_log_and_plot(plan_file, tmp_path, capsys):
    log, png = tmp_path / "run.csv", tmp_path / "run.png"
    code = main(["run", "--plan", str(plan_file), "--log", str(log), "--plot", str(png), "--seed", "1"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.startswith("SAFE: refiner mpc, ")
    assert "obstacles intruded: none of 1" in out
    data = read_run_log(log)
    assert {"t", "est_min_clearance_mm", "true_min_clearance_mm", "estimator_ms", "refiner_ms",
            "status", "q11", "z_T", "tip_x", "dir_z", "psi_eta1", "cmd_q11"} <= set(data)
    assert data["true_min_clearance_mm"].min() > 2.0
    assert png.stat().st_size > 10_000


def test_open_loop_collides_with_exit_code_4(plan_file, tmp_path, capsys):
    code = main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "run.csv"), "--refiner", "none",
                 "--seed", "1", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 4
    assert summary["result"] == "collided" and summary["intruded_obstacles"] == [0]
    assert summary["min_true_clearance_mm"] < 0
    # The text summary counts the intruded obstacles and then names them.
    code = main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "run.csv"), "--refiner", "none",
                 "--seed", "1", "--overwrite"])  # the same log again
    assert code == 4 and "obstacles intruded: 1 (#0) of 1;" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--refiner", "pid"], "unknown --refiner 'pid' (valid: mpc, nsp, none)"),
    (["--link", "serial"], "unknown --link 'serial' (valid: sim, udp://HOST:PORT)"),
    (["--speed", "1.5"], "--speed must be in (0, 1], got 1.5"),
    (["--refiner", "nsp", "--k-obs", "10"], "--k-obs applies to the mpc refiner only, not nsp"),
    (["--rate", "0"], "--rate must be in (0, 1000] Hz, got 0.0"),
    (["--rate", "inf"], "--rate must be in (0, 1000] Hz, got inf"),
])
def test_bad_options_are_reported_in_one_line(plan_file, tmp_path, capsys, argv, message):
    code = main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "x.csv"), *argv])
    assert code == 2
    assert capsys.readouterr().err.strip() == f"tdcr-planner: error: {message}"
    assert not (tmp_path / "x.csv").exists()


def test_missing_plan_file(tmp_path, capsys):
    code = main(["run", "--plan", str(tmp_path / "nope.json"), "--log", str(tmp_path / "x.csv")])
    assert code == 2
    assert capsys.readouterr().err.strip() == f"tdcr-planner: error: {tmp_path / 'nope.json'}: file not found"


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline_into_one_folder(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"plan_case3.json", "run_case3.csv", "run_case3.png", "run_case3_paths.png", "run_case3.html",
            "SUMMARY.md"} <= names
    summary = (tmp_path / "SUMMARY.md").read_text()
    assert "**safe**" in summary and "obstacles intruded: none" in summary
    log = read_run_log(tmp_path / "run_case3.csv")
    assert log["true_min_clearance_mm"].min() > 0
    assert "hybrid loop safe" in capsys.readouterr().out


@pytest.mark.slow
def test_table5_quick_writes_table_figures_and_logs(tmp_path):
    from tdcr_planner.experiments import get_table

    calls = []
    summary = get_table("table5")(tmp_path, None, True, lambda f, t: calls.append(f))
    assert set(summary["methods"]) == {"rrtstar_open_loop", "code_open_loop", "hybrid", "nsp"}
    assert summary["paper"]["code_open_loop"] == {"collided": True, "intruded": 1}
    hybrid = summary["methods"]["hybrid"]
    assert hybrid["runs"] == 1 and hybrid["collided_runs"] == 0 and hybrid["fallback_cycles"] == 0
    assert summary["hybrid_safe_on_every_scene"] and set(summary["scenes"]) == {"case1", "case2", "case3"}
    assert calls[-1] == 1.0
    for name in ("table5.md", "table5.json", "fig11.png", "fig13.png", "fig14.png",
                 "case3_seed0_hybrid.csv", "case2_seed0_nsp.csv"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "| Hybrid: CoDE + UKF + MPC/SQP | safe | 0 | 0 / 1 |" in (tmp_path / "table5.md").read_text()


def test_run_at_another_rate_keeps_the_motion_and_doubles_the_cycles(plan_file, tmp_path, capsys):
    runs = {}
    for rate in ("25", "50"):
        code = main(["run", "--plan", str(plan_file), "--log", str(tmp_path / f"r{rate}.csv"), "--rate", rate,
                     "--refiner", "none", "--seed", "1", "--json"])
        runs[rate] = json.loads(capsys.readouterr().out)
        assert code in (0, 4)
    assert runs["50"]["achieved_rate_hz"] == 50.0 and runs["25"]["achieved_rate_hz"] == 25.0
    # The reference is timed in seconds, so twice the rate is about twice the cycles (each rounded up).
    assert abs(runs["50"]["cycles"] - 2 * runs["25"]["cycles"]) <= 2
    meta = json.loads((tmp_path / "r50.meta.json").read_text())
    assert meta["period_s"] == 0.02
