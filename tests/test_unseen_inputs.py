"""Robots, scenes and files unlike the built-in ones: valid-but-unusual input works, bad input is
refused in one line naming the file and field (exit 2), never with a traceback."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tdcr_planner import Robot, load_robot
from tdcr_planner.cli import main
from tdcr_planner.endpoints import endpoint_configurations
from tdcr_planner.errors import ConfigError
from tdcr_planner.planning.plan import Plan
from tdcr_planner.planning.planner import plan
from tdcr_planner.scene import Scene

QUICK = ["--iterations", "3", "--popsize", "4", "--seed", "0"]

#: Robots unlike the default: short and thin, long with a bend limit past 90 degrees and a negative
#: z_T range, a tight bend limit.
ROBOTS = {
    "short": dict(base_length=50.0, segment1_length=40.0, link_length=5.0, segment2_length=40.0,
                  tip_length=2.0, outer_diameter=6.0, tendon_radius=2.5, bend_max=1.2, z_min=0.0,
                  z_max=20.0, tendon_rate_max=5.0, translation_rate_max=5.0),
    "long": dict(base_length=300.0, segment1_length=200.0, link_length=20.0, segment2_length=200.0,
                 tip_length=15.0, outer_diameter=20.0, tendon_radius=8.0, bend_max=2.5, z_min=-50.0,
                 z_max=100.0, tendon_rate_max=50.0, translation_rate_max=50.0),
    "tight": dict(base_length=140.0, segment1_length=75.0, link_length=10.0, segment2_length=75.0,
                  tip_length=5.0, outer_diameter=12.0, tendon_radius=5.0, bend_max=0.3, z_min=10.0,
                  z_max=30.0, tendon_rate_max=20.0, translation_rate_max=20.0),
}


def _robot_toml(values: dict, extra: str = "") -> str:
    geo = ("base_length", "segment1_length", "link_length", "segment2_length", "tip_length",
           "outer_diameter", "tendon_radius")
    lines = ['format = "tdcr-robot"', "version = 1", "[geometry]"]
    lines += [f"{k} = {values[k]!r}" for k in geo]
    lines.append("[limits]")
    lines += [f"{k} = {v!r}" for k, v in values.items() if k not in geo]
    return "\n".join(lines) + "\n" + extra


def _scene_toml(clearance=2.0, start=None, goal=None, start_configuration=None, obstacles=()) -> str:
    lines = ['format = "tdcr-scene"', "version = 1", f"clearance = {clearance!r}"]
    for key, v in (("start", start), ("goal", goal), ("start_configuration", start_configuration)):
        if v is not None:
            lines.append(f"{key} = {[float(x) for x in v]}")
    for c, r in obstacles:
        lines += ["[[obstacle]]", 'type = "sphere"', f"center = {[float(x) for x in c]}", f"radius = {r!r}"]
    return "\n".join(lines) + "\n"


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(err: str, *names: str) -> None:
    """A user error: one line on stderr, naming each of ``names``, no traceback."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])


# ------------------------------------------------------------------ JSON of numpy non-finites
def test_numpy_inf_and_nan_become_json_null(tmp_path, capsys):
    """JSON has no inf/NaN: numpy scalars too must become null (the ik command printed
    ``Infinity`` for the residual of a target 1e300 mm away: not JSON other tools can read)."""
    from tdcr_planner.io import to_jsonable, write_json

    assert to_jsonable({"a": np.float64("inf"), "b": np.float32("nan"), "c": np.float64(2.5)}) == \
        {"a": None, "b": None, "c": 2.5}
    path = write_json(tmp_path / "x.json", {"m": np.float64("-inf")})
    assert json.loads(path.read_text()) == {"m": None}
    code, out, err = _run(capsys, "ik", "--tip", "0,0,1e300")
    assert code == 3 and err == ""
    assert json.loads(out, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))["success"] is False


# ------------------------------------------------------------------ plans without obstacles
def test_a_plan_of_a_scene_without_obstacles_loads_and_views(tmp_path, capsys):
    """min_clearance_mm of an obstacle-free scene is +inf, written as JSON null: reading it back
    must give inf again (view, animate, run all format it), not None."""
    robot = Robot(**ROBOTS["short"])
    q0 = np.array([0.6, 0.3, 0.5, -0.5, 10.0])
    goal = robot.tip_position(np.array([0.7, 1.6, 0.6, 0.8, 6.0]))
    scene = Scene(start_configuration=q0, goal=goal, clearance=1.0)
    p = plan(robot, scene, "code", rng=0, maxiter=2, popsize=4)
    assert p.metrics["min_clearance_mm"] == math.inf
    path = p.save(tmp_path / "free.json")
    assert json.loads(path.read_text())["metrics"]["min_clearance_mm"] is None
    loaded = Plan.load(path)
    assert loaded.metrics["min_clearance_mm"] == math.inf
    assert loaded.metrics["collision_free"] is True
    code, out, err = _run(capsys, "view", path, "--out", tmp_path / "free.html")
    assert code == 0, err
    assert (tmp_path / "free.html").stat().st_size > 0


def test_plan_metrics_of_the_wrong_type_are_refused_naming_the_field(tmp_path):
    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    data = plan(robot, scene, "code", rng=0, maxiter=1, popsize=4).to_dict()
    from tdcr_planner.io import to_jsonable

    data = to_jsonable(data)
    bad = dict(data, metrics=dict(data["metrics"], collision_free="yes"))
    with pytest.raises(ConfigError, match="collision_free"):
        Plan.from_dict(bad, "p.json")
    bad = dict(data, metrics=dict(data["metrics"], goal_error_mm="small"))
    with pytest.raises(ConfigError, match="goal_error_mm"):
        Plan.from_dict(bad, "p.json")


# --------------------------------------------------------------- IK at the joint limits
@pytest.mark.parametrize("name", ["default", "short", "long", "tight"])
def test_tip_ik_reaches_targets_that_need_a_segment_at_its_bend_limit(name):
    """FK of configurations with both bends near bend_max (and z_T at a bound) is reachable by
    construction; the least-bending IK used to stall on the limit short of such targets and the
    planner then refused a reachable start or goal."""
    robot = Robot.default() if name == "default" else Robot(**ROBOTS[name])
    rng = np.random.default_rng(0)
    n = 120
    q = np.column_stack([robot.bend_max * rng.uniform(0.9, 1.0, n), rng.uniform(-np.pi, np.pi, n),
                         robot.bend_max * rng.uniform(0.9, 1.0, n), rng.uniform(-np.pi, np.pi, n),
                         np.where(rng.uniform(size=n) < 0.5, robot.z_min, robot.z_max)])
    tip = robot.tip_position(q)
    res = robot.inverse(tip)
    assert res.success.all(), res.residual_mm.max()
    assert np.all(robot.within_limits(res.q))
    assert np.max(np.linalg.norm(robot.tip_position(res.q) - tip, axis=-1)) < 1e-6


def test_scene_start_at_the_workspace_boundary_is_accepted():
    robot = Robot(**ROBOTS["tight"])
    start = robot.tip_position(np.array([0.2997, 0.0, 0.2997, 0.0, robot.z_max]))
    goal = robot.tip_position(np.array([0.2997, 2.5, 0.297, -1.0, robot.z_min]))
    q0, q_goal = endpoint_configurations(robot, Scene(start=start, goal=goal))
    assert np.linalg.norm(robot.tip_position(q0) - start) < 1e-6
    assert np.linalg.norm(robot.tip_position(q_goal) - goal) < 1e-6


def test_unreachable_tip_still_fails_cleanly():
    robot = Robot(**ROBOTS["long"])
    res = robot.inverse(np.array([[5000.0, 0.0, 0.0], [0.0, 0.0, -2000.0]]))
    assert not res.success.any()
    assert np.all(np.isfinite(res.q)) and np.all(robot.within_limits(res.q))


# ------------------------------------------------------------------ bad robot and scene files
def test_a_binary_robot_file_is_refused_naming_it(tmp_path, capsys):
    path = tmp_path / "robot.toml"
    path.write_bytes(b"\x00\xff\xfe format")
    with pytest.raises(ConfigError, match="robot.toml: not valid TOML"):
        Robot.from_toml(path)
    code, _, err = _run(capsys, "fk", "--robot", path, "--q", "0.3,0,0.3,0,10")
    assert code == 2
    _one_line_error(err, "robot.toml")


@pytest.mark.parametrize("plant, key", [("fricton_coefficient = 0.5", "fricton_coefficient"),
                                        ('friction_coefficient = "a"', "friction_coefficient"),
                                        ("vertebrae_per_segment = 0", "vertebrae_per_segment")])
def test_a_bad_plant_table_is_refused_when_the_robot_is_loaded(tmp_path, capsys, plant, key):
    """[plant] was only checked when a simulation built the plant: a typo passed fk and plan
    silently (the default used instead) and was copied into the plan file. The robot model does not
    read [plant] (it belongs to the simulator); load_robot checks it with the file."""
    path = tmp_path / "robot.toml"
    path.write_text(_robot_toml(ROBOTS["short"], f"[plant]\n{plant}\n"))
    with pytest.raises(ConfigError, match=key):
        load_robot(path)
    code, _, err = _run(capsys, "fk", "--robot", path, "--q", "0.3,0,0.3,0,10")
    assert code == 2
    _one_line_error(err, "robot.toml", "[plant]", key)


def test_a_valid_plant_table_loads_and_round_trips(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(_robot_toml(ROBOTS["long"], "[plant]\nvertebrae_per_segment = 10\n"
                                "friction_coefficient = 0.1\n"))
    robot = Robot.from_toml(path)
    assert robot.plant == {"vertebrae_per_segment": 10, "friction_coefficient": 0.1}
    again = tmp_path / "again.toml"
    again.write_text(robot.to_toml())
    assert Robot.from_toml(again) == robot and Robot.from_toml(again).plant == robot.plant


@pytest.fixture(scope="module")
def plan_dict():
    from tdcr_planner.io import to_jsonable

    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    return to_jsonable(plan(robot, scene, "code", rng=0, maxiter=1, popsize=4).to_dict())


@pytest.mark.parametrize("field, value, message", [
    ("info", [1], "info must be an object"),
    ("history", [[1, 2], [3]], "history must be a list of numbers"),
    ("history", [[1.0], [2.0]], "history must be a list of numbers"),
    ("method", None, "method must be a non-empty string"),
    ("method", 3, "method must be a non-empty string"),
])
def test_plan_files_with_malformed_fields_are_refused_naming_them(tmp_path, capsys, plan_dict, field, value,
                                                                  message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(dict(plan_dict, **{field: value})))
    with pytest.raises(ConfigError, match=message):
        Plan.load(path)
    code, _, err = _run(capsys, "view", path, "--out", tmp_path / "v.html")
    assert code == 2
    _one_line_error(err, "bad.json", field)


def test_plan_files_with_null_info_or_history_still_load(tmp_path, plan_dict):
    path = tmp_path / "old.json"
    path.write_text(json.dumps(dict(plan_dict, info=None, history=None)))
    p = Plan.load(path)
    assert p.info == {} and p.history.shape == (0,)


# ------------------------------------------------------------------ outputs that cannot be written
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
        argv = ["plan", "--scene", "case1", *QUICK, "--out", outs["--out"]]
        if outs["--plot"] is not None:
            argv += ["--plot", outs["--plot"]]
        code, _, err = _run(capsys, *argv)
        assert code == 2
        _one_line_error(err, str(bad), says)
    assert not (tmp_path / "p.json").exists()


def test_plan_refuses_a_figure_format_it_cannot_write_before_planning(tmp_path, capsys, monkeypatch):
    """--plot plan.xyz failed after the search with matplotlib's message, which named no file."""
    import tdcr_planner.planning.planner as planner
    from tdcr_planner.viz.figures import plt, save_figure

    monkeypatch.setattr(planner, "plan", lambda *a, **k: pytest.fail("planned before checking --plot"))
    code, _, err = _run(capsys, "plan", "--scene", "case1", *QUICK, "--out", tmp_path / "p.json",
                        "--plot", tmp_path / "p.xyz")
    assert code == 2
    _one_line_error(err, "p.xyz", "'xyz'")
    with pytest.raises(ConfigError, match="p.xyz"):
        save_figure(plt.figure(), tmp_path / "p.xyz")
    assert save_figure(plt.figure(), tmp_path / "p.svg").stat().st_size > 0


def test_view_and_animate_refuse_an_output_folder_in_one_line(tmp_path, capsys, plan_dict):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(plan_dict))
    (tmp_path / "folder").mkdir()
    for cmd in ("view", "animate"):
        code, _, err = _run(capsys, cmd, path, "--out", tmp_path / "folder")
        assert code == 2
        _one_line_error(err, "folder", "is a folder")
        assert ".tmp" not in err and ".gif" not in err  # no temporary file names


# ------------------------------------------------------------------ RRT* budget
def test_an_infinite_rrtstar_budget_is_refused_not_run_forever(capsys):
    from tdcr_planner.planning.rrtstar import solve_rrtstar

    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    with pytest.raises(ValueError, match="finite"):
        solve_rrtstar(robot, scene, time_budget_s=math.inf)
    code, _, err = _run(capsys, "plan", "--scene", "case1", "--method", "rrtstar", "--time-budget", "inf",
                        "--out", "never.json")
    assert code == 2
    _one_line_error(err, "--time-budget", "finite")


# ------------------------------------------------------------------ CLI vectors starting with a minus
def test_vectors_with_a_negative_first_value_are_values_not_options(tmp_path, capsys):
    """argparse took "-48.5,65,292.8" for an unknown option: `ik --tip -48.5,...` failed with
    'expected one argument'. A negative x is an ordinary tip position."""
    code, out, err = _run(capsys, "ik", "--tip", "-48.5,65,292.8")
    assert code == 0, err
    assert np.allclose(json.loads(out)["tip_position_mm"], [-48.5, 65, 292.8], atol=1e-6)
    code, out, err = _run(capsys, "fk", "--q", "-0.3,0,0.3,0,10")
    assert code == 0, err
    assert json.loads(out)["within_limits"] is False
    code, out, err = _run(capsys, "plan", "--scene", "case1", "--start", "-10,20,290",
                          "--goal", "-5.5,-60,280", *QUICK, "--out", tmp_path / "neg.json")
    assert code in (0, 3), err
    assert np.allclose(Plan.load(tmp_path / "neg.json").scene.goal, [-5.5, -60, 280])
