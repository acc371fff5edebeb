"""The UDP workflow: sim-server's true-clearance report, `move` to a plan's start, then `run`, one server."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from helpers import error_line
from link_helpers import IdealPlant, IdealSensors, wait_for
from tdcr_planner import Robot, Scene
from tdcr_planner.cli import main
from tdcr_planner.link import udp
from tdcr_planner.link.server import REPORT_FORMAT, ServerReport, SessionReport, SimServer
from tdcr_planner.planning.plan import Plan
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import Sensors
from test_udp import _start_sim_server

ROBOT = Robot.default()
PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
FAST = ["--speed", "0.5", "--tip-speed", "80", "--hold", "0.2"]  # short real-time runs, kept to what
# a loaded machine still tracks (at full speed a late tick puts the encoders 2 mm behind: a fault)
Q_FROM = ROBOT.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))
Q_TO = ROBOT.to_actuation(np.array([0.9, 2.0, 0.8, 1.0, 20.0]))


#: These tests are about the workflow, not the link's timing (test_udp's): both ends tolerate the
#: stalls of a loaded 2-core machine running the suite two workers wide (a 0.4 s one failed a run).
WATCHDOG_S = 2.0


@pytest.fixture(autouse=True)
def _tolerant_client(monkeypatch):
    monkeypatch.setattr(udp, "MAX_MISSING_PERIODS", 50)


def _friction_server(q_a0, scene, seed=0):
    plant_rng, sensor_rng = np.random.default_rng(seed).spawn(2)
    plant = FrictionPlant(ROBOT, rng=plant_rng, q_a0=q_a0)
    return SimServer(ROBOT, plant, Sensors(rng=sensor_rng), scene=scene, watchdog_s=WATCHDOG_S)


def _ideal_server(q_a0, scene=None):
    plant = IdealPlant(q_a0)
    return SimServer(ROBOT, plant, IdealSensors(), rate=50.0, scene=scene, watchdog_s=WATCHDOG_S), plant


def _vector(q):
    return ",".join(f"{v:.6f}" for v in q)


@pytest.mark.slow
def test_sim_server_reports_the_true_clearance_of_a_udp_run(tmp_path, capfd):
    report = tmp_path / "reports" / "server.json"  # a missing folder: created, as every output's
    proc, url = _start_sim_server("--scene", "case3", "--seed", "2", "--report", str(report),
                                  "--watchdog-s", str(WATCHDOG_S))
    try:
        code = main(["run", "--plan", str(PLAN), "--use-plan-scene",
                     "--link", url, "--log", str(tmp_path / "run.csv"), *FAST])
        out, err = capfd.readouterr()
        assert wait_for(report.exists, timeout=5.0)  # written at the session's end (bye)
        proc.send_signal(signal.SIGINT)
        server_out, server_err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert code == 0, out + err
    # No ground truth travels over the protocol: the run says so instead of printing nan.
    assert "  true clearance: unknown (real robot); estimated " in out and "nan" not in out
    assert out.startswith("UNKNOWN: refiner mpc, ")
    assert f"tdcr-planner: created folder {report.parent}" in server_err
    data = json.loads(report.read_text())
    assert data["format"] == REPORT_FORMAT and data["version"] == 1
    assert data["scene"] == "case3" and data["obstacles"] == 5 and data["clearance_mm"] == 2.0
    (session,) = data["sessions"]
    assert session["ended"] == "bye" and session["session"] == 1
    cycles = int(out.split(" cycles")[0].rsplit(" ", 1)[1])
    held = 12  # the pre-flight's 0.5 s at the start, at 25 Hz
    assert session["commands_applied"] == data["commands_applied"] == held + cycles
    assert 0 < session["cycles"] <= data["cycles"] == data["cycles_measured"]
    per_obstacle = data["min_true_clearance_per_obstacle_mm"]
    assert len(per_obstacle) == 5 and data["min_true_clearance_mm"] == min(per_obstacle)
    # The whole serve holds the session (and the robot holding before and after it).
    assert 0 < data["min_true_clearance_mm"] <= session["min_true_clearance_mm"]
    assert data["intruded_obstacles"] == [] and data["intrusion_cycles_per_obstacle"] == [0] * 5
    assert data["dropped"] == 0 and data["drops"] == {}
    assert "session 1 (127.0.0.1:" in server_out and "ended (bye): " in server_out
    assert "obstacles intruded: none of 5; below the 2 mm clearance: none" in server_out
    assert f"over the whole serve, {data['cycles']} cycles, {held + cycles} commands applied" in server_out


def test_the_server_record_is_the_loops_gap_record():
    """One tick of the server measures the body as the closed loop does (tdcr_planner.sim.truth)."""
    from tdcr_planner.sim.truth import true_gaps
    from tdcr_planner.world.scene import load_scene

    scene = load_scene("case3")
    server = _friction_server(Q_FROM, scene)
    try:
        server._tick(0.0)  # one simulation step, no network
        body = server.truth().backbone
        report = server.report()
    finally:
        server.stop()
    gaps = true_gaps(scene, ROBOT, body)
    np.testing.assert_allclose(report["min_true_clearance_per_obstacle_mm"], gaps)
    assert report["cycles_measured"] == report["cycles"] == 1 and report["sessions"] == []
    assert set(report) == ServerReport.__required_keys__  # the typed dict names every field


def test_a_session_entry_has_the_fields_its_typed_dict_names():
    ended = []
    server = SimServer(ROBOT, IdealPlant(np.zeros(5)), IdealSensors(), on_session_end=ended.append)
    with server:
        link = udp.link_from_url(server.url, ROBOT, 0.04)
        link.open()
        link.close()
        assert wait_for(lambda: len(ended) == 1)
    assert set(ended[0]) == SessionReport.__required_keys__ and ended[0]["ended"] == "bye"


@pytest.mark.slow
def test_move_brings_the_robot_to_the_plan_start_and_a_run_follows_on_the_same_server(tmp_path, capsys):
    plan = Plan.load(PLAN)
    server = _friction_server(np.zeros(5), plan.scene, seed=3)  # straight: not where the plan starts
    with server:
        assert main(["move", "--link", server.url, "--to", str(PLAN), "--use-plan-scene"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"MOVED to the start of {PLAN}: the motion from q_A [")
        assert " mm, straight (" in out
        assert " s, the hold at the target included), is certified collision-free in case3: clearance" in out
        assert "run in closed loop (mpc refiner on the estimated shape)" in out
        assert "; estimated clearance >= " in out and "the robot holds there" in out
        # Three sessions: where the robot is, the closed-loop run, the settling onto the start (none
        # when the run ended within the start tolerance).
        assert wait_for(lambda: [e["ended"] for e in server.report()["sessions"]] == ["bye"] * 3)
        assert wait_for(lambda: server.report()["sessions"][-1]["ended"] == "bye")
        assert np.max(np.abs(server.state().setpoint - plan.actuations[0])) <= udp.START_TOLERANCE_MM
        # The same server, no restart: the run finds the robot at its start.
        code = main(["run", "--plan", str(PLAN), "--use-plan-scene",
                     "--link", server.url, "--log", str(tmp_path / "run.csv"),
                     "--json", *FAST])
        summary = json.loads(capsys.readouterr().out)
        assert wait_for(lambda: [e["ended"] for e in server.report()["sessions"]] == ["bye"] * 4)
        report = server.report()
        # Back from the goal: the straight way crosses an obstacle, the plan's own way back does not.
        assert main(["move", "--link", server.url, "--to", str(PLAN), "--use-plan-scene", "--max-speed", "20",
                     "--refiner", "none"]) == 0
        out = capsys.readouterr().out
        assert " mm, back along the plan from its configuration " in out and "streamed open loop" in out
        assert "the robot holds there" in out
        assert wait_for(lambda: server.report()["sessions"][-1]["ended"] == "bye")
        # Within the start tolerance, as move promises (exact only when every streamed command arrives
        # in its period, which a loaded 2-core machine does not guarantee: seen once under make test).
        assert np.max(np.abs(server.state().setpoint - plan.actuations[0])) <= udp.START_TOLERANCE_MM
    assert code == 0 and summary["result"] == "unknown"
    assert summary["min_true_clearance_mm"] is None  # JSON null, not NaN, without ground truth
    run_session = report["sessions"][3]
    assert run_session["commands_applied"] == 12 + summary["cycles"]  # after the pre-flight's 0.5 s
    assert report["intruded_obstacles"] == [] and report["min_true_clearance_mm"] > 0


def _blocked_scene(tmp_path):
    """A sphere on the tip's path halfway along the straight actuation motion Q_FROM -> Q_TO."""
    halfway = ROBOT.tip_position(ROBOT.to_configuration(0.5 * (Q_FROM + Q_TO)))
    path = tmp_path / "blocked.toml"
    path.write_text(Scene(centers=[halfway], radii=[4.0], clearance=2.0, name="blocked").to_toml())
    return path


def test_move_refuses_a_colliding_approach_and_the_robot_does_not_move(tmp_path, capsys):
    scene = _blocked_scene(tmp_path)
    server, plant = _ideal_server(Q_FROM)
    with server:
        code = main(["move", "--link", server.url, "--to", _vector(Q_TO), "--scene", str(scene)])
        assert wait_for(lambda: server.counters()["byes"] == 1)  # the session was ended
        counters = server.counters()
    hashed, err = capsys.readouterr().err.split("\n", 1)  # the scene, then the error
    assert hashed.startswith("tdcr-planner: scene ") and " SHA-256 " in hashed
    assert code == 3
    assert err.startswith(f"tdcr-planner: error: move to q_A {np.round(Q_TO, 3).tolist()} mm refused: the "
                          "motion from the robot's configuration to the target is not certified "
                          "collision-free in blocked (certified clearance -")
    assert err.rstrip().endswith("required 2 mm); nothing moved")
    assert counters["commands"] == 0 and counters["hellos"] == 1
    np.testing.assert_array_equal(plant.q_a, Q_FROM)


def test_move_within_the_tolerance_of_its_target_stays_where_the_model_is_not_clear(tmp_path, capsys):
    # The model's tip is inside the sphere where the robot stands (a real body strays from it, a
    # refiner may have held it there): a target within the start tolerance is reached already.
    tip = ROBOT.tip_position(ROBOT.to_configuration(Q_FROM))
    scene = tmp_path / "inside.toml"
    scene.write_text(Scene(centers=[tip], radii=[3.0], clearance=2.0, name="inside").to_toml())
    to = Q_FROM + np.array([0.0, 0.0, 0.0, 0.0, 0.3])
    server, plant = _ideal_server(Q_FROM)
    with server:
        code = main(["move", "--link", server.url, "--to", _vector(to), "--scene", str(scene)])
        assert wait_for(lambda: server.counters()["byes"] == 1)
        commands = server.counters()["commands"]
    out = capsys.readouterr().out
    assert code == 0 and commands == 0
    assert out.startswith(f"ALREADY THERE: the robot is at q_A {np.round(to, 3).tolist()} mm (within 0.300 "
                          "mm); the motion onto it is not certified collision-free for the robot model "
                          "(clearance >= -")
    assert out.rstrip().endswith("so nothing moved")


def test_move_dry_run_certifies_and_sends_nothing(tmp_path, capsys):
    server, plant = _ideal_server(Q_FROM)
    with server:
        argv = ["move", "--link", server.url, "--to", _vector(Q_TO), "--scene", "case1", "--dry-run"]
        assert main([*argv, "--refiner", "none"]) == 0
        out = capsys.readouterr().out
        assert main([*argv, "--json", "--max-speed", "5"]) == 0
        data = json.loads(capsys.readouterr().out)
        assert wait_for(lambda: server.counters()["byes"] == 2)
        commands = server.counters()["commands"]
    assert out.startswith("DRY RUN, nothing moved: the motion from q_A "
                          f"{np.round(Q_FROM, 3).tolist()} to {np.round(Q_TO, 3).tolist()} mm, straight (")
    assert "is certified collision-free in case1: clearance >= " in out
    assert commands == 0 and np.array_equal(plant.q_a, Q_FROM)
    assert data["dry_run"] is True and data["moved"] is False
    assert data["certificate"]["collision_free"] is True
    # Timed as `run` times a plan, every actuation at most 5 mm/s and the target held 1 s: no
    # quicker than the largest actuation change at 5 mm/s.
    assert data["duration_s"] >= np.max(np.abs(Q_TO - Q_FROM)) / 5.0 + 1.0 - 0.04
    np.testing.assert_allclose(data["waypoints"], [Q_FROM, Q_TO], atol=1e-6)  # --to has 6 decimals
    assert data["route"] == "straight" and data["refiner"] == "mpc" and data["run"] is None


def test_move_to_an_actuation_streams_a_rate_limited_straight_motion():
    import tdcr_planner as tp

    server, plant = _ideal_server(Q_FROM)
    with server:
        result = tp.move(Q_TO, server.url, scene=tp.load_scene("case1"), rate=50.0, max_speed=10.0,
                         refiner="none")
    assert result.moved and result.final_error_mm <= 0.5 and result.refiner == "none" and result.run is None
    steps = np.array(plant.steps)
    # move ends once the encoders are within its 0.5 mm tolerance of the target after its last
    # set point left; on a loaded machine the bye can reach the robot before that set point's tick
    np.testing.assert_allclose(steps[-1], Q_TO, atol=0.5)
    # Straight from where it was: every set point the robot took on the segment; the commands one
    # period apart, none beyond 10 mm/s.
    frac = (steps - Q_FROM) @ (Q_TO - Q_FROM) / np.dot(Q_TO - Q_FROM, Q_TO - Q_FROM)
    np.testing.assert_allclose(steps, Q_FROM + frac[:, None] * (Q_TO - Q_FROM), atol=1e-9)
    commands = result.approach.actuations
    assert result.approach.period == 0.02 and np.max(np.abs(np.diff(commands, axis=0))) <= 10.0 / 50.0 + 1e-9
    assert result.approach.duration_s == pytest.approx(np.max(np.abs(Q_TO - Q_FROM)) / 10.0, abs=0.02)


@pytest.mark.parametrize(("argv", "message"), [
    (["--to", "1,2,3"], "--to must be 5 comma-separated finite numbers, got '1,2,3'"),
    (["--to", "0,0,0,0,10"],
     "--to an actuation needs --scene: the motion is certified against its obstacles"),
    (["--to", str(PLAN), "--robot", "r.toml"],
     "--robot applies to --to an actuation; a plan carries its robot"),
    (["--to", str(PLAN), "--max-speed", "0"],
     "tdcr-planner move: error: argument --max-speed: 0 is out of range (allowed: (0, 10000] mm/s)"),
    (["--to", "missing.json"], "missing.json: file not found"),
    (["--to", str(PLAN), "--refiner", "pid"], "unknown --refiner 'pid' (valid: mpc, nsp, none)"),
    (["--to", str(PLAN), "--refiner", "none", "--shape-model", "model.toml"],
     "--shape-model applies to a closed-loop move, not --refiner none"),
])
def test_move_input_errors(argv, message, capsys):
    assert main(["move", "--link", "udp://127.0.0.1:9", *argv]) == 2
    assert capsys.readouterr().err.strip() == error_line(message)


def test_move_link_is_looked_up_by_scheme(capsys):
    assert main(["move", "--link", "serial://dev/tty0", "--to", str(PLAN)]) == 2
    assert "unknown link 'serial' (valid: sim, udp)" in capsys.readouterr().err
