"""The closed loop as an object: stepped by hand, cleaned up on exceptions, links by URL scheme."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.control import CONTROLLERS, Reference
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link.sim import SimLink
from tdcr_planner.pipeline import open_link

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
#: Wall-clock columns: the only ones two runs of the same seed may differ in.
TIMING = ("estimator_ms", "refiner_ms")


@pytest.fixture(scope="module")
def plan():
    return tp.Plan.load(PLAN)


def test_a_closed_loop_stepped_by_hand_logs_what_simulate_logs(plan, tmp_path):
    settings = tp.SimulationSettings(max_cycles=25)
    result = tp.simulate(plan, refiner="mpc", seed=3, log=tmp_path / "simulate.csv", settings=settings)
    period = 1.0 / 25.0
    link = open_link("sim", plan, seed=3, period=period)
    controller = CONTROLLERS["mpc"](plan.robot, plan.scene, period)
    recorder = tp.RunRecorder(tmp_path / "by_hand.csv")
    with tp.ClosedLoop(plan, link, controller, reference=Reference.from_plan(plan, period),
                       settings=tp.LoopSettings(max_cycles=25, settle_s=settings.settle_s),
                       recorder=recorder) as loop:
        first = loop.start()
        np.testing.assert_array_equal(first.encoders, loop.encoders)
        cycles = []
        while not loop.done:
            cycles.append(loop.step())
        by_hand = loop.finish()
    assert [c.index for c in cycles] == list(range(25)) and loop.finish() is by_hand
    a, b = read_run_log(tmp_path / "simulate.csv"), read_run_log(tmp_path / "by_hand.csv")
    # the pre-flight's settling window first (negative cycles, the start held), then the run's cycles
    assert list(a) == list(b) and list(a["cycle"]) == list(range(-12, 25))
    assert set(a["status"][:12]) == {"settle"} and np.all(a["sent_z_T"][:12] == a["z_T"][0])
    for column in a:
        if column not in TIMING:
            np.testing.assert_array_equal(a[column], b[column], err_msg=column)
    logged = [b[f"sent_{n}"][-1] for n in ("q11", "q12", "q21", "q22", "z_T")]
    np.testing.assert_allclose(cycles[-1].sent, logged, rtol=0, atol=5e-7)  # the log keeps 6 decimals
    np.testing.assert_array_equal(result.true_gaps, by_hand.true_gaps)
    assert (result.cycles, result.final_tip_error_mm, result.status_counts) == \
        (by_hand.cycles, by_hand.final_tip_error_mm, by_hand.status_counts)
    assert not by_hand.interrupted and by_hand.summary().result == "safe"


class _Watched(SimLink):
    """A simulated robot that remembers whether it was told to hold and whether the session ended."""

    held = closed = False

    def hold(self) -> None:
        self.held = True

    def close(self) -> None:
        self.closed = True
        super().close()


def test_the_context_manager_holds_closes_the_log_and_says_bye_on_an_exception(plan, tmp_path):
    link = _Watched(plan.robot, rng=0, q_a0=plan.actuations[0])
    recorder = tp.RunRecorder(tmp_path / "run.csv")
    with pytest.raises(RuntimeError, match="^operator abort$"):
        with tp.ClosedLoop(plan, link, CONTROLLERS["none"](plan.robot, plan.scene, link.period),
                           recorder=recorder) as loop:
            loop.start()
            for _ in range(3):
                loop.step()
            raise RuntimeError("operator abort")
    assert link.held and link.closed and len(read_run_log(tmp_path / "run.csv")["cycle"]) == 3
    with pytest.raises(RuntimeError, match="ended with an error"):
        loop.finish()
    with pytest.raises(RuntimeError, match="on a closed ClosedLoop"):
        loop.step()


def test_ctrl_c_between_steps_and_an_early_finish_say_interrupted(plan):
    link = _Watched(plan.robot, rng=0, q_a0=plan.actuations[0])
    with pytest.raises(KeyboardInterrupt):
        with tp.ClosedLoop(plan, link, CONTROLLERS["none"](plan.robot, plan.scene, link.period)) as loop:
            loop.start()
            loop.step()
            raise KeyboardInterrupt
    assert link.held and link.closed
    result = loop.finish()  # the cycles run so far, as an interrupted run
    assert result.cycles == 1 and result.interrupted and not result.safe
    link = _Watched(plan.robot, rng=0, q_a0=plan.actuations[0])
    loop = tp.ClosedLoop(plan, link, CONTROLLERS["none"](plan.robot, plan.scene, link.period))
    loop.start()
    loop.step()
    result = loop.finish()  # before the reference's end: hold, then bye
    assert link.held and link.closed and result.interrupted
    assert result.summary().result == "interrupted" and result.summary().to_dict()["result"] == "interrupted"


def test_an_interrupted_runs_summary_says_interrupted_not_safe(plan, tmp_path, monkeypatch, capsys):
    from tdcr_planner.cli import main

    def stop(k, row):
        if k == 4:
            raise KeyboardInterrupt

    result = tp.simulate(plan, refiner="none", callback=stop)
    assert result.interrupted and result.collided is False and not result.safe
    assert result.summary().result == "interrupted"
    # `run --json` after Ctrl-C: the interruption arrives mid-run, in the loop's cycle.
    real_step = tp.ClosedLoop.step

    def interrupted_step(self):
        if self.cycle == 4:
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(tp.ClosedLoop, "step", interrupted_step)
    code = main(["run", "--plan", str(PLAN), "--refiner", "none", "--log", str(tmp_path / "run.csv"),
                 "--json", "--quiet"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 130 and summary["result"] == "interrupted" and summary["interrupted"]
    assert summary["cycles"] == 4
    main(["run", "--plan", str(PLAN), "--refiner", "none", "--log", str(tmp_path / "run.csv"), "--overwrite",
          "--quiet"])
    assert capsys.readouterr().out.startswith("INTERRUPTED: refiner none, 4 cycles on ")


class _Recorded(SimLink):
    """A user's robot link: the simulated robot behind a URL of its own scheme."""

    urls: list[str] = []
    rest = None  # where the robot stands when the caller does not say (move reads where it is)

    @classmethod
    def open_url(cls, url, robot, *, period, start=None, seed=0, gain=1.0):
        cls.urls.append(url)
        link = cls(robot, rng=seed, q_a0=cls.rest if start is None else start, period=period)
        link.gain = gain
        return link


@pytest.fixture
def user_scheme():
    from tdcr_planner.link import LINKS

    LINKS.add("lab", _Recorded.open_url)
    yield "lab"
    LINKS._entries.pop("lab")  # noqa: SLF001 - the registry has no removal: a test cleans up after itself


def test_a_user_registered_link_scheme_runs_through_simulate(plan, user_scheme):
    assert "lab" in tp.LINKS.names()
    result = tp.simulate(plan, refiner="none", link="lab://bench/2", seed=1,
                         settings=tp.SimulationSettings(max_cycles=4))
    assert result.cycles == 4 and _Recorded.urls[-1] == "lab://bench/2"
    link = open_link("lab://bench/2", plan, gain=2.0)
    assert isinstance(link, _Recorded) and link.gain == 2.0
    with pytest.raises(tp.InputError,
                       match=r"^plant does not apply to link 'lab://bench/2' \(its options: gain\)$"):
        open_link("lab://bench/2", plan, plant="cosserat")
    with pytest.raises(tp.InputError, match=r"^unknown link 'serial' \(valid: sim, udp, lab\)$"):
        tp.simulate(plan, link="serial://dev/tty0")


def test_a_user_registered_link_scheme_runs_through_move(plan, user_scheme, monkeypatch):
    monkeypatch.setattr(_Recorded, "rest", plan.actuations[-1])  # at the plan's goal
    result = tp.move(plan, "lab://bench/1", refiner="none", dry_run=True)
    assert _Recorded.urls[-1] == "lab://bench/1" and not result.moved
    assert result.approach.certificate.collision_free


def test_a_user_registered_link_scheme_runs_through_the_cli(plan, user_scheme, tmp_path, capsys):
    from tdcr_planner.cli import main

    code = main(["run", "--plan", str(PLAN), "--refiner", "none", "--link", "lab://bench/3",
                 "--log", str(tmp_path / "run.csv"), "--json", "--quiet"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and _Recorded.urls[-1] == "lab://bench/3" and summary["result"] == "safe"
    assert sum(read_run_log(tmp_path / "run.csv")["cycle"] >= 0) == summary["cycles"]
    _Recorded.rest = plan.actuations[-1]  # move reads where the robot is: at the plan's goal
    try:
        code = main(["move", "--link", "lab://bench/4", "--to", str(PLAN), "--refiner", "none", "--dry-run",
                     "--json", "--quiet"])
    finally:
        _Recorded.rest = None
    assert code == 0 and _Recorded.urls[-1] == "lab://bench/4"
    assert json.loads(capsys.readouterr().out)["certificate"]["collision_free"]


def test_move_refuses_a_rate_of_zero_naming_it(plan):
    link = SimLink(plan.robot, rng=0, q_a0=plan.actuations[-1])
    for rate in (0, 0.0, -5.0, float("inf")):
        with pytest.raises(tp.InputError, match=r"^rate must be a finite number of Hz > 0, got "):
            tp.move(plan, "udp://127.0.0.1:9", rate=rate)
        with pytest.raises(tp.InputError, match=r"^rate must be a finite number of Hz > 0, got "):
            tp.move(plan, link, rate=rate)


def test_simulate_checks_a_recorder_instance_against_the_log_options(plan, tmp_path):
    with pytest.raises(tp.InputError, match="callback, markers and overwrite apply to the log simulate"):
        tp.simulate(plan, log=tp.RunRecorder(tmp_path / "run.csv"), callback=lambda k, row: None)
    recorder = tp.RunRecorder(tmp_path / "run.csv")
    result = tp.simulate(plan, refiner="none", log=recorder, settings=tp.SimulationSettings(max_cycles=3))
    assert result.log_path == tmp_path / "run.csv" and sum(read_run_log(result.log_path)["cycle"] >= 0) == 3
    assert recorder.estimator_ms and len(recorder.estimator_ms) == 3


def test_the_guides_closed_loop_example_runs(plan, tmp_path, monkeypatch):
    import re
    import textwrap

    page = Path(__file__).parents[1] / "docs" / "guide" / "python.md"
    text = page.read_text()
    start = text.index("is the loop `simulate` runs, to step by hand")
    code = re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace = {"tp": tp, "plan": plan, "robot": plan.robot, "scene": plan.scene}
    exec(compile(textwrap.dedent(code), str(page), "exec"), namespace)
    result = namespace["result"]
    assert result.cycles == namespace["loop"].cycle > 0 and result.summary().result == "safe"
    assert len(read_run_log(tmp_path / "run.csv")["cycle"]) == result.cycles


def test_run_plant_reaches_the_simulated_robot_and_udp_refuses_it(tmp_path, capsys, monkeypatch):
    from tdcr_planner.cli import main
    from tdcr_planner.link import sim

    models = []
    real = sim.SimLink.__init__

    def watched(self, *args, model=None, **kwargs):
        models.append(model)
        real(self, *args, model=model, **kwargs)

    monkeypatch.setattr(sim.SimLink, "__init__", watched)
    code = main(["run", "--plan", str(PLAN), "--plant", "cosserat", "--refiner", "none",
                 "--log", str(tmp_path / "run.csv"), "--json", "--quiet"])
    assert code == 0 and models == ["cosserat"] and json.loads(capsys.readouterr().out)["cycles"] > 0
    code = main(["run", "--plan", str(PLAN), "--plant", "cosserat", "--link", "udp://127.0.0.1:9",
                 "--log", str(tmp_path / "udp.csv"), "--quiet"])
    assert code == 2 and "plant does not apply to link 'udp://127.0.0.1:9'" in capsys.readouterr().err
    assert not (tmp_path / "udp.csv").exists()


def test_in_the_final_hold_the_controller_steers_the_settled_measured_tip_to_the_goal(plan):
    """During the motion the controller steers from the estimated body; from the reference's final
    hold on, from the measured tip filtered over ``goal_filter_s``; the friction robot's true tip
    then ends well within 1 mm of the goal (the estimate's own tip is about 1 mm off it here)."""
    period = 1.0 / 25.0
    link = open_link("sim", plan, seed=0, period=period)
    controller = CONTROLLERS["mpc"](plan.robot, plan.scene, period)
    reference = Reference.from_plan(plan, period)
    seen, steered, jump = [], None, None
    with tp.ClosedLoop(plan, link, controller, reference=reference, settings=tp.LoopSettings()) as loop:
        loop.start()
        while not loop.done:
            progress = loop.progress
            loop.step()
            seen.append((progress, None if controller.settled_tip is None else controller.settled_tip.copy()))
            if progress < reference.motion_cycles:
                steered = controller.tracking_offset[:3].copy()  # the tip steered, less the model's
            elif jump is None:  # the first cycle at the goal
                model = plan.robot.tip_position(plan.robot.to_configuration(loop.encoders))
                jump = float(np.linalg.norm(controller.settled_tip - (model + steered)))
        result = loop.finish()
    motion = reference.motion_cycles
    assert all(tip is None for k, tip in seen if k < motion)
    settled = np.array([tip for k, tip in seen if k >= motion])
    assert len(settled) == reference.cycles - motion
    # the settled tip starts where the controller steered the tip: no step at the goal but the
    # filter's first update (seeded from the estimate's own tip, it stepped 0.4-1.2 mm, seeds 0-5)
    assert jump < 0.2
    # filtered: from cycle to cycle it moves far less than the 0.5 mm measurement noise
    assert np.median(np.linalg.norm(np.diff(settled[5:], axis=0), axis=1)) < 0.15
    assert result.safe and result.final_tip_error_mm < 0.6


def test_goal_filter_s_is_validated():
    with pytest.raises(ValueError, match=r"^goal_filter_s must be a number of seconds in \(0, 60\], got 0$"):
        tp.LoopSettings(goal_filter_s=0)
