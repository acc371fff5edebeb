"""Runs that lose nothing: the log opens after the link, is never silently replaced, logs the command as
sent before it leaves, and SIGTERM/SIGINT/SIGKILL leave a complete log (and a held robot)."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from link_helpers import IdealPlant, IdealSensors, wait_for
from tdcr_planner.cli import main
from tdcr_planner.control import OpenLoop
from tdcr_planner.control.loop import run_closed_loop
from tdcr_planner.io.runlog import ACTUATION_COLUMNS, meta_path, read_run_log
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"


@pytest.fixture(scope="module")
def plan():
    return Plan.load(PLAN)


class RecordingRobot(SimServer):
    """The ideal simulated robot, remembering every target it applied."""

    def __init__(self, plan, **options):
        super().__init__(plan.robot, IdealPlant(plan.actuations[0]), IdealSensors(), rate=25.0, **options)
        self.applied = []

    def _command(self, msg, now):
        super()._command(msg, now)
        self.applied.append(np.array(msg.q_a))


def _sent(log):
    return np.column_stack([log[f"sent_{a}"] for a in ACTUATION_COLUMNS])


def test_a_link_failing_at_start_leaves_the_old_log_alone(tmp_path, capsys):
    old = tmp_path / "old.csv"
    old.write_text("cycle,t\n0,0.0\n1,0.04\n")
    meta_path(old).write_text("{}")
    assert main(["run", "--plan", str(PLAN), "--scene", "case3",
                 "--link", "udp://127.0.0.1:9", "--log", str(old),
                 "--overwrite"]) == 5
    assert "no answer from udp://127.0.0.1:9" in capsys.readouterr().err
    assert old.read_text() == "cycle,t\n0,0.0\n1,0.04\n" and meta_path(old).read_text() == "{}"


def test_an_existing_log_or_an_input_is_never_replaced_silently(tmp_path, capsys):
    log = tmp_path / "run.csv"
    log.write_text("precious\n")
    args = ["run", "--plan", str(PLAN), "--refiner", "none", "--speed", "1", "--tip-speed", "80"]
    assert main([*args, "--log", str(log)]) == 2
    assert capsys.readouterr().err.strip() == (f"tdcr-planner: error: {log} already exists: give another "
                                                "--log, or --overwrite to replace it")
    assert log.read_text() == "precious\n"
    plan_copy = tmp_path / "plan.meta.json"
    plan_copy.write_bytes(PLAN.read_bytes())
    for target in (plan_copy, tmp_path / "plan.csv"):  # the log, or its .meta.json, on the plan
        assert main(["run", "--plan", str(plan_copy), "--log", str(target), "--overwrite"]) == 2
        assert "would overwrite the input file" in capsys.readouterr().err
    assert plan_copy.read_bytes() == PLAN.read_bytes()
    assert main([*args, "--log", str(log), "--overwrite", "--json"]) == 0
    capsys.readouterr()
    assert len(read_run_log(log)["cycle"]) > 10


class Greedy(OpenLoop):
    """Asks for 50 mm more translation than the plan: the link clamps it to the rate limits."""

    def step(self, q_a, points, window):
        res = super().step(q_a, points, window)
        return dataclasses.replace(res, command=res.command + np.array([0, 0, 0, 0, 50.0]))


def test_the_log_has_the_command_as_sent_beside_the_request(plan, tmp_path):
    server = RecordingRobot(plan)
    with server:
        link = UdpLink(plan.robot, *server.address, period=0.04, start=plan.actuations[0])
        run_closed_loop(plan, link, Greedy(plan.robot), log_path=tmp_path / "run.csv", max_cycles=15)
        assert wait_for(lambda: server.state().peer is None)
    log = read_run_log(tmp_path / "run.csv")
    sent, asked = _sent(log), log["cmd_z_T"]
    assert np.all(asked - sent[:, 4] > 40)  # the request, far beyond what may be sent
    step = np.diff(np.vstack([plan.actuations[0], sent]), axis=0)
    assert np.all(np.abs(step) <= plan.robot.actuation_rate_max * 0.04 + 1e-5)  # 6 decimals
    # what the robot applied is exactly what the log says was sent (then the hold: the last again)
    applied = np.array(server.applied)
    np.testing.assert_allclose(applied[:15], sent, atol=1e-6)  # the log keeps 6 decimals
    np.testing.assert_allclose(applied[15:], sent[-1:].repeat(len(applied) - 15, axis=0), atol=1e-6)


def _stopped_run(plan, tmp_path, stop):
    """``run`` over UDP in a child process, stopped by ``stop(proc)`` after 20 applied commands.

    Returns the exit code, stdout, stderr, the targets the robot applied and the log's sent commands.
    """
    server = RecordingRobot(plan)
    log = tmp_path / "run.csv"
    with server:
        argv = ["run", "--plan", str(PLAN), "--use-plan-scene",
                "--link", server.url, "--log", str(log), "--refiner", "none",
                "--hold", "20"]
        proc = subprocess.Popen([sys.executable, "-m", "tdcr_planner.cli", *argv],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            assert wait_for(lambda: len(server.applied) >= 20, timeout=30)
            stop(proc)
            out, err = proc.communicate(timeout=20)
        finally:
            proc.kill()
        assert wait_for(lambda: server.state().peer is None or proc.returncode < 0)  # bye, unless killed
        time.sleep(0.1)  # any datagram still in flight
        applied = np.array(server.applied)
    return proc.returncode, out, err, applied, _sent(read_run_log(log))


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_hold_say_bye_and_print_the_summary(plan, tmp_path, sig, code):
    returncode, out, err, applied, sent = _stopped_run(plan, tmp_path, lambda proc: proc.send_signal(sig))
    assert returncode == code, err
    assert out.startswith("INTERRUPTED: ") and "final tip error" in out  # not safe, not unknown
    np.testing.assert_allclose(applied[:len(sent)], sent, atol=1e-6)  # the log keeps 6 decimals
    np.testing.assert_allclose(applied[-1], sent[-1], atol=1e-6)  # held at the last command sent


@pytest.mark.slow
def test_sigkill_leaves_every_command_that_left_in_the_log(plan, tmp_path):
    returncode, _, _, applied, sent = _stopped_run(plan, tmp_path, lambda proc: proc.kill())
    assert returncode == -signal.SIGKILL
    assert len(sent) >= len(applied)  # written before it left: every applied command has its row
    np.testing.assert_allclose(applied, sent[:len(applied)], atol=1e-6)  # the log keeps 6 decimals
