"""`tdcr-planner run`: summary, exit codes, log and plot files, input errors."""

from __future__ import annotations

import io
import json
import sys

import pytest

import tdcr_planner as tp
from control_plans import CASE1_TIGHT_VIA, via_plan
from helpers import error_line
from tdcr_planner import Robot, Scene
from tdcr_planner.cli import main
from tdcr_planner.control.reference import Reference
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.planning.plan import Plan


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
    out = capsys.readouterr().out
    assert code == 4 and "obstacles intruded: 1 (#0) of 1;" in out
    # ... and says how it numbers them: from 0, as the log's est_gap_K columns.
    assert "(#K counts from 0 in the scene file's order, as the run log's est_gap_K)" in out
    assert "est_gap_0" in read_run_log(tmp_path / "run.csv")


@pytest.mark.parametrize("argv, message", [
    (["--refiner", "pid"], "unknown --refiner 'pid' (valid: mpc, nsp, none)"),
    (["--link", "serial"], "unknown link 'serial' (valid: sim, udp)"),
    (["--speed", "1.5"], "tdcr-planner run: error: argument --speed: 1.5 is out of range (allowed: (0, 1])"),
    (["--refiner", "nsp", "--k-obs", "10"], "--k-obs applies to the mpc refiner only, not nsp"),
    (["--refiner", "none", "--tracking-filter-s", "0"],
     "--tracking-filter-s applies to the mpc refiner only, not none"),
    (["--tracking-filter-s", "-1"], "tdcr-planner run: error: argument --tracking-filter-s: -1 is out of "
        "range (allowed: [0, 60] s)"),
    (["--settle-max-s", "-0.5"], "tdcr-planner run: error: argument --settle-max-s: -0.5 is out of "
        "range (allowed: [0, 60] s)"),
    (["--mocap-registration-mm", "nan"], "tdcr-planner run: error: argument --mocap-registration-mm: nan "
        "is not a finite number (allowed: [0, 100] mm)"),
    (["--rate", "0"], "tdcr-planner run: error: argument --rate: 0 is out of range (allowed: (0, 1000] Hz)"),
    (["--rate", "inf"], "tdcr-planner run: error: argument --rate: inf is not a finite number"
        " (allowed: (0, 1000] Hz)"),
])
def test_bad_options_are_reported_in_one_line(plan_file, tmp_path, capsys, argv, message):
    code = main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "x.csv"), *argv])
    assert code == 2
    assert capsys.readouterr().err.strip() == error_line(message)
    assert not (tmp_path / "x.csv").exists()


def test_refiner_flags_reach_the_refiner(plan_file, tmp_path, monkeypatch):
    import tdcr_planner.pipeline as pipeline

    seen = {}

    def spy(plan, scene, refiner, *args, settings, **kwargs):
        seen.update(settings.refiner_options)
        raise KeyboardInterrupt  # nothing more to run

    monkeypatch.setattr(pipeline, "simulate", spy)
    main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "x.csv"), "--tracking-filter-s", "0",
          "--k-obs", "500"])
    assert seen == {"tracking_filter_s": 0.0, "k_obs": 500.0}


def test_settling_flags_reach_the_pre_flight(plan_file, tmp_path, monkeypatch):
    import tdcr_planner.pipeline as pipeline

    seen = []

    def spy(plan, scene, refiner, *args, settings, **kwargs):
        seen.append((settings.settle_s, settings.settle_max_s, settings.settled_sigma_mm))
        raise KeyboardInterrupt  # nothing more to run

    monkeypatch.setattr(pipeline, "simulate", spy)
    for argv in ([], ["--settle-s", "1", "--settle-max-s", "3", "--mocap-registration-mm", "0.3"]):
        main(["run", "--plan", str(plan_file), "--log", str(tmp_path / "x.csv"), *argv])
    # the defaults are the library's own
    defaults = tp.SimulationSettings()
    assert seen == [(0.5, defaults.settle_max_s, defaults.settled_sigma_mm), (1.0, 3.0, 0.3)]
    assert seen[0][1:] == (4.0, 0.0)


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


class _Terminal(io.StringIO):
    """A stdin or stderr that says it is a terminal (with what the user types, for stdin)."""

    def isatty(self):
        return True


@pytest.fixture(scope="module")
def blocked_scene(plan_file, tmp_path_factory):
    """An obstacle on the plan's tip path halfway: the plan is not collision-free in it."""
    plan = Plan.load(plan_file)
    path = tmp_path_factory.mktemp("scenes") / "blocked.toml"
    path.write_text(Scene(centers=[plan.tip_path[len(plan.tip_path) // 2]], radii=[4.0], clearance=2.0,
                          name="blocked").to_toml())
    return path


SHORT = ["--refiner", "none", "--speed", "1", "--tip-speed", "80", "--hold", "0"]


def test_an_uncertified_plan_asks_for_force_when_stdin_is_not_a_terminal(plan_file, blocked_scene, tmp_path,
                                                                      capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO("y\n"))  # a pipe: never read
    log = tmp_path / "run.csv"
    code = main(["run", "--plan", str(plan_file), "--scene", str(blocked_scene), "--log", str(log), *SHORT])
    err = capsys.readouterr().err
    assert code == 3 and not log.exists()
    assert err.startswith(f"tdcr-planner: error: the plan {plan_file} is not certified collision-free in "
                          "blocked (certified clearance -")
    assert err.rstrip().endswith("; nothing moved: give --force to run it anyway (stdin is not a terminal to "
                                 "ask on)")
    # --force runs it, with a warning first.
    code = main(["run", "--plan", str(plan_file), "--scene", str(blocked_scene), "--log", str(log), "--force",
                 *SHORT])
    err = capsys.readouterr().err
    assert code in (0, 4) and log.exists()
    assert "tdcr-planner: warning: running the plan, which is not certified collision-free (" in err


@pytest.mark.parametrize(("answer", "code"), [("n\n", 3), ("", 3), ("yes\n", None)])
def test_an_uncertified_plan_is_asked_about_on_a_terminal(plan_file, blocked_scene, tmp_path, capsys,
                                                         monkeypatch, answer, code):
    monkeypatch.setattr(sys, "stdin", _Terminal(answer))
    log = tmp_path / "run.csv"
    result = main(["run", "--plan", str(plan_file), "--scene", str(blocked_scene), "--log", str(log), *SHORT])
    err = capsys.readouterr().err
    assert err.startswith(f"tdcr-planner: warning: the plan {plan_file} is not certified collision-free in "
                          "blocked (certified clearance -")
    assert "; nothing moved. Run it anyway? [y/N] " in err
    if code == 3:
        assert result == 3 and not log.exists()
        assert err.rstrip().endswith("; nothing moved (answered no; --force runs it without asking)")
    else:  # yes: run as --force would
        assert result in (0, 4) and log.exists()
        assert "tdcr-planner: warning: running the plan, which is not certified collision-free (" in err


def test_run_draws_its_progress_only_on_a_terminal_and_not_with_quiet(plan_file, tmp_path, capsys,
                                                                      monkeypatch):
    argv = ["run", "--plan", str(plan_file), "--log", str(tmp_path / "run.csv"), "--overwrite", *SHORT]
    assert main(argv) in (0, 4)
    assert capsys.readouterr().err == ""  # stderr is not a terminal here
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert main(argv) in (0, 4)
    drawn = terminal.getvalue()
    cycles = Reference.from_plan(Plan.load(plan_file), 0.04, speed=1.0, tip_speed=80.0, hold_s=0.0).cycles
    assert "run: 100%" in drawn and f"{cycles}/{cycles} " in drawn and "cycle/s" in drawn
    terminal.truncate(0)
    assert main([*argv, "--quiet"]) in (0, 4)
    assert terminal.getvalue() == ""
