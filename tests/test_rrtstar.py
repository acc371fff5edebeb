"""W-Space RRT* on OMPL: a path around one obstacle, the IK continuation, the checks that report failure."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from helpers import error_line, one_line_error, run_cli
from tdcr_planner import PAPER_GOAL, PAPER_START, Robot
from tdcr_planner.cli import main
from tdcr_planner.io.files import to_jsonable
from tdcr_planner.model import kinematics as kin
from tdcr_planner.model.ik import UV_WEIGHTS
from tdcr_planner.planning import rrtstar
from tdcr_planner.planning.plan import Plan, Verdict
from tdcr_planner.planning.rrtstar import (
    DEFAULTS,
    REFERENCE_LENGTH_MM,
    TOWARD_STEP,
    RRTStarResult,
    plan_from_result,
    scaled_defaults,
    solve_rrtstar,
    track_tip_path,
    workspace_bounds,
)
from tdcr_planner.world.scene import Scene

ROBOT = Robot.default()
# Least-bending IK of the paper's start point (fixed here so the tests skip that solve).
Q_START = np.array([0.621070795921408, 0.9297613042477408, 0.1882891654358298, 0.9297613042477417,
                    14.409304643766223])
CENTRE = np.array([73.5, 73.0, 262.0])  # on the straight tip line from start to goal


def one_obstacle_scene(radius: float = 12.0) -> Scene:
    return Scene(centers=[CENTRE], radii=[radius], clearance=2.0, start_configuration=Q_START,
                 goal=PAPER_GOAL, name="one-sphere")


@pytest.fixture(scope="module")
def solved():
    scene = one_obstacle_scene()
    # The paper's range and goal bias: at seed 3 their 300-iteration tree certifies (at the tuned
    # defaults' 20 mm edges this one's path comes within 1.95 mm, a plan rightly refused).
    result = solve_rrtstar(ROBOT, scene, rng=3, time_budget_s=120.0, max_iterations=300, range_mm=10.0,
                           goal_bias=0.05)
    return scene, result, plan_from_result(ROBOT, scene, result, seed=3)


def test_start_configuration_reaches_the_paper_start():
    assert np.allclose(ROBOT.tip_position(Q_START), PAPER_START, atol=1e-5)


def test_straight_tip_line_collides_so_the_obstacle_matters():
    track = track_tip_path(ROBOT, Q_START, [PAPER_START, PAPER_GOAL], step_mm=2.0)
    assert track.success
    assert not np.all(one_obstacle_scene().collision_free(ROBOT, track.q))


def test_finds_collision_free_exact_path_around_one_obstacle(solved):
    scene, result, plan = solved
    assert result.success and result.exact, result.message
    assert result.nit == 300
    assert np.allclose(result.x[0], PAPER_START) and np.linalg.norm(result.x[-1] - PAPER_GOAL) <= 0.5
    assert result.fun == pytest.approx(np.sum(np.linalg.norm(np.diff(result.x, axis=0), axis=1)))
    assert result.fun > np.linalg.norm(PAPER_GOAL - PAPER_START)
    assert result.nodes >= len(result.x)
    assert result.nfev == result.counters["motion_checks"] + result.counters["state_checks"]
    assert result.counters.get("unknown_parent", 0) == 0  # OMPL only extends from tree nodes
    # Every waypoint's tree configuration puts the tip on the waypoint (within the edge tolerance).
    assert np.max(np.linalg.norm(ROBOT.tip_position(result.configurations) - result.x, axis=1)) <= 0.1
    m = plan.metrics
    assert plan.verdict == Verdict(True, ""), plan.verdict
    assert plan.ok and plan.failure_reason is None and "valid" not in plan.info
    assert m["collision_free"] and m["min_clearance_mm"] >= scene.clearance
    assert m["goal_error_mm"] <= 0.5
    assert m["tip_path_length_mm"] == pytest.approx(result.fun, abs=0.05)
    assert m["evaluations"] == result.nfev and m["fitness"] == result.fun
    ik = plan.info["ik_continuation"]
    assert ik["ok"] and ik["max_tip_error_mm"] <= 1e-4
    assert ik["max_deviation_from_tree"] < 0.05  # the tree's configurations are the recomputed ones
    assert plan.info["exact"] is True and plan.info["ompl_planner"] == "RRTstar"
    assert plan.info["ompl_status"] == "Exact solution"
    assert plan.key_frames.shape == (len(result.x), 5)
    # Dense configurations at most 1 mm of tip motion apart (each tip within 1e-4 mm of its target).
    assert np.max(np.linalg.norm(np.diff(plan.tip_path, axis=0), axis=1)) <= 1.0 + 2e-4


def test_plan_file_round_trip(solved, tmp_path):
    _, _, plan = solved
    back = Plan.load(plan.save(tmp_path / "p.json"))
    assert back.method == "rrtstar" and back.seed == 3
    assert np.allclose(back.configurations, plan.configurations)
    assert back.info["exact"] is True and back.verdict == Verdict(True, "")
    assert list(back.to_dict()["info"]) == list(plan.to_dict()["info"])[:-2] + ["valid", "invalid_reason"]
    assert back.ok and back.failure_reason is None


def test_same_seed_same_path_and_different_seed_differs():
    scene = one_obstacle_scene()
    a, b, c = (solve_rrtstar(ROBOT, scene, rng=s, time_budget_s=60.0, max_iterations=60) for s in (5, 5, 6))
    assert a.x.shape == b.x.shape and np.array_equal(a.x, b.x)
    assert a.counters == b.counters
    assert not (a.x.shape == c.x.shape and np.array_equal(a.x, c.x))


def test_checkpoint_returns_the_path_at_that_time():
    r = solve_rrtstar(ROBOT, Scene(clearance=1.0, start_configuration=Q_START, goal=PAPER_GOAL), rng=1,
                      time_budget_s=1.0, checkpoints=[0.4, 5.0])
    assert len(r.snapshots) == 1  # 5.0 s is beyond the budget
    snap = r.snapshots[0]
    assert 0.4 <= snap.time_s < r.time_s and r.time_s >= 1.0
    assert snap.nit <= r.nit and snap.settings == {**r.settings, "time_budget_s": 0.4}


def test_colliding_path_is_reported_not_hidden():
    scene = one_obstacle_scene()
    track = track_tip_path(ROBOT, Q_START, [PAPER_START, PAPER_GOAL], step_mm=5.0)
    x = track.targets[track.waypoint_index]
    fake = RRTStarResult(x, track.q[track.waypoint_index], float(np.linalg.norm(x[-1] - x[0])), True, True,
                         "Exact solution", "test", 2, 1, 1, 0.1)
    plan = plan_from_result(ROBOT, scene, fake)
    assert not plan.metrics["collision_free"]
    assert plan.verdict is not None and plan.verdict.valid is False
    reason = f"certified clearance {plan.metrics['min_clearance_mm']:.3f} mm below the required 2 mm"
    assert plan.metrics["min_clearance_mm"] < 0 and plan.certificate.collision_free is False
    assert plan.verdict.reason == reason
    assert not plan.ok and plan.failure_reason == reason
    back = Plan.from_dict(json.loads(json.dumps(to_jsonable(plan.to_dict()))))
    assert not back.ok and back.failure_reason == plan.failure_reason


def test_unreachable_waypoint_is_reported_by_the_continuation():
    far = PAPER_START + np.array([0.0, 0.0, 200.0])  # 200 mm above the tip: beyond the robot
    track = track_tip_path(ROBOT, Q_START, [PAPER_START, far], step_mm=5.0)
    assert not track.success
    assert track.message.startswith("tip target ") and "(joint limits or singular Jacobian)" in track.message
    assert f" of {len(track.q)} missed by " in track.message
    assert np.all(ROBOT.within_limits(track.q))
    short = track_tip_path(ROBOT, Q_START, [PAPER_START, far], step_mm=5.0, stop_on_failure=True)
    assert len(short.q) < len(track.q) and short.residual_mm[-1] > 0.01


def test_track_rejects_bad_arguments():
    with pytest.raises(ValueError, match=r"^track_tip_path needs waypoints, step_mm > 0 and tol_mm > 0 \(got "
                       r"0 waypoints, step_mm=1.0, tol_mm=0.01\)$"):
        track_tip_path(ROBOT, Q_START, np.zeros((0, 3)))


def test_track_accept_threshold_is_separate_from_the_newton_target():
    # 0.05 mm above the highest tip the robot has (straight at z_max: 365 mm), so never reached.
    q0 = np.array([0.05, 0.0, 0.05, 0.0, 60.0])
    path = [ROBOT.tip_position(q0), [0.0, 0.0, 365.05]]
    strict = track_tip_path(ROBOT, q0, path, tol_mm=1e-4)
    loose = track_tip_path(ROBOT, q0, path, tol_mm=1e-4, accept_mm=1.0)
    assert not strict.success and loose.success
    assert np.array_equal(strict.q, loose.q) and strict.residual_mm[-1] > 0.05


def test_track_follows_the_line_within_tolerance():
    goal = PAPER_START + np.array([10.0, -5.0, -8.0])
    track = track_tip_path(ROBOT, Q_START, [PAPER_START, goal], step_mm=1.0, tol_mm=1e-3)
    assert track.success and track.message == "every target reached"
    assert len(track.q) == 15  # ceil(|d| = 13.7 mm / 1 mm) + the start
    assert np.max(np.linalg.norm(ROBOT.tip_position(track.q) - track.targets, axis=1)) <= 1e-3
    assert np.all(ROBOT.within_limits(track.q))
    assert list(track.waypoint_index) == [0, 14]


def test_workspace_bounds_grow_and_clip():
    lo, hi = workspace_bounds(ROBOT, [PAPER_START, PAPER_GOAL], 50.0)
    assert np.allclose(lo, np.minimum(PAPER_START, PAPER_GOAL) - 50.0)
    assert np.allclose(hi[1:], np.maximum(PAPER_START, PAPER_GOAL)[1:] + 50.0)
    assert 98.5 < hi[0] < 98.5 + 50.0  # clipped: the tip's x reaches about 138 mm at most
    # The straight robot at z_max is the highest tip: 140 + 60 + 165 mm; the box stops there.
    _, hi = workspace_bounds(ROBOT, [PAPER_START, PAPER_GOAL], 100.0)
    assert hi[2] == pytest.approx(365.0)


@pytest.mark.parametrize(("option", "value", "message"), [
    ("time_budget_s", 0.0, "time_budget_s must be a finite number > 0, got 0.0"),
    ("range_mm", -1.0, "range_mm must be > 0, got -1.0"),
    ("goal_bias", 1.5, "goal_bias must be in [0, 1], got 1.5"),
    ("max_iterations", 0, "max_iterations must be >= 1, got 0"),
])
def test_bad_options_raise_with_the_option_named(option, value, message):
    with pytest.raises(ValueError, match=f"^{message.replace('[', '.').replace(']', '.')}$"):
        solve_rrtstar(ROBOT, one_obstacle_scene(), **{option: value})


def test_no_leak_warnings_at_interpreter_exit():
    code = ("from tdcr_planner import Robot, PAPER_GOAL\nfrom tdcr_planner.world.scene import Scene\n"
            "from tdcr_planner.planning.rrtstar import solve_rrtstar\nimport numpy as np\n"
            f"q = np.array({Q_START.tolist()})\n"
            "r = solve_rrtstar(Robot.default(), Scene(start_configuration=q, goal=PAPER_GOAL), rng=1,"
            " time_budget_s=5.0, max_iterations=20)\nprint(r.nit)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "20"
    assert out.stderr == ""


def _scene_file(tmp_path, obstacles: str = "") -> str:
    path = tmp_path / "scene.toml"
    path.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n'
                    f"start_configuration = {Q_START.tolist()}\ngoal = {PAPER_GOAL.tolist()}\n" + obstacles)
    return str(path)


def test_cli_plan_rrtstar_writes_a_checked_plan_file(tmp_path, capsys):

    out = tmp_path / "plan.json"
    rc = main(["plan", "--scene", _scene_file(tmp_path), "--method", "rrtstar", "--seed", "7",
               "--time-budget", "6", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err == ""
    plan = Plan.load(out)
    assert plan.method == "rrtstar" and plan.seed == 7
    assert plan.info["exact"] is True and plan.verdict == Verdict(True, "")
    assert plan.info["time_budget_s"] == 6.0
    assert plan.info["settings"]["range_mm"] == 20.0 and plan.info["settings"]["margin_mm"] == 50.0
    assert '"method": "rrtstar"' in captured.out


def test_cli_plan_rrtstar_without_exact_path_exits_3_and_says_why(tmp_path, capsys):

    # Six spheres caging the goal: gaps of 5.5 mm between them, narrower than the 12 mm body.
    centres = PAPER_GOAL + 18.0 * np.vstack([np.eye(3), -np.eye(3)])
    cage = "".join(f'[[obstacle]]\ntype = "sphere"\ncenter = {c.tolist()}\nradius = 10.0\n' for c in centres)
    out = tmp_path / "plan.json"
    rc = main(["plan", "--scene", _scene_file(tmp_path, cage), "--method", "rrtstar", "--seed", "1",
               "--time-budget", "0.5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 3
    plan = Plan.load(out)  # written anyway
    assert plan.info["exact"] is False and plan.verdict is not None and plan.verdict.valid is False
    gap = float(np.linalg.norm(plan.tip_path[-1] - PAPER_GOAL))
    assert gap > 0.5 and plan.metrics["goal_error_mm"] == pytest.approx(gap)
    assert plan.failure_reason.startswith(f"goal not reached ({gap:.1f} mm)")
    assert err == (f"tdcr-planner: the rrtstar plan is not valid ({plan.failure_reason}); "
                   "the plan was written anyway\n")


def test_goal_not_reached_within_the_iterations_is_invalid_with_its_distance():
    scene = one_obstacle_scene()
    result = solve_rrtstar(ROBOT, scene, rng=3, time_budget_s=60.0, max_iterations=10)
    assert not result.exact and result.nit == 10
    plan = plan_from_result(ROBOT, scene, result, seed=3)
    gap = float(np.linalg.norm(plan.tip_path[-1] - scene.goal))
    assert gap > 10.0  # ten 10 mm steps cannot cover the 80 mm to the goal around the sphere
    assert not plan.ok and plan.verdict is not None and plan.verdict.valid is False
    assert re.fullmatch(r"goal not reached \(\d+\.\d mm\)", plan.failure_reason), plan.failure_reason
    assert plan.failure_reason == f"goal not reached ({gap:.1f} mm)"  # collision-free and followed


def test_reference_length_is_the_default_robots():
    assert ROBOT.total_length == REFERENCE_LENGTH_MM
    assert scaled_defaults(ROBOT) == DEFAULTS  # the default robot's numbers, to the bit


def _doubled(robot: Robot) -> Robot:
    """The robot with every length twice as long (angles and rates as they were)."""
    return Robot(base_length=2 * robot.base_length, segment1_length=2 * robot.segment1_length,
                 link_length=2 * robot.link_length, segment2_length=2 * robot.segment2_length,
                 tip_length=2 * robot.tip_length, outer_diameter=2 * robot.outer_diameter,
                 tendon_radius=2 * robot.tendon_radius, bend_max=robot.bend_max, z_min=2 * robot.z_min,
                 z_max=2 * robot.z_max)


def test_defaults_scale_with_the_robot_and_explicit_options_override():
    big = _doubled(ROBOT)
    scene = Scene(start_configuration=Q_START, goal=big.tip_position(Q_START + [0.1, 0.0, 0.1, 0.0, 5.0]))
    d = scaled_defaults(big)
    assert (d["range_mm"], d["step_mm"], d["margin_mm"]) == (40.0, 4.0, 100.0)
    assert d["goal_threshold_mm"] == 0.5 and d["tol_mm"] == DEFAULTS["tol_mm"]  # accuracies, not sizes
    r = solve_rrtstar(big, scene, rng=1, time_budget_s=30.0, max_iterations=3)
    s = r.settings
    assert (s["range_mm"], s["step_mm"], s["margin_mm"], s["length_scale"]) == (40.0, 4.0, 100.0, 2.0)
    assert s["goal_threshold_mm"] == 0.5
    plan = plan_from_result(big, scene, r)
    assert plan.info["range_mm"] == 40.0 and plan.info["settings"]["margin_mm"] == 100.0
    r = solve_rrtstar(big, scene, rng=1, time_budget_s=30.0, max_iterations=3, range_mm=7.0, step_mm=1.5,
                      margin_mm=30.0)
    assert (r.settings["range_mm"], r.settings["step_mm"], r.settings["margin_mm"]) == (7.0, 1.5, 30.0)
    r = solve_rrtstar(ROBOT, one_obstacle_scene(), rng=1, time_budget_s=30.0, max_iterations=3)
    assert (r.settings["range_mm"], r.settings["step_mm"], r.settings["margin_mm"]) == (20.0, 2.0, 50.0)


@pytest.mark.parametrize(("argv", "message"), [
    (["--method", "code", "--time-budget", "inf"], "tdcr-planner plan: error"
        ": argument --time-budget: inf is not a finite number (allowed: (0, 86400] s)"),
    (["--method", "rrtstar", "--time-budget", "0"], "tdcr-planner plan: error: argument --time-budget: 0"
        " is out of range (allowed: (0, 86400] s)"),
])
def test_cli_time_budget_errors(tmp_path, capsys, argv, message):

    rc = main(["plan", "--scene", "case1", "--out", str(tmp_path / "p.json"), *argv])
    assert rc == 2
    assert capsys.readouterr().err == error_line(message) + "\n"


def test_an_infinite_rrtstar_budget_is_refused_not_run_forever(capsys):
    from tdcr_planner.planning.rrtstar import solve_rrtstar

    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    with pytest.raises(ValueError, match="finite"):
        solve_rrtstar(robot, scene, time_budget_s=math.inf)
    code, _, err = run_cli(capsys, "plan", "--scene", "case1", "--method", "rrtstar", "--time-budget", "inf",
                        "--out", "never.json")
    assert code == 2
    one_line_error(err, "--time-budget", "finite")


def test_a_search_that_stops_short_is_completed_by_a_final_connect_to_the_goal():
    scene = Scene(clearance=2.0, start_configuration=Q_START, goal=PAPER_GOAL, name="free")
    result = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=60.0, max_iterations=3, goal_bias=0.0)
    valid = result.counters.get("goal_connect_valid", 0) + result.counters.get("goal_connect_toward_valid", 0)
    assert result.exact and valid >= 1, result.message
    assert result.message.startswith("exact solution after a final connect to the goal")
    assert np.array_equal(result.x[-1], PAPER_GOAL) and "goal_connect_s" in result.timings
    plan = plan_from_result(ROBOT, scene, result, seed=1)
    assert plan.ok, plan.failure_reason


def test_the_papers_rrtstar_has_no_final_connect_to_the_goal():
    scene = Scene(clearance=2.0, start_configuration=Q_START, goal=PAPER_GOAL, name="free")
    paper = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=60.0, max_iterations=3, goal_bias=0.0,
                          goal_connect=False)
    assert not paper.exact and paper.settings["goal_connect"] is False
    assert "goal_connect_tried" not in paper.counters and "goal_connect_s" not in paper.timings
    assert not plan_from_result(ROBOT, scene, paper, seed=1).ok


def test_a_continuation_resolved_toward_a_configuration_arrives_at_it_whatever_the_step():
    from tdcr_planner.planning.cspace import goal_configurations

    solutions = goal_configurations(ROBOT, Scene(start_configuration=Q_START, goal=PAPER_GOAL))
    near = solutions[np.argmin(np.max(np.abs(solutions - Q_START), axis=-1))]
    far = solutions[np.argmax(np.max(np.abs(solutions - near), axis=-1))]  # the same goal tip, other body
    for toward in (near, far):
        coarse = track_tip_path(ROBOT, Q_START, [PAPER_START, PAPER_GOAL], step_mm=2.0, tol_mm=1e-3,
                                toward=toward)
        fine = track_tip_path(ROBOT, Q_START, [PAPER_START, PAPER_GOAL], step_mm=0.5, tol_mm=1e-3,
                              toward=toward)
        assert coarse.success and fine.success
        assert np.allclose(coarse.q[-1], toward, atol=1e-3) and np.allclose(fine.q[-1], toward, atol=1e-3)
        # The reference, not the step, fixes the body: the coarse track's configurations are the fine one's.
        on_fine = [np.argmin(np.linalg.norm(fine.targets - t, axis=-1)) for t in coarse.targets]
        w, w_fine = (kin.configuration_to_uv(t.q) / UV_WEIGHTS for t in (coarse, fine))
        assert np.max(np.abs(w - w_fine[on_fine])) < 0.01
        # The reference moves at most TOWARD_STEP between two targets.
        assert len(coarse.q) > np.max(np.abs(w[-1] - w[0])) / TOWARD_STEP


@pytest.fixture(scope="module")
def blocked_near_the_goal():
    """A generated sparse scene where the bodies the 50-iteration tree carries near the goal have no
    plain continuation to it."""
    from tdcr_planner.campaign.generator import generate_scenes

    return generate_scenes(ROBOT, "sparse", 1, rng=[0, 0])[0]


@pytest.mark.slow
def test_the_final_connect_resolves_the_continuation_toward_a_goal_ik_solution(blocked_near_the_goal,
                                                                                  monkeypatch):
    scene = blocked_near_the_goal
    result = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=60.0, max_iterations=50)
    assert result.exact and result.counters["goal_connect_toward_valid"] >= 1, result.message
    assert result.goal_configuration is not None
    assert np.allclose(ROBOT.tip_position(result.goal_configuration), scene.goal, atol=1e-2)
    plan = plan_from_result(ROBOT, scene, result, seed=1)
    assert plan.ok, plan.failure_reason
    # The plan's continuation arrives where the connect's did: at that goal configuration.
    assert np.allclose(plan.configurations[-1], result.goal_configuration, atol=1e-2)
    assert plan.info["goal_configuration"] == result.goal_configuration.tolist()
    # The plain continuation alone (the carried bodies) does not get there.
    monkeypatch.setattr(rrtstar, "GOAL_CONNECT_CONFIGURATIONS", 0)
    plain = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=60.0, max_iterations=50)
    assert not plain.exact and plain.goal_configuration is None
    assert "goal_connect_toward_tried" not in plain.counters and plain.counters["goal_connect_tried"] >= 1


def test_a_search_with_the_final_connect_leaves_it_a_share_of_the_budget():
    scene = Scene(clearance=2.0, start_configuration=Q_START, goal=PAPER_GOAL, name="free")
    tuned = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=10.0, max_iterations=3, goal_bias=0.0)
    paper = solve_rrtstar(ROBOT, scene, rng=1, time_budget_s=10.0, max_iterations=3, goal_bias=0.0,
                          goal_connect=False)
    assert tuned.settings["reserve_s"] == pytest.approx(rrtstar.GOAL_CONNECT_SHARE * 10.0)
    assert paper.settings["reserve_s"] == 0.0


def test_the_edge_checks_keep_a_margin_above_the_clearance_except_the_papers():
    from tdcr_planner.experiments.table3 import PAPER_RRTSTAR

    scene = one_obstacle_scene()
    q = np.array([Q_START])
    gap = float(scene.clearance_of(ROBOT, q).minimum[0])
    assert scene.collision_free(ROBOT, q, margin_mm=gap - scene.clearance - 0.01)[0]
    assert not scene.collision_free(ROBOT, q, margin_mm=gap - scene.clearance + 0.01)[0]
    assert DEFAULTS["check_margin_mm"] > 0 and PAPER_RRTSTAR["check_margin_mm"] == 0.0
    with pytest.raises(ValueError, match=r"^check_margin_mm must be >= 0, got -0.1$"):
        solve_rrtstar(ROBOT, scene, check_margin_mm=-0.1)
