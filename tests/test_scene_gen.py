"""Scene generator and ``tdcr-planner scenes``: feasible by their certificate, obstructing, reproducible."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner.campaign import generator as scene_gen
from tdcr_planner.campaign.generator import FAMILIES, generate_scene, generate_scenes, write_scene_toml
from tdcr_planner.campaign.spec import parse_scenes
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError, GenerationError
from tdcr_planner.model.robot import Robot
from tdcr_planner.planning.certify import certify
from tdcr_planner.planning.endpoints import endpoint_configurations
from tdcr_planner.world.scene import Scene

CLEARANCE, MARGIN = 2.0, 5.0
COUNT = 3


def other_robot() -> Robot:
    """Not the default: other lengths, a thinner body, more bending, less travel."""
    data = Robot.default().to_dict()
    data["geometry"].update(base_length=100.0, segment1_length=60.0, link_length=6.0, segment2_length=90.0,
                            tip_length=3.0, outer_diameter=8.0)
    data["limits"].update(bend_max=2.0, z_max=40.0)
    return Robot.from_dict(data, where="<other robot>")


ROBOTS = {"default": Robot.default, "other": other_robot}


@pytest.fixture(scope="module")
def generated():
    """Scenes per (robot name, family), made once: (robot, scenes)."""
    cache: dict = {}

    def get(robot_name: str, family: str):
        if (robot_name, family) not in cache:
            robot = ROBOTS[robot_name]()
            cache[robot_name, family] = robot, generate_scenes(robot, family, COUNT, rng=11)
        return cache[robot_name, family]

    return get


CASES = [(r, f) for r in ROBOTS for f in FAMILIES]


@pytest.mark.slow
@pytest.mark.parametrize("robot_name, family", CASES)
def test_generated_scenes_are_feasible_by_their_certificate(generated, tmp_path, robot_name, family):
    robot, scenes = generated(robot_name, family)
    assert [s.name for s in scenes] == [f"{family}-{i:03d}" for i in range(COUNT)]
    for scene in scenes:
        # The file reads back to the same scene, every float exactly.
        path = write_scene_toml(scene, tmp_path / f"{scene.name}.toml")
        again = Scene.from_toml(path)
        assert again.to_dict() == scene.to_dict()
        np.testing.assert_array_equal(again.certificate_motion, scene.certificate_motion)
        assert scene.n_obstacles - scene.moving.sum() == FAMILIES[family]
        assert (family == "moving") == scene.moving.any()
        assert scene.clearance == CLEARANCE
        motion = again.certificate_motion
        assert motion.shape in (((3, 5), (4, 5)) if family == "bent" else ((2, 5),))
        np.testing.assert_array_equal(motion[0], again.start_configuration)
        np.testing.assert_allclose(robot.tip_position(motion[-1]), again.goal, atol=1e-9)
        cert = certify(robot, again, motion)
        assert cert.collision_free and cert.min_clearance_mm >= CLEARANCE + MARGIN, cert
        assert robot.within_limits(again.start_configuration)
        q0, q_goal = endpoint_configurations(robot, again)  # start and goal usable as they are
        np.testing.assert_array_equal(q0, again.start_configuration)
        assert np.linalg.norm(robot.tip_position(q_goal) - again.goal) < 1e-6
        assert family in scene.description and "seed 11" in scene.description


@pytest.mark.slow
@pytest.mark.parametrize("robot_name, family", [c for c in CASES if c[1] in ("sparse", "dense")])
def test_sparse_and_dense_obstruct_the_naive_motion(generated, robot_name, family):
    """The straight bending-vector motion to the least-bending IK of the goal does not keep the clearance."""
    robot, scenes = generated(robot_name, family)
    for scene in scenes:
        naive = np.stack([scene.start_configuration, robot.inverse(scene.goal[None]).q[0]])
        cert = certify(robot, scene, naive)
        assert cert.min_clearance_mm < scene.clearance, (scene.name, cert)


@pytest.mark.slow
@pytest.mark.parametrize("robot_name", list(ROBOTS))
def test_narrow_spheres_leave_a_gap_just_above_the_requirement(generated, robot_name):
    robot, scenes = generated(robot_name, "narrow")
    required = CLEARANCE + MARGIN
    for scene in scenes:
        for c, r in zip(scene.centers, scene.radii, strict=True):
            alone = Scene(centers=[c], radii=[r], clearance=scene.clearance)
            gap = certify(robot, alone, scene.certificate_motion).min_clearance_mm
            assert required <= gap <= required + 2.0, (scene.name, gap)


@pytest.mark.slow
@pytest.mark.parametrize("robot_name", list(ROBOTS))
def test_bent_certifies_through_its_vias_and_blocks_the_direct_motion(generated, robot_name):
    """Each straight leg keeps the clearance + margin; the straight start-to-goal motion does not keep it."""
    robot, scenes = generated(robot_name, "bent")
    for scene in scenes:
        motion = scene.certificate_motion
        for leg in zip(motion[:-1], motion[1:], strict=True):
            cert = certify(robot, scene, np.stack(leg))
            assert cert.collision_free and cert.min_clearance_mm >= CLEARANCE + MARGIN, (scene.name, cert)
        direct = certify(robot, scene, motion[[0, -1]])
        assert direct.min_clearance_mm < scene.clearance and not direct.collision_free, (scene.name, direct)
        assert "via configuration" in scene.description


def test_bent_scenes_are_reproducible_and_take_both_leg_counts(robot):
    a = generate_scenes(robot, "bent", 6, rng=3)
    assert [s.to_dict() for s in a] == [s.to_dict() for s in generate_scenes(robot, "bent", 6, rng=3)]
    assert {len(s.certificate_motion) for s in a} == {3, 4}  # two and three legs
    assert generate_scene(robot, "bent", rng=4, obstacles=1).n_obstacles == 1


def test_a_robot_that_cannot_take_bent_raises():
    data = Robot.default().to_dict()
    data["limits"].update(bend_max=0.05, z_min=0.0, z_max=0.0)
    with pytest.raises(GenerationError, match="could not generate a 'bent' scene with 4 spheres"):
        generate_scene(Robot.from_dict(data), "bent", rng=0)


# ------------------------------------------------------------------ moving
def _timed_body(robot, scene, times, delay=0.0):
    """Backbone (T, P, 3) of the certificate motion at its nominal timing, ``delay`` s late, at ``times``."""
    from tdcr_planner.model.kinematics import configuration_to_uv, uv_to_configuration

    q, at = scene_gen.certificate_timing(robot, scene)
    w = configuration_to_uv(q)
    wt = np.stack([np.interp(np.asarray(times) - delay, at, w[:, i]) for i in range(5)], axis=-1)
    return robot.backbone(uv_to_configuration(wt), 16)


def _movers(scene):
    return [ob for ob in scene.obstacles if ob.motion is not None]


@pytest.fixture(scope="module")
def moving_scenes():
    return generate_scenes(Robot.default(), "moving", 3, rng=21)


def test_moving_scenes_are_reproducible_by_seed(robot, moving_scenes):
    files = [s.to_dict() for s in moving_scenes]
    assert files == [s.to_dict() for s in generate_scenes(robot, "moving", 3, rng=21)]
    assert files != [s.to_dict() for s in generate_scenes(robot, "moving", 3, rng=22)]
    for scene in moving_scenes:
        assert 1 <= len(_movers(scene)) <= 3 and scene.n_obstacles - len(_movers(scene)) == 4
        assert "moving sphere" in scene.description and "nominal timing" in scene.description
    dense = generate_scene(robot, "moving", rng=5, obstacles=8)
    assert dense.n_obstacles - dense.moving.sum() == 8
    # --shapes: each moving sphere's inscribed shape moves as it did.
    shaped = generate_scenes(robot, "moving", 1, rng=21, shapes=True)[0]
    assert "sphere" not in {ob.kind for ob in shaped.obstacles}
    assert [ob.motion and ob.motion.to_dict() for ob in shaped.obstacles] == \
        [ob.motion and ob.motion.to_dict() for ob in moving_scenes[0].obstacles]


def test_moving_spheres_move_straight_at_5_to_30_mm_s_and_stop(moving_scenes):
    from tdcr_planner.world.motion import LinearMotion

    for scene in moving_scenes:
        for ob in _movers(scene):
            assert isinstance(ob.motion, LinearMotion) and ob.kind == "sphere"
            assert 5.0 <= ob.motion.max_speed() <= 30.0
            assert 0.0 <= ob.motion.start_s < ob.motion.stop_s < np.inf


def test_moving_spheres_paths_cross_the_swept_body(robot, moving_scenes):
    """Some point of each path is on the swept backbone: a robot there at that time would be hit."""
    for scene in moving_scenes:
        q, _ = scene_gen.certificate_timing(robot, scene)
        swept = robot.backbone(q, 16).reshape(-1, 3)
        for ob in _movers(scene):
            path = ob.position + ob.motion.offset(np.linspace(ob.motion.start_s, ob.motion.stop_s, 4000))
            nearest = np.linalg.norm(path[:, None] - swept[None], axis=-1).min()
            assert nearest < 0.5 * ob.radius, (scene.name, nearest)


def test_the_certificate_motion_is_clear_at_its_nominal_timing_only(robot, moving_scenes):
    required = CLEARANCE + MARGIN
    body_r = 0.5 * robot.outer_diameter
    for scene in moving_scenes:
        q, times = scene_gen.certificate_timing(robot, scene)
        assert scene_gen.timed_clearance(robot, scene, q, times, target_mm=required) >= required
        # An independent dense check: body and spheres sampled every 5 ms until they have all stopped.
        end = max(ob.motion.stop_s for ob in _movers(scene))
        t = np.arange(0.0, end + 0.005, 0.005)
        body = _timed_body(robot, scene, t)
        for ob in _movers(scene):
            centre = ob.position + ob.motion.offset(t)
            gap = np.linalg.norm(body - centre[:, None], axis=-1).min() - ob.radius - body_r
            assert gap >= required, (scene.name, gap)
            # The same motion, late or early by some delay, runs into the sphere.
            worst = min(np.linalg.norm(_timed_body(robot, scene, t, delay) - centre[:, None], axis=-1).min()
                        for delay in np.arange(-10.0, 40.0, 0.1)) - ob.radius - body_r
            assert worst < 0.0, (scene.name, worst)
        # What plan sees at t = 0 keeps the certificate motion clear too.
        assert certify(robot, scene.at(0.0), scene.certificate_motion).min_clearance_mm >= required


def test_timed_clearance_bounds_a_sphere_that_crosses_the_motion(robot):
    """A sphere through the middle body at the middle time: the timed bound is below 0; an hour later
    (the robot holding at the goal meanwhile), above the clearance; never above the sampled gap."""
    from tdcr_planner.world.motion import LinearMotion
    from tdcr_planner.world.obstacles import Sphere

    q = np.array([[0.3, 0.0, 0.3, 0.0, 10.0], [0.6, 1.5, 0.4, -1.0, 30.0]])
    scene = Scene(certificate_motion=q, clearance=2.0)
    dense, times = scene_gen.certificate_timing(robot, scene)
    m = len(times) // 2
    p = robot.backbone(dense[m], 16)[-5]
    for shift, hits in ((0.0, True), (3600.0, False)):
        crossing = times[m] + shift  # 100 mm/s along x, from 100 mm before p to 100 mm after it
        ball = Sphere(p - [100.0, 0.0, 0.0], radius=3.0,
                      motion=LinearMotion(np.array([100.0, 0.0, 0.0]), crossing - 1.0, crossing + 1.0))
        bound = scene_gen.timed_clearance(robot, Scene(obstacles=[ball], clearance=2.0), dense, times)
        t = np.linspace(0.0, crossing + 2.0, 20000)
        centre = ball.position + ball.motion.offset(t)
        sampled = np.linalg.norm(_timed_body(robot, scene, t) - centre[:, None], axis=-1).min() - 3.0 - 6.0
        assert bound <= sampled + 1e-6
        assert bound < 0.0 if hits else bound >= 2.0, (shift, bound, sampled)


@pytest.mark.slow
def test_the_default_planner_finds_a_certified_plan_in_bent_scenes(robot):
    import tdcr_planner as tp

    for scene in generate_scenes(robot, "bent", 2, rng=11):
        plan = tp.plan(robot, scene, rng=0)
        cert = plan.certify(scene)
        assert cert.collision_free and cert.min_clearance_mm >= scene.clearance, (scene.name, cert)


def test_same_seed_same_scenes_other_seed_other_scenes(robot):
    a = [s.to_dict() for s in generate_scenes(robot, "narrow", 2, rng=5)]
    b = [s.to_dict() for s in generate_scenes(robot, "narrow", 2, rng=5)]
    c = [s.to_dict() for s in generate_scenes(robot, "narrow", 2, rng=6)]
    assert a == b
    assert a[0]["obstacle"] != a[1]["obstacle"]  # one Generator for the set: scene 1 is not scene 0 again
    assert a[0]["obstacle"] != c[0]["obstacle"] and a[0]["start_configuration"] != c[0]["start_configuration"]
    gen = np.random.default_rng(5)
    one = generate_scene(robot, "narrow", rng=gen, name="mine", obstacles=2)
    assert one.name == "mine" and one.n_obstacles == 2 and "no seed" in one.description
    twice = [generate_scene(robot, "narrow", rng=5).to_dict() for _ in range(2)]
    assert twice[0] == twice[1]


def test_obstacle_count_and_clearance_options(robot):
    scene = generate_scene(robot, "sparse", rng=2, obstacles=0, clearance=1.0)
    assert scene.n_obstacles == 0 and scene.clearance == 1.0 and scene.certificate_motion.shape == (2, 5)
    scene = generate_scene(robot, "narrow", rng=2, obstacles=3, clearance=0.5, feasibility_margin_mm=1.0)
    assert scene.n_obstacles == 3
    assert certify(robot, scene, scene.certificate_motion).min_clearance_mm >= 1.5


@pytest.mark.parametrize("call, message", [
    (lambda r: generate_scene(r, "wide"),
     "unknown scene family 'wide' (valid: sparse, dense, narrow, bent, moving)"),
    (lambda r: generate_scene(r, "sparse", obstacles=-1), "obstacles must be an integer >= 0, got -1"),
    (lambda r: generate_scene(r, "sparse", clearance=-1.0), "clearance must be a finite number >= 0 mm"),
    (lambda r: generate_scene(r, "sparse", feasibility_margin_mm=float("nan")),
     "feasibility_margin_mm must be a finite number >= 0 mm, got nan"),
    (lambda r: generate_scenes(r, "sparse", 0), "count must be an integer >= 1, got 0"),
    (lambda r: generate_scene(r, "bent", obstacles=0),
     "obstacles must be >= 1 for the bent family (a sphere blocks the direct motion), got 0"),
])
def test_bad_options_are_refused(robot, call, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        call(robot)


def test_a_robot_that_cannot_take_the_family_raises():
    data = Robot.default().to_dict()
    data["limits"].update(bend_max=0.05, z_min=0.0, z_max=0.0)  # start and goal tips never 41 mm apart
    with pytest.raises(RuntimeError, match="could not generate a 'sparse' scene with 4 spheres") as caught:
        generate_scene(Robot.from_dict(data), "sparse", rng=0)
    assert caught.type is GenerationError  # its own class, so that callers can tell it from a bug


# ------------------------------------------------------------------ file format
GOOD = """format = "tdcr-scene"
version = 1
clearance = 2.0
start_configuration = [0.3, 0.0, 0.3, 0.0, 10.0]
goal = [98.5, 81.2, 232.0]
certificate_motion = [
    [0.3, 0.0, 0.3, 0.0, 10.0],
    [0.5, 1.0, 0.2, -1.0, 20.0],
]
[[obstacle]]
type = "sphere"
center = [70.0, 75.0, 270.0]
radius = 12.0
"""
MOTION = """certificate_motion = [
    [0.3, 0.0, 0.3, 0.0, 10.0],
    [0.5, 1.0, 0.2, -1.0, 20.0],
]"""


def test_certificate_motion_is_read_kept_and_written(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(GOOD)
    scene = Scene.from_toml(path)
    np.testing.assert_array_equal(scene.certificate_motion, [[0.3, 0, 0.3, 0, 10], [0.5, 1, 0.2, -1, 20]])
    assert Scene.from_dict(scene.to_dict()).to_dict() == scene.to_dict()
    old = Scene.from_toml(Path(__file__).parent.parent / "src/tdcr_planner/data/scenes/case1.toml")
    assert old.certificate_motion is None and "certificate_motion" not in old.to_dict()  # version 1 as before


@pytest.mark.parametrize("replacement, message", [
    ("certificate_motion = [[0.3, 0.0, 0.3, 0.0, 10.0]]",
     "certificate_motion must be a list of at least 2 configurations [theta1, phi1, theta2, phi2, z_T], "
     "got 1 row(s)"),
    ("certificate_motion = 3", "certificate_motion must be a list of at least 2 configurations"),
    ("certificate_motion = [[0.3, 0.0, 0.3, 0.0, 10.0], [0.5, 1.0, 0.2, -1.0]]",
     "certificate_motion[1] must be a list of 5 numbers, got [0.5, 1.0, 0.2, -1.0]"),
    ("certificate_motion = [[0.3, 0.0, nan, 0.0, 10.0], [0.5, 1.0, 0.2, -1.0, 20.0]]",
     "certificate_motion[0][2] = nan is not a finite number"),
    ('certificate_motion = [[0.3, 0.0, 0.3, 0.0, "a"], [0.5, 1.0, 0.2, -1.0, 20.0]]',
     "certificate_motion[0] must be a list of 5 numbers"),
])
def test_bad_certificate_motion_names_the_field_and_file(tmp_path, replacement, message):
    path = tmp_path / "s.toml"
    path.write_text(GOOD.replace(MOTION, replacement))
    with pytest.raises(ConfigError, match=re.escape(message)) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value)


def test_bad_certificate_motion_in_the_dataclass_is_refused():
    with pytest.raises(ConfigError, match=re.escape("here: certificate_motion must be at least 2 rows of 5")):
        Scene(certificate_motion=np.zeros((2, 4)), source="here")
    with pytest.raises(ConfigError, match="got shape"):
        Scene(certificate_motion=[[0, 0, 0, 0, np.inf], [0, 0, 0, 0, 0]])


def test_with_endpoints_keeps_the_certificate_only_for_the_same_endpoints():
    scene = Scene.from_dict(tomllib.loads(GOOD))
    assert scene.with_endpoints().certificate_motion is not None
    assert scene.with_endpoints(goal=scene.goal.copy()).certificate_motion is not None
    assert scene.with_endpoints(goal=scene.goal + 1.0).certificate_motion is None
    # A tip start replaces the start configuration: IK picks one, the motion may not start there.
    assert scene.with_endpoints(start=[48.5, 65.0, 292.8]).certificate_motion is None
    assert scene.certificate_motion is not None  # the original is untouched


def test_to_toml_round_trips_any_description(tmp_path):
    scene = Scene(centers=[[1.0, 2.0, 3.0]], radii=[0.1 + 0.2], clearance=1 / 3, goal=[1e-300, -0.0, 7.0],
                  name='quote " and \\ backslash', description="two\nlines\tand a \x01 control")
    path = write_scene_toml(scene, tmp_path / "deep" / "s.toml")
    again = Scene.from_toml(path)
    assert again.to_dict() == scene.to_dict()
    assert again.name == scene.name and again.description == scene.description


# -------------------------------------------------------------------------- CLI
def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_writes_one_file_per_scene_and_a_json_line(capsys, tmp_path, robot):
    out_dir = tmp_path / "new" / "scenes"
    code, out, err = run(capsys, "scenes", "--family", "narrow", "--count", "2", "--seed", "4",
                         "--obstacles", "2", "--out", str(out_dir))
    assert code == 0 and err == f"tdcr-planner: created folder {out_dir}\n" and out.count("\n") == 1
    summary = json.loads(out)
    assert summary["family"] == "narrow" and summary["seed"] == 4 and summary["count"] == 2
    assert summary["created_out"] is True
    assert summary["files"] == [str(out_dir / "narrow-000.toml"), str(out_dir / "narrow-001.toml")]
    expected = generate_scenes(robot, "narrow", 2, rng=4, obstacles=2)
    for file, scene in zip(summary["files"], expected, strict=True):
        assert Scene.from_toml(file).to_dict() == scene.to_dict()


def test_cli_writes_bent_scenes(capsys, tmp_path, robot):
    code, out, _ = run(capsys, "scenes", "--family", "bent", "--count", "2", "--seed", "7",
                       "--out", str(tmp_path / "bent"))
    assert code == 0
    summary = json.loads(out)
    assert summary["family"] == "bent" and len(summary["files"]) == 2
    for file, scene in zip(summary["files"], generate_scenes(robot, "bent", 2, rng=7), strict=True):
        again = Scene.from_toml(file)
        assert again.to_dict() == scene.to_dict() and len(again.certificate_motion) in (3, 4)


def test_cli_writes_moving_scenes_with_their_motion_tables(capsys, tmp_path, robot):
    code, out, _ = run(capsys, "scenes", "--family", "moving", "--count", "1", "--seed", "7", "--quiet",
                       "--out", str(tmp_path / "moving"))
    assert code == 0
    file = json.loads(out)["files"][0]
    again = Scene.from_toml(file)
    assert again.to_dict() == generate_scene(robot, "moving", rng=7).to_dict()
    assert 1 <= again.moving.sum() <= 3 and "motion" in tomllib.loads(Path(file).read_text())["obstacle"][-1]


def test_campaign_spec_generates_bent(robot):
    scenes = parse_scenes(["generated:bent:2:5"], robot)
    assert [s.name for s in scenes] == ["bent-000", "bent-001"]


def test_cli_uses_the_robot_file(capsys, tmp_path):
    robot = other_robot()
    robot_file = tmp_path / "robot.toml"
    robot_file.write_text(robot.to_toml())
    code, out, _ = run(capsys, "scenes", "--family", "narrow", "--count", "1", "--seed", "0",
                       "--obstacles", "2", "--clearance", "1.5", "--robot", str(robot_file),
                       "--out", str(tmp_path / "s"))
    assert code == 0
    scene = Scene.from_toml(json.loads(out)["files"][0])
    assert scene.clearance == 1.5
    assert certify(robot, scene, scene.certificate_motion).min_clearance_mm >= 1.5 + MARGIN


@pytest.mark.parametrize("args, message", [
    (["--family", "wide"], "--family must be one of sparse, dense, narrow, bent, moving, got 'wide'"),
    (["--count", "0"], "argument --count: 0 is out of range"),
    (["--obstacles", "-1"], "argument --obstacles: -1 is out of range"),
    (["--clearance", "-2"], "argument --clearance: -2 is out of range (allowed: [0, 1000] mm)"),
    (["--clearance", "inf"], "argument --clearance: inf is not a finite number"),
    (["--count", "two"], "argument --count: 'two' is not a number"),
    (["--out", "FILE"], "is a file, not a folder"),
])
def test_cli_bad_arguments_exit_2_with_one_line(capsys, tmp_path, args, message):
    a_file = tmp_path / "file.toml"
    a_file.write_text("")
    base = {"--family": "sparse", "--count": "1", "--seed": "0", "--out": str(tmp_path / "out")}
    for key, value in zip(args[::2], args[1::2], strict=True):
        base[key] = str(a_file) if value == "FILE" else value
    code, out, err = run(capsys, "scenes", *[x for kv in base.items() for x in kv])
    assert code == 2 and out == ""
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_cli_exit_3_when_the_robot_cannot_take_the_family(capsys, tmp_path):
    data = Robot.default().to_dict()
    data["limits"].update(bend_max=0.05, z_min=0.0, z_max=0.0)
    robot_file = tmp_path / "stiff.toml"
    robot_file.write_text(Robot.from_dict(data).to_toml())
    code, out, err = run(capsys, "scenes", "--family", "sparse", "--count", "2", "--seed", "0",
                         "--robot", str(robot_file), "--out", str(tmp_path / "out"))
    assert code == 3 and out == "" and err.count("\n") == 1
    assert "could not generate a 'sparse' scene" in err and not (tmp_path / "out").exists()


def _a_bug(*args, **kwargs):
    raise RuntimeError("a bug inside the generator")


def test_a_bug_in_the_generator_is_not_a_family_the_robot_cannot_take(capsys, tmp_path, monkeypatch, robot):
    monkeypatch.setattr(scene_gen, "_generate", _a_bug)
    code, out, err = run(capsys, "scenes", "--family", "sparse", "--count", "1", "--seed", "0",
                         "--out", str(tmp_path / "out"))
    assert code == 1 and out == ""  # the CLI's exit code for a bug, with its traceback
    assert "RuntimeError: a bug inside the generator" in err and "internal error" in err
    with pytest.raises(RuntimeError, match="a bug inside the generator"):  # not a ConfigError
        parse_scenes(["generated:sparse:1"], robot)
