"""Planning end to end: plan() on case1 checked independently, the plan command, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import tdcr_planner
from helpers import QUICK_PLAN, one_line_error, run_cli
from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.model.kinematics import configuration_to_uv, uv_to_configuration
from tdcr_planner.planning.plan import Plan, Verdict
from tdcr_planner.planning.planner import METHODS, get_method, plan
from tdcr_planner.world.scene import load_scene

QUICK = ["--iterations", "25", "--popsize", "10"]


@pytest.fixture(scope="module")
def case1_plan():

    return plan(Robot.default(), load_scene("case1"), "code", rng=3, maxiter=40, popsize=12, preset="paper")


def test_case1_plan_is_collision_free_by_an_independent_dense_check(case1_plan):
    p = case1_plan
    robot, scene, q = p.robot, p.scene, p.configurations
    assert p.metrics["collision_free"] and p.metrics["goal_error_mm"] < 0.5
    assert np.all(robot.within_limits(q))
    # Every plan configuration keeps the clearance with a 4x finer backbone than the planner's.
    assert scene.clearance_of(robot, q, 24).minimum.min() >= scene.clearance
    # Between consecutive configurations (linear in bending vectors) the body never touches an obstacle.
    w = configuration_to_uv(q)
    t = np.linspace(0, 1, 9)[:, None, None]
    between = uv_to_configuration(w[:-1] + t * (w[1:] - w[:-1])).reshape(-1, 5)
    assert scene.clearance_of(robot, between, 24).minimum.min() > 0.0
    np.testing.assert_allclose(robot.tip_position(q[0]), scene.start, atol=1e-6)
    assert len(p.history) == 41 and np.all(np.diff(p.history) <= 0)
    assert p.metrics["evaluations"] == p.info["solver"]["nfev"]
    assert p.info["selected"] == "best"
    assert p.metrics["fitness"] == pytest.approx(p.info["solver"]["optimiser_fitness"], rel=1e-12)
    assert p.ok and p.failure_reason is None  # CoDE gives no verdict of its own


def test_a_plan_file_from_before_certification_loads_but_is_not_ok():
    """A plan file written before certificates and verdicts existed (a CoDE plan: no info["valid"])."""
    p = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
    assert "valid" not in p.info and p.verdict is None and p.certificate is None
    assert not p.ok and p.failure_reason.startswith("not certified")
    assert p.certify().collision_free  # ... which certifying it anew settles


def test_same_seed_same_plan(robot):
    scene = load_scene("case1")
    a = plan(robot, scene, "de", rng=11, maxiter=5, popsize=8, preset="paper")
    b = plan(robot, scene, "de", rng=11, maxiter=5, popsize=8, preset="paper")
    np.testing.assert_array_equal(a.configurations, b.configurations)
    np.testing.assert_array_equal(a.history, b.history)
    assert a.seed == 11 and a.method == "de" and a.key_frames.shape == (6, 5)
    assert a.info["settings"]["strategy"] == "rand1bin" and a.info["settings"]["mutation"] == 1.0
    c = plan(robot, scene, "code", rng=11, maxiter=5, popsize=8, strategy="best1bin", mutation=(0.5, 1.0))
    assert c.info["settings"]["strategy"] == "best1bin" and len(c.history) == 6


def test_plan_command_passes_the_search_settings(tmp_path, capsys):
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", "case1", "--method", "code", "--seed", "2", "--out", str(out), *QUICK,
                 "--mutation", "0.5", "--recombination", "0.9", "--key-frames", "4"])
    assert code in (0, 3), capsys.readouterr().err
    p = Plan.load(out)
    settings = p.info["settings"]
    assert (settings["mutation"], settings["recombination"], settings["key_frames"]) == (0.5, 0.9, 4)
    assert settings["strategy"] == "rand1bin" and p.key_frames.shape == (4, 5)
    main(["plan", "--scene", "case1", "--method", "de", "--seed", "2", "--out", str(out), *QUICK,
          "--strategy", "best1bin", "--mutation", "0.4,0.8"])
    assert Plan.load(out).info["settings"]["mutation"] == [0.4, 0.8]
    main(["plan", "--scene", "case1", "--method", "de", "--seed", "2", "--out", str(out), *QUICK,
          "--strategy", "best1bin"])
    assert Plan.load(out).info["settings"]["mutation"] == [0.5, 1.0]


def test_method_registry():
    assert {"code", "de"} <= set(METHODS)
    assert get_method("code").__name__ == "plan_code"
    valid = ", ".join(METHODS)  # registration order: the paper's methods first
    with pytest.raises(ValueError, match=r"unknown planning method 'pso' \(valid: " + valid):
        get_method("pso")


def test_plan_command_writes_a_loadable_plan_and_figure(tmp_path, capsys):
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    code = main(["plan", "--scene", "case1", "--method", "code", "--seed", "3", "--out", str(out),
                 "--plot", str(png), "--iterations", "40", "--popsize", "12"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert captured.err == ""  # no progress bar when stderr is not a terminal
    summary = json.loads(captured.out)
    assert summary["collision_free"] is True and summary["wrote"] == [str(out), str(png)]
    p = Plan.load(out)
    assert p.method == "code" and p.seed == 3 and p.configurations.shape == (31, 5)
    data = json.loads(out.read_text())
    assert data["format"] == "tdcr-plan" and data["version"] == 1
    assert set(data["metrics"]) >= {"fitness", "tip_path_length_mm", "curvature_std", "min_clearance_mm",
                                    "collision_free", "goal_error_mm", "time_s", "evaluations"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write left no temporary file


def test_plan_command_exit_3_still_writes_the_plan(tmp_path, capsys):
    scene = tmp_path / "tight.toml"
    text = (Path(tdcr_planner.__file__).parent / "data" / "scenes" / "case1.toml").read_text()
    # 40 mm of required clearance: start and goal are obstacle-free, but the goal is closer than that.
    scene.write_text(text.replace("clearance = 2.0", "clearance = 40.0"))
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", str(scene), "--method", "de", "--seed", "0", "--out", str(out), *QUICK])
    captured = capsys.readouterr()
    assert code == 3
    assert "no collision-free plan found" in captured.err and "the plan was written anyway" in captured.err
    p = Plan.load(out)
    assert p.metrics["collision_free"] is False and p.metrics["min_clearance_mm"] < 40.0


def test_plan_command_exit_3_for_a_plan_its_method_marked_invalid(case1_plan, tmp_path, capsys, monkeypatch):
    from tdcr_planner.planning import planner

    invalid = dataclasses.replace(case1_plan, method="rrtstar", verdict=Verdict(False, "no exact solution"))
    monkeypatch.setattr(planner, "plan", lambda *args, **kwargs: invalid)
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", "case1", "--method", "rrtstar", "--seed", "0", "--out", str(out)])
    captured = capsys.readouterr()
    assert invalid.metrics["collision_free"] and code == 3
    assert "the rrtstar plan is not valid (no exact solution); the plan was written anyway" in captured.err
    back = Plan.load(out)
    assert back.verdict == Verdict(False, "no exact solution") and back.failure_reason == "no exact solution"


@pytest.mark.parametrize("args, message", [
    (["--method", "pso"], "unknown method 'pso' (valid: "),
    (["--goal", "1,2"], "--goal must be 3 comma-separated finite numbers, got '1,2'"),
    (["--goal", "0,0,500"], "case1: goal [0.0, 0.0, 500.0] is not reachable by the robot"),
    (["--scene", "case7"], "case7: no such scene file (and not a built-in scene: case1, case2, case3)"),
    (["--iterations", "-1"], "argument --iterations: -1 is out of range (allowed: an integer in [1, 1e+06])"),
    (["--popsize", "2"], "argument --popsize: 2 is out of range (allowed: an integer in [4, 100000])"),
    (["--strategy", "best2exp"], "argument --strategy: invalid choice: 'best2exp'"),
    (["--mutation", "0"], "--mutation must be F or LO,HI with LO <= HI, each in (0, 2], got '0'"),
    (["--mutation", "1,0.5"], "--mutation must be F or LO,HI with LO <= HI, each in (0, 2], got '1,0.5'"),
    (["--mutation", "big"], "--mutation must be F or LO,HI with LO <= HI, each in (0, 2], got 'big'"),
    (["--mutation", "nan"], "--mutation must be F or LO,HI with LO <= HI, each in (0, 2], got 'nan'"),
    (["--recombination", "1.5"], "argument --recombination: 1.5 is out of range (allowed: [0, 1])"),
    (["--key-frames", "2"], "argument --key-frames: 2 is out of range (allowed: an integer in [3, 1000])"),
    (["--key-frames", "32"], "--key-frames must be <= 31 (the dense samples), got 32"),
    (["--method", "rrtstar", "--mutation", "0.5"], "--mutation applies to code and de only, not rrtstar"),
])
def test_plan_command_refuses_bad_input(tmp_path, capsys, args, message):
    base = {"--scene": "case1", "--method": "code"}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        base[flag] = value
    argv = ["plan", *[x for kv in base.items() for x in kv], "--out", str(tmp_path / "p.json")]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


@pytest.mark.slow
def test_demo_plans_case3_and_keeps_the_ik_figure(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"ik_test_points.png", "ik_test_points.json", "plan_case3.json", "plan_case3.png"} <= names
    p = Plan.load(tmp_path / "plan_case3.json")
    assert p.method == "code" and p.scene.name == "case3" and p.metrics["collision_free"]
    assert "CoDE on case3" in capsys.readouterr().out
    # The summary names the preset the plan was made with, not the paper's Table 1 (issue 28).
    assert "(CoDE, the default preset, seed 0)" in (tmp_path / "SUMMARY.md").read_text()


def test_table2_quick_writes_table_json_and_figure(tmp_path):
    from tdcr_planner.experiments import get_table

    calls = []
    summary = get_table("table2")(tmp_path, 1, True, lambda f, t: calls.append(f))
    assert summary["runs"] == 1 and summary["paper"]["code"]["mean"] == 183.6
    assert set(summary["ours"]) == {"de", "code"} and calls[-1] == 1.0
    md = (tmp_path / "table2.md").read_text()
    assert "| CoDE |" in md and "183.6" in md and "245.9" in md
    assert "1 run per method (seed 0)" in md and "over 1 run on case1" in summary["verdict"]
    assert "quick mode (`--quick`): 1 run per method (full: 5), 30 generations (Table 1: 150)" in md
    assert md.count(summary["verdict"]) == 1 and summary["outcome"].startswith("CoDE / DE ")
    data = json.loads((tmp_path / "table2.json").read_text())
    assert data["format"] == "tdcr-table2" and len(data["runs_detail"]["code"][0]["history"]) == 31
    # The settings are the plans' own: Table 1 but for the quick run's generations.
    assert data["settings"]["code"]["popsize"] == 20 and data["settings"]["de"]["popsize"] == 40
    assert data["settings"]["code"]["mutation"] == 1.0 and data["settings"]["code"]["maxiter"] == 30
    assert (tmp_path / "fig7.png").read_bytes()[:4] == b"\x89PNG"


def test_plan_command_start_and_goal_override_the_scene(tmp_path, capsys):
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", "case2", "--start", "40,60,295", "--goal", "95,80,235", "--method", "de",
                 "--seed", "1", "--out", str(out), *QUICK])
    assert code in (0, 3), capsys.readouterr().err
    p = Plan.load(out)
    np.testing.assert_allclose(p.scene.start, [40, 60, 295])
    np.testing.assert_allclose(p.tip_path[0], [40, 60, 295], atol=1e-6)
    np.testing.assert_allclose(p.tip_path[-1], [95, 80, 235], atol=0.5)
    assert p.metrics["goal_error_mm"] < 0.5 and p.scene.n_obstacles == 3


def test_default_preset_records_every_setting_and_honours_the_time_budget(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", "--scene", "case3", "--seed", "4", "--time-budget", "2.5", "--out", str(out)]) == 0
    p = Plan.load(out)
    s = p.info["settings"]
    assert s["preset"] == "default" and s["time_budget_s"] == 2.5 and s["key_frames"] in (4, 6, 5, 8)
    assert s["weights"]["depth"] > 0 and s["margin_mm"] > 0 and s["warm_starts"] > 0
    assert p.metrics["collision_free"] and p.certificate.collision_free
    assert p.metrics["min_clearance_mm"] == p.certificate.min_clearance_mm >= 2.0
    # The search stops at the end of the generation under way when the budget runs out.
    assert p.metrics["time_s"] < 2.5 + 1.0


def test_presets_are_reproducible_by_seed():

    robot, scene = Robot.default(), load_scene("case2")
    for preset in ("paper", "default"):
        a, b = (plan(robot, scene, "code", rng=5, preset=preset, maxiter=20) for _ in range(2))
        np.testing.assert_array_equal(a.configurations, b.configurations)
        assert a.info["settings"]["preset"] == preset
        assert [at["fitness"] for at in a.info["attempts"]] == [at["fitness"] for at in b.info["attempts"]]


def test_unknown_preset_and_options_are_refused(tmp_path, capsys):

    with pytest.raises(ValueError, match=r"unknown preset 'fast' \(valid: paper, default\)"):
        plan(Robot.default(), load_scene("case1"), "code", preset="fast")
    # An unknown option is the user's bad value (an InputError), and the message lists the valid ones.
    with pytest.raises(InputError, match=r"unknown option 'generations' of code \(valid: anytime, callback, "
                                         r"key_frames, margin_mm, maxiter, mutation, patience, "):
        plan(Robot.default(), load_scene("case1"), "code", generations=3)
    assert main(["plan", "--scene", "case1", "--preset", "fast", "--out", str(tmp_path / "p.json")]) == 2
    assert "unknown --preset 'fast' (valid: paper, default)" in capsys.readouterr().err
    assert main(["plan", "--scene", "case1", "--iterations", "0", "--out", str(tmp_path / "p.json")]) == 2
    assert "argument --iterations: 0 is out of range" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_plan_refuses_an_output_folder_before_planning(tmp_path, capsys, monkeypatch, option):
    """A folder (or a path under a file) as --out/--plot was found only when the plan was saved,
    after the whole search: the plan was lost. Now nothing is planned."""
    import tdcr_planner.planning.planner as planner

    def no_planning(*args, **kwargs):
        raise AssertionError("planned before checking the outputs")

    monkeypatch.setattr(planner, "plan", no_planning)
    (tmp_path / "folder").mkdir()
    (tmp_path / "afile").write_text("")
    for bad, says in ((tmp_path / "folder", "is a folder"), (tmp_path / "afile" / "p.json", "is a file")):
        outs = {"--out": tmp_path / "p.json", "--plot": None, option: bad}
        argv = ["plan", "--scene", "case1", *QUICK_PLAN, "--out", outs["--out"]]
        if outs["--plot"] is not None:
            argv += ["--plot", outs["--plot"]]
        code, _, err = run_cli(capsys, *argv)
        assert code == 2
        one_line_error(err, str(bad), says)
    assert not (tmp_path / "p.json").exists()


def test_plan_refuses_a_figure_format_it_cannot_write_before_planning(tmp_path, capsys, monkeypatch):
    """--plot plan.xyz failed after the search with matplotlib's message, which named no file."""
    import tdcr_planner.planning.planner as planner
    from tdcr_planner.viz.figures import plt, save_figure

    monkeypatch.setattr(planner, "plan", lambda *a, **k: pytest.fail("planned before checking --plot"))
    code, _, err = run_cli(capsys, "plan", "--scene", "case1", *QUICK_PLAN, "--out", tmp_path / "p.json",
                        "--plot", tmp_path / "p.xyz")
    assert code == 2
    one_line_error(err, "p.xyz", "'xyz'")
    with pytest.raises(ConfigError, match="p.xyz"):
        save_figure(plt.figure(), tmp_path / "p.xyz")
    assert save_figure(plt.figure(), tmp_path / "p.svg").stat().st_size > 0


def _with_a_breathing_sphere(scene):
    """``scene`` plus a sphere on its start tip whose periodic motion has it 60 mm away at t = 0."""
    from tdcr_planner.world.motion import PeriodicMotion
    from tdcr_planner.world.obstacles import Sphere

    moving = Sphere(np.array(scene.start, dtype=float), radius=5.0,
                    motion=PeriodicMotion(np.array([60.0, 0.0, 0.0]), period_s=4.0, phase_deg=90.0))
    return dataclasses.replace(scene, obstacles=(*scene.obstacles, moving))


def test_plan_of_a_moving_scene_is_for_t0_and_keeps_the_motion(robot, tmp_path, capsys):
    from tdcr_planner.planning.certify import certify

    scene = _with_a_breathing_sphere(load_scene("case1"))
    p = plan(robot, scene, "code", rng=0, maxiter=3, popsize=4)
    assert p.scene is scene and p.scene.moving.tolist() == [False] * (scene.n_obstacles - 1) + [True]
    at0 = certify(robot, scene.at(0.0), p.configurations).min_clearance_mm
    assert p.metrics.min_clearance_mm == pytest.approx(at0)
    assert p.certify().min_clearance_mm == pytest.approx(at0)  # anew, against the same snapshot
    # At its file position the sphere sits on the start tip: the plan was not made for that.
    assert certify(robot, dataclasses.replace(scene, obstacles=tuple(
        dataclasses.replace(o, motion=None) for o in scene.obstacles)), p.configurations).min_clearance_mm < 0

    path = tmp_path / "moving.toml"
    path.write_text(scene.to_toml())
    code, out, err = run_cli(capsys, "plan", "--scene", path, *QUICK_PLAN, "--out", tmp_path / "p.json")
    assert code in (0, 3)
    notes = [line for line in err.splitlines() if "t = 0" in line]
    assert len(notes) == 1 and "1 of the scene's" in notes[0]
    assert Plan.load(tmp_path / "p.json").scene.moving.sum() == 1


def test_plan_of_a_still_scene_says_nothing_of_motion(tmp_path, capsys):
    code, _, err = run_cli(capsys, "plan", "--scene", "case1", *QUICK_PLAN, "--out", tmp_path / "p.json")
    assert code in (0, 3) and "t = 0" not in err


def test_plan_plot_writes_vector_output_by_its_suffix(tmp_path, capsys):
    """What a paper prints: ``--plot plan.pdf`` is a PDF of the whole figure, drawn as vectors."""
    pdf = tmp_path / "plan.pdf"
    code, _, err = run_cli(capsys, "plan", "--scene", "case1", *QUICK_PLAN, "--out", tmp_path / "p.json",
                           "--plot", pdf)
    assert code in (0, 3), err  # 3: a 3-generation plan need not be certified
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and data.count(b"/Type /Page") - data.count(b"/Type /Pages") == 1
