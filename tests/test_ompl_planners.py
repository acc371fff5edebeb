"""OMPL's other asymptotically optimal planners: registry, options, the order-free state map, honest plans."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import assert_each_planner_exits_quietly
from tdcr_planner import PAPER_GOAL, Robot
from tdcr_planner.model import kinematics as kin
from tdcr_planner.model.ik import UV_WEIGHTS
from tdcr_planner.planning.ompl_planners import PLANNERS, _StateMap, plan_ompl, solve_ompl
from tdcr_planner.planning.plan import Plan
from tdcr_planner.planning.planner import METHODS, get_method, plan
from tdcr_planner.world.scene import Scene, load_scene

ROBOT = Robot.default()
# Least-bending IK of the paper's start point (as in test_rrtstar).
Q_START = np.array([0.621070795921408, 0.9297613042477408, 0.1882891654358298, 0.9297613042477417,
                    14.409304643766223])
OPTS = {"step_mm": 2.0, "tol_mm": 0.1, "points_per_segment": 12, "map_step_mm": 10.0, "match_tolerance": 0.05}


def free_scene() -> Scene:
    return Scene(clearance=2.0, start_configuration=Q_START, goal=PAPER_GOAL, name="free")


def one_sphere_scene() -> Scene:
    """A sphere on the straight tip line from the paper's start to its goal (as in test_rrtstar)."""
    return Scene(centers=[[73.5, 73.0, 262.0]], radii=[12.0], clearance=2.0, start_configuration=Q_START,
                 goal=PAPER_GOAL, name="one-sphere")


def test_every_planner_is_a_registered_method():
    for name in PLANNERS:
        method = get_method(name)
        assert method.__module__ == "tdcr_planner.planning.ompl_planners" and METHODS[name] is method
        assert method.__name__ == f"plan_{name}" and PLANNERS[name].ompl_class in method.__doc__


def _consistent(p: Plan, scene: Scene) -> None:
    """The plan's verdict agrees with its own certified metrics and search result."""
    m, info = p.metrics, p.info
    assert p.certificate is not None and m["collision_free"] == p.certificate.collision_free
    reasons = p.failure_reason.split("; ") if not p.ok else []
    assert (not info["exact"]) == any(r.startswith("goal not reached (") for r in reasons)
    assert (not m["collision_free"]) == any(r.startswith("certified clearance ") for r in reasons)
    assert (not info["ik_continuation"]["ok"]) == ("IK continuation missed the path" in reasons)
    if p.ok:
        assert m["collision_free"] and m["min_clearance_mm"] >= scene.clearance
        assert m["goal_error_mm"] <= info["settings"]["goal_threshold_mm"] + info["settings"]["tol_mm"]
    else:
        assert p.verdict is not None and p.verdict.reason == p.failure_reason != ""
    if not info["exact"]:
        assert reasons[0] == f"goal not reached ({m['goal_error_mm']:.1f} mm)"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_each_planner_plans_case1_within_its_budget(name):
    scene = load_scene("case1")
    p = plan(ROBOT, scene, name, rng=2, time_budget_s=2.0)
    assert p.method == name and p.seed == 2
    assert p.info["ompl_planner"] == PLANNERS[name].ompl_class and p.info["settings"]["method"] == name
    assert p.info["settings"]["validator"] == ("tree" if PLANNERS[name].tree else "state map")
    # The budget holds (AORRTC's shortcutting would run on; PRM* checks it from a second thread).
    assert p.info["timings"]["setup_s"] + p.info["timings"]["solve_s"] <= 2.0 + 0.5
    assert p.info["ik_continuation"]["restart_at_waypoints"] is (not PLANNERS[name].tree)
    _consistent(p, scene)


@pytest.mark.parametrize(("name", "cap"), [("informedrrtstar", {"max_iterations": 40}),
                                           ("sorrtstar", {"max_iterations": 40}),
                                           ("bitstar", {"max_iterations": 40}),
                                           ("fmt", {"num_samples": 30})])
def test_same_seed_same_path(name, cap):
    # FMT* is repeatable when it finishes its samples within the budget (prmstar and aorrtc are not).
    scene = one_sphere_scene()
    a, b, c = (solve_ompl(ROBOT, scene, name, rng=s, time_budget_s=60.0, **cap) for s in (4, 4, 5))
    assert a.x.shape == b.x.shape and np.array_equal(a.x, b.x)
    assert np.array_equal(a.configurations, b.configurations) and a.counters == b.counters
    assert not (a.x.shape == c.x.shape and np.array_equal(a.x, c.x))
    if "max_iterations" in cap:
        assert a.nit == cap["max_iterations"]


def test_the_state_map_does_not_depend_on_call_order():
    scene = free_scene()
    start = tuple(float(v) for v in ROBOT.tip_position(Q_START))
    keys = [tuple(np.add(start, d)) for d in ([3.0, -2.0, -4.0], [10.0, 4.0, -12.0], [-6.0, 8.0, -3.0])]
    one, two = _StateMap(ROBOT, scene, Q_START, OPTS), _StateMap(ROBOT, scene, Q_START, OPTS)
    assert one.check_motion(start, keys[0]) and one.check_motion(keys[0], keys[1])
    for k in reversed(keys):
        two.configuration(k)
    for k in keys:
        assert np.array_equal(one.configuration(k), two.configuration(k))
        assert np.linalg.norm(ROBOT.tip_position(one.configuration(k)) - k) <= OPTS["tol_mm"]
    assert np.array_equal(one.configuration(start), Q_START)
    assert one.check_motion(keys[0], keys[1])
    assert one.counters["maps"] == two.counters["maps"] == 3  # each state mapped once, then cached


def test_an_edge_must_end_near_the_next_states_configuration():
    start = tuple(float(v) for v in ROBOT.tip_position(Q_START))
    a, b = tuple(np.add(start, [8.0, 2.0, -6.0])), tuple(np.add(start, [14.0, 10.0, -4.0]))
    loose = _StateMap(ROBOT, free_scene(), Q_START, OPTS)
    assert loose.check_motion(a, b) and loose.check_motion(a, b)
    assert loose.counters["edge_valid"] == 1 and loose.counters["edge_cached"] == 1
    d = (kin.configuration_to_uv(loose.configuration(b)) - kin.configuration_to_uv(loose.configuration(a)))
    assert np.max(np.abs(d / UV_WEIGHTS)) > 1e-3  # the states' configurations differ: the check is real
    strict = _StateMap(ROBOT, free_scene(), Q_START, {**OPTS, "match_tolerance": 1e-9})
    assert not strict.check_motion(a, b) and strict.counters["end_mismatch"] == 1


def test_an_unreachable_state_has_no_usable_configuration():
    start = tuple(float(v) for v in ROBOT.tip_position(Q_START))
    far = (start[0], start[1], start[2] + 200.0)  # beyond the straight robot's reach
    states = _StateMap(ROBOT, free_scene(), Q_START, OPTS)
    assert not states.check_motion(start, far) and not states.check_motion(far, start)
    assert states.counters["end_unusable"] == 2 and states.counters["maps_unusable"] == 1


def test_after_the_budget_unchecked_motions_are_refused():
    start = tuple(float(v) for v in ROBOT.tip_position(Q_START))
    a = tuple(np.add(start, [8.0, 2.0, -6.0]))
    states = _StateMap(ROBOT, free_scene(), Q_START, OPTS)
    assert states.check_motion(start, a)
    states.deadline = 0.0
    assert states.check_motion(start, a)  # already checked: its verdict stands
    assert not states.check_motion(a, start)
    assert states.counters["refused_after_budget"] == 1 and states.counters.get("maps", 0) == 1


def test_defaults_scale_with_the_robot():
    base = solve_ompl(ROBOT, free_scene(), "bitstar", rng=1, time_budget_s=30.0, max_iterations=1).settings
    assert (base["step_mm"], base["margin_mm"], base["map_step_mm"]) == (2.0, 50.0, 10.0)
    big = Robot(base_length=280.0, segment1_length=150.0, link_length=20.0, segment2_length=150.0,
                tip_length=10.0, outer_diameter=24.0, tendon_radius=10.0, z_max=120.0)
    scene = Scene(start_configuration=Q_START, goal=big.tip_position(Q_START + [0.1, 0.0, 0.1, 0.0, 5.0]))
    s = solve_ompl(big, scene, "bitstar", rng=1, time_budget_s=30.0, max_iterations=1).settings
    assert (s["step_mm"], s["margin_mm"], s["map_step_mm"], s["length_scale"]) == (4.0, 100.0, 20.0, 2.0)
    assert s["goal_threshold_mm"] == 0.5 and s["match_tolerance"] == 0.05
    s = solve_ompl(big, scene, "informedrrtstar", rng=1, time_budget_s=30.0, max_iterations=1,
                   range_mm=6.0).settings
    assert s["range_mm"] == 6.0 and s["rewire_tolerance"] == 0.05 and "map_step_mm" not in s


@pytest.mark.parametrize(("planner", "options", "error", "message"), [
    ("pso", {}, ValueError, "unknown OMPL planner 'pso' (valid: aorrtc, bfmt, bitstar, fmt, informedrrtstar, "
     "prmstar, sorrtstar)"),
    ("bitstar", {"range_mm": 5.0}, ValueError, "range_mm applies to aorrtc, informedrrtstar, sorrtstar only, "
     "not bitstar"),
    ("fmt", {"max_iterations": 5}, ValueError,
     "max_iterations applies to bitstar, informedrrtstar, sorrtstar only (fmt counts no iterations)"),
    ("aorrtc", {"checkpoints": [0.5]}, ValueError, "checkpoints need a planner that resumes its search "
     "(aorrtc does not)"),
    ("fmt", {"num_samples": 0}, ValueError, "num_samples must be a whole number >= 1, got 0"),
    ("bitstar", {"samples_per_batch": 2.5}, ValueError,
     "samples_per_batch must be a whole number >= 1, got 2.5"),
    ("sorrtstar", {"goal_bias": 2.0}, ValueError, "goal_bias must be in [0, 1], got 2.0"),
    ("prmstar", {"match_tolerance": 0.0}, ValueError, "match_tolerance must be > 0, got 0.0"),
    ("prmstar", {"time_budget_s": float("inf")}, ValueError,
     "time_budget_s must be a finite number > 0, got inf"),
    ("bitstar", {"rnage_mm": 5.0}, TypeError, "solve_ompl() got an unexpected keyword argument 'rnage_mm'"),
])
def test_bad_options_raise_with_the_option_named(planner, options, error, message):
    with pytest.raises(error, match="^" + "".join("\\" + c if c in "()[]." else c for c in message) + "$"):
        solve_ompl(ROBOT, free_scene(), planner, **options)


def test_cli_plans_with_an_ompl_method_and_its_exit_code_follows_the_verdict(tmp_path, capsys):
    from tdcr_planner.cli import main

    out = tmp_path / "plan.json"
    rc = main(["plan", "--scene", "case1", "--method", "fmt", "--seed", "3", "--time-budget", "1.5",
               "--out", str(out)])
    err = capsys.readouterr().err
    p = Plan.load(out)
    assert p.method == "fmt" and p.seed == 3 and p.info["time_budget_s"] == 1.5
    if p.ok:
        assert rc == 0 and err == ""
    else:
        assert rc == 3 and err == (f"tdcr-planner: the fmt plan is not valid ({p.failure_reason}); "
                                   "the plan was written anyway\n")


@pytest.mark.slow
def test_no_leak_warnings_at_interpreter_exit():
    # AORRTC keeps its termination condition and BIT*'s planner data its space information: either
    # would make nanobind report leaked objects on stderr when the interpreter exits.
    assert_each_planner_exits_quietly("tdcr_planner.planning.ompl_planners", "PLANNERS", "plan_ompl",
                                      "time_budget_s=0.4", len(PLANNERS))


def test_plan_ompl_names_the_method_and_records_the_resolved_settings():
    p = plan_ompl(ROBOT, one_sphere_scene(), "bitstar", rng=6, time_budget_s=30.0, max_iterations=30)
    assert p.method == "bitstar" and p.seed == 6 and p.info["nodes"] is None
    s = p.info["settings"]
    assert s["planner"] == "BITstar" and s["samples_per_batch"] == 100 and s["max_iterations"] == 30
    assert p.info["iterations"] == 30
    _consistent(p, one_sphere_scene())


def test_a_path_that_does_not_leave_from_the_start_is_invalid():
    """OMPL 2.0.1's AORRTC returns goal-tree paths from the goal: refused, whatever OMPL calls them."""
    from tdcr_planner.planning.rrtstar import RRTStarResult, plan_from_result, track_tip_path

    scene = free_scene()
    q_goal = ROBOT.inverse(PAPER_GOAL[None]).q[0]
    near = track_tip_path(ROBOT, q_goal, np.array([PAPER_GOAL, PAPER_GOAL + [0.0, 0.0, 5.0]]), step_mm=1.0)
    x = np.array([PAPER_GOAL, PAPER_GOAL + [0.0, 0.0, 5.0], PAPER_GOAL])
    configurations = np.stack([q_goal, near.q[-1], q_goal])
    result = RRTStarResult(x, configurations, 10.0, True, True, "Exact solution", "exact solution", nodes=3,
                           nit=1, nfev=1, time_s=0.1, settings={"tol_mm": 0.1})
    p = plan_from_result(ROBOT, scene, result, 0, method="aorrtc", restart_at_waypoints=True)
    assert not p.ok and p.failure_reason.startswith("the path does not start at the start configuration")
