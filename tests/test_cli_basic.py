"""The fk, ik and demo commands, and how the CLI reports bad arguments."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import QUICK_PLAN, run_cli
from tdcr_planner.cli import main
from tdcr_planner.io.files import to_jsonable
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.planning.plan import Plan


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_fk_json(capsys):
    code, out, _ = run(capsys, "fk", "--q", "1.5707963267948966,0,0,0,0")
    data = json.loads(out)
    assert code == 0 and data["within_limits"] is True
    assert np.allclose(data["tip_position_mm"], [150 / np.pi + 90, 0, 140 + 150 / np.pi])


def test_ik_json_round_trip(capsys, robot):
    q = np.array([0.6, 0.9, 0.3, -0.4, 20.0])
    tip, mid = robot.tip_position(q), robot.mid_position(q)
    code, out, _ = run(capsys, "ik", "--tip", ",".join(map(str, tip)), "--mid", ",".join(map(str, mid)))
    data = json.loads(out)
    assert code == 0 and data["success"] and data["tip_residual_mm"] < 1e-6
    assert np.allclose(data["q"], q, atol=1e-8)


def test_ik_unreachable_exits_3_with_json(capsys):
    code, out, _ = run(capsys, "ik", "--tip", "1000,0,0")
    assert code == 3 and json.loads(out)["success"] is False


@pytest.mark.parametrize("argv, message", [
    (["fk", "--q", "1,2"], "--q must be 5 comma-separated finite numbers, got '1,2'"),
    (["fk", "--q", "a,b,c,d,e"], "--q must be 5 comma-separated numbers, got 'a,b,c,d,e'"),
    (["ik", "--tip", "1,2,nan"], "--tip must be 3 comma-separated finite numbers, got '1,2,nan'"),
    (["fk"], "the following arguments are required: --q"),
    (["fly"], "invalid choice: 'fly'"),
    (["fk", "--q", "0,0,0,0,0", "--robot", "/no/such/robot.toml"], "/no/such/robot.toml: file not found"),
])
def test_bad_arguments_give_one_line_and_exit_2(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("argv, line", [
    (["view", "run.csv"], "tdcr-planner view: error: the following arguments are required: --out\n"),
    (["fk", "--q"], "tdcr-planner fk: error: argument --q: expected one argument\n"),
    (["fk", "--q", "1,2"], "tdcr-planner: error: --q must be 5 comma-separated finite numbers, got '1,2'\n"),
])
def test_an_error_names_its_command_once(capsys, argv, line):
    """A sub-command's bad arguments read as argparse's own ``PROG: error: ...``, the prefix once."""
    code, _, err = run(capsys, *argv)
    assert code == 2 and err == line


def test_console_script_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "tdcr_planner.cli", "fk", "--q", "0,0,0,0,0"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and json.loads(proc.stdout)["tip_position_mm"] == [0, 0, 305]


EXAMPLES = Path(__file__).parent.parent / "examples"


def test_an_output_that_cannot_be_written_is_one_line_not_a_traceback(capsys, tmp_path):
    code, out, err = run(capsys, "estimate", "--log", str(EXAMPLES / "recorded_run.csv"), "--out",
                         str(tmp_path))
    assert code == 2
    assert err.strip() == f"tdcr-planner: error: {tmp_path}: is a folder; give a file name to write"


def test_malformed_plan_and_run_metadata_are_refused_by_field(capsys, tmp_path, robot):
    from tdcr_planner.planning.plan import Plan
    from tdcr_planner.world.scene import load_scene

    scene = load_scene("case1")
    q0, goal = endpoints(robot, scene)
    q = np.linspace(q0, robot.inverse(goal).q, 5)
    good = Plan.build("linear", 0, robot, scene, q[[0, -1]], q, fitness=0, time_s=0, evaluations=0)
    data = json.loads(json.dumps(to_jsonable(good.to_dict())))
    data["robot"] = 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    code, _, err = run(capsys, "view", str(bad), "--out", str(tmp_path / "v.html"))
    assert code == 2 and f"{bad} robot: must be a table / JSON object, got int" in err
    log = tmp_path / "run.csv"
    log.write_text("t,q11,q12,q21,q22,z_T\n0,0,0,0,0,0\n")
    (tmp_path / "run.meta.json").write_text(json.dumps({"format": "tdcr-run", "version": 1}))
    code, _, err = run(capsys, "view", str(log), "--out", str(tmp_path / "v.html"))
    assert code == 2 and "run.meta.json: missing field 'robot'" in err


def test_vectors_with_a_negative_first_value_are_values_not_options(tmp_path, capsys):
    """argparse took "-48.5,65,292.8" for an unknown option: `ik --tip -48.5,...` failed with
    'expected one argument'. A negative x is an ordinary tip position."""
    code, out, err = run_cli(capsys, "ik", "--tip", "-48.5,65,292.8")
    assert code == 0, err
    assert np.allclose(json.loads(out)["tip_position_mm"], [-48.5, 65, 292.8], atol=1e-6)
    code, out, err = run_cli(capsys, "fk", "--q", "-0.3,0,0.3,0,10")
    assert code == 0, err
    assert json.loads(out)["within_limits"] is False
    code, out, err = run_cli(capsys, "plan", "--scene", "case1", "--start", "-10,20,290",
                          "--goal", "-5.5,-60,280", *QUICK_PLAN, "--out", tmp_path / "neg.json")
    assert code in (0, 3), err
    assert np.allclose(Plan.load(tmp_path / "neg.json").scene.goal, [-5.5, -60, 280])


def test_two_point_ik_of_rounded_measured_points_succeeds_within_its_tolerance(capsys, robot):
    """A tip and a mid printed to 0.01 mm are not exactly consistent (six equations, five unknowns):
    the least-squares solution is within micrometres, which the default 0.1 mm tolerance accepts."""
    q = np.array([0.6, 0.9, 0.3, -0.4, 20.0])
    tip = ",".join(f"{v:.2f}" for v in robot.tip_position(q))
    mid = ",".join(f"{v:.2f}" for v in robot.mid_position(q))
    code, out, _ = run(capsys, "ik", "--tip", tip, "--mid", mid)
    data = json.loads(out)
    assert code == 0 and data["success"] and data["tol_mm"] == 0.1
    assert 0 < data["tip_residual_mm"] < 0.01 and 0 < data["mid_residual_mm"] < 0.01
    assert np.allclose(data["q"], q, atol=1e-3)
    # The residual is the same whatever the tolerance; beyond it the answer is "unreachable", exit 3.
    code, out, _ = run(capsys, "ik", "--tip", tip, "--mid", mid, "--tol-mm", "1e-6")
    strict = json.loads(out)
    assert code == 3 and not strict["success"] and strict["tip_residual_mm"] == data["tip_residual_mm"]
    code, _, err = run(capsys, "ik", "--tip", tip, "--tol-mm", "0")
    assert code == 2 and "argument --tol-mm: 0 is out of range (allowed: (0, 1000] mm)" in err
