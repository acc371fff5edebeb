"""The public Python API end to end: plan -> simulate -> summary, typed results, the README's example."""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import tdcr_planner as tp
from tdcr_planner.control import OpenLoop
from tdcr_planner.pipeline import UncertifiedMotionWarning
from tdcr_planner.planning.plan import Verdict

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"

#: The JSON fields of a plan's metrics and of `run --json`: file-format contracts.
METRIC_FIELDS = ["fitness", "tip_path_length_mm", "curvature_std", "min_clearance_mm", "collision_free",
                 "goal_error_mm", "time_s", "evaluations", "kappa"]
SUMMARY_FIELDS = ["controller", "cycles", "result", "intruded_obstacles", "margin_violated_obstacles",
                  "min_true_clearance_mm", "min_est_clearance_mm", "min_est_clearance_lower_mm",
                  "final_tip_error_mm", "compute_ms_mean",
                  "compute_ms_p99", "estimator_ms_mean", "refiner_ms_mean", "status_counts",
                  "missing_feedback", "missed_deadlines", "achieved_rate_hz", "interrupted", "log",
                  "plan_certified_clearance_mm", "reference_certified_clearance_mm"]


def test_every_public_name_resolves_at_the_package_top():
    for name in tp.__all__:
        assert getattr(tp, name) is not None, name
    from tdcr_planner import pipeline
    from tdcr_planner.planning import planner

    assert tp.plan is planner.plan and tp.simulate is pipeline.simulate
    assert "code" in tp.METHODS and "mpc" in tp.CONTROLLERS and set(tp.PRESETS) == {"paper", "default"}
    with pytest.raises(AttributeError, match="no attribute 'simulator'"):
        tp.simulator  # noqa: B018 - the attribute access is the test


def test_the_calibration_and_campaign_names_are_their_modules_objects():
    from tdcr_planner.campaign import runner
    from tdcr_planner.estimation import calibrated_model

    assert tp.CalibratedEstimator is calibrated_model.CalibratedEstimator
    assert tp.ShapeModel is calibrated_model.ShapeModel
    assert tp.load_shape_model is calibrated_model.load_shape_model
    assert tp.run_campaign is runner.run_campaign
    assert {"CalibratedEstimator", "ShapeModel", "load_shape_model", "run_campaign"} <= set(tp.__all__)


def test_importing_the_package_stays_light():
    # The names are imported on first use: `import tdcr_planner` must not pull in Dask (nor the
    # campaign and calibration modules), even once run_campaign is looked up.
    code = ("import sys, tdcr_planner as tp; heavy = lambda: sorted(m for m in sys.modules if m == 'dask' "
            "or m.startswith(('dask.', 'tdcr_planner.campaign', "
            "'tdcr_planner.estimation.calibrated_model'))); "
            "before = heavy(); tp.run_campaign; print(before, 'dask' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[] False"


@pytest.fixture(scope="module")
def case1_plan():
    return tp.plan(tp.load_robot(), tp.load_scene("case1"), method="code", rng=0)


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", ["case1", "case2", "case3"])
def test_plan_simulate_summary_on_the_builtin_scenes(scene_name, tmp_path):
    robot, scene = tp.load_robot(), tp.load_scene(scene_name)
    plan = tp.plan(robot, scene, method="code", rng=0)
    assert plan.ok and plan.failure_reason is None
    assert isinstance(plan.metrics, tp.PlanMetrics) and plan.metrics.collision_free
    run = tp.simulate(plan, refiner="mpc", seed=0, log=tmp_path / "run.csv")
    summary = run.summary()
    assert isinstance(run, tp.RunResult) and isinstance(summary, tp.RunSummary)
    assert summary.result == "safe" and run.safe and summary.intruded_obstacles == ()
    assert summary.plan_certified_clearance_mm == pytest.approx(plan.metrics.min_clearance_mm, abs=1e-9)
    assert list(summary.to_dict()) == SUMMARY_FIELDS
    assert summary.cycles == run.cycles > 0 and (tmp_path / "run.meta.json").exists()


def test_typed_metrics_round_trip_their_json_unchanged(case1_plan, tmp_path):
    m = case1_plan.metrics
    assert list(m.to_dict()) == METRIC_FIELDS and list(m) == METRIC_FIELDS
    assert m["tip_path_length_mm"] == m.tip_path_length_mm and dict(m) == m.to_dict()
    path = case1_plan.save(tmp_path / "plan.json")
    written = json.loads(path.read_text())["metrics"]
    assert list(written) == METRIC_FIELDS
    back = tp.Plan.load(path)
    assert back.metrics == m and back.ok == case1_plan.ok
    # A file written before typed metrics, with a field of its own: every field reads back as written.
    raw = json.loads((DATA / "case3_plan_seed1.json").read_text())["metrics"]
    raw_with_extra = dict(raw, lab_note="kept")
    typed = tp.PlanMetrics.from_dict(raw_with_extra)
    assert typed.to_dict() == raw_with_extra and typed.extra == {"lab_note": "kept"}
    with pytest.raises(tp.ConfigError, match="metrics is missing 'time_s'"):
        tp.PlanMetrics.from_dict({k: v for k, v in raw.items() if k != "time_s"})
    with pytest.raises(tp.ConfigError, match="metrics.evaluations must be an integer"):
        tp.PlanMetrics.from_dict(dict(raw, evaluations=1.5))
    with pytest.raises(dataclass_frozen_error()):
        m.min_clearance_mm = 99.0  # frozen: a plan's verdict cannot be edited in place


def dataclass_frozen_error() -> type[Exception]:
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_plan_ok_has_one_meaning_with_its_reason(case1_plan):
    import dataclasses

    assert case1_plan.ok
    missed = dataclasses.replace(case1_plan, metrics=dataclasses.replace(case1_plan.metrics,
                                                                         goal_error_mm=3.0))
    assert not missed.ok and missed.failure_reason.startswith("goal not reached (3.00 mm")
    rejected = dataclasses.replace(case1_plan, verdict=Verdict(False, "no exact solution"))
    assert not rejected.ok and rejected.failure_reason == "no exact solution"
    uncertified = dataclasses.replace(case1_plan, certificate=None)
    assert not uncertified.ok and uncertified.failure_reason.startswith("not certified")


def test_a_safety_refusal_is_no_value_error():
    assert not issubclass(tp.NotCertifiedError, ValueError)
    assert issubclass(tp.NotCertifiedError, tp.SafetyError) and issubclass(tp.SafetyError, RuntimeError)
    assert "SafetyError" in tp.__all__ and "GenerationError" in tp.__all__
    assert not issubclass(tp.GenerationError, ValueError)


def test_simulate_refuses_an_uncertified_motion_before_moving_and_warns_when_forced(case1_plan, tmp_path):
    robot = case1_plan.robot
    # The plan's own motion, run among an obstacle placed on its tip path halfway.
    mid_tip = case1_plan.tip_path[len(case1_plan.tip_path) // 2]
    blocked = tp.Scene(centers=[mid_tip], radii=[4.0], clearance=2.0, name="blocked")
    log = tmp_path / "run.csv"
    with pytest.raises(tp.NotCertifiedError, match="the plan is not certified collision-free in blocked") \
            as info:
        tp.simulate(case1_plan, blocked, log=log)
    assert not info.value.certificate.collision_free and not log.exists()
    with pytest.raises(tp.SafetyError):
        try:  # a user's bad-value handler must not swallow the refusal
            tp.simulate(case1_plan, blocked, log=log)
        except ValueError:
            pytest.fail("except ValueError caught a safety refusal")
    with pytest.warns(UncertifiedMotionWarning, match="not certified collision-free"):
        run = tp.simulate(case1_plan, blocked, refiner=OpenLoop(robot), force=True,
                          settings=tp.SimulationSettings(max_cycles=3))
    assert run.cycles == 3 and run.plan_certificate is not None and not run.plan_certificate.collision_free


def test_simulate_checks_its_arguments(case1_plan):
    with pytest.raises(tp.InputError, match="unknown refiner 'pid'"):
        tp.simulate(case1_plan, refiner="pid")
    with pytest.raises(tp.InputError, match="rate must be a finite number of Hz > 0"):
        tp.simulate(case1_plan, rate=0.0)
    with pytest.raises(tp.InputError, match="unknown link 'serial'"):
        tp.simulate(case1_plan, link="serial")
    from tdcr_planner.link.sim import SimLink

    link = SimLink(case1_plan.robot, period=0.04, q_a0=case1_plan.actuations[0])
    with pytest.raises(tp.InputError, match="rate 100 Hz differs from the link's period 0.04 s"):
        tp.simulate(case1_plan, link=link, rate=100.0)
    with pytest.raises(tp.InputError, match="refiner_options apply to a named refiner"):
        tp.simulate(case1_plan, refiner=OpenLoop(case1_plan.robot),
                    settings=tp.SimulationSettings(refiner_options={"k_obs": 1.0}))


def test_simulate_takes_ten_parameters_a_settings_object_and_its_two_named_contracts():
    params = list(inspect.signature(tp.simulate).parameters)
    assert params[:2] == ["plan", "scene"] and "live" not in params  # the live view is settings.live
    rest = [p for p in params if p not in ("settings", "mcap", "tracker")]  # mcap: issue 30; tracker
    assert len(rest) <= 10, rest
    assert tp.SimulationSettings().live is None


def test_simulate_at_another_rate_times_the_loop_at_it(case1_plan):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a certified plan runs without a warning
        run = tp.simulate(case1_plan, refiner="none", rate=50.0, settings=tp.SimulationSettings(max_cycles=5))
    assert run.cycles == 5 and run.achieved_rate_hz == pytest.approx(50.0)


def _readme_python_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.slow
def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = _readme_python_example()
    assert "tp.simulate(" in code and "tp.view(" in code and len(code.strip().splitlines()) <= 10
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "plan.json").exists() and (tmp_path / "run.csv").exists()
    assert "plotly" in (tmp_path / "run.html").read_text()[:5000].lower()


@pytest.mark.slow
def test_examples_pipeline_runs(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "pipeline.py"), str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "plan ok: True" in out.stdout and "run safe" in out.stdout
    assert {p.name for p in tmp_path.iterdir()} >= {"plan.json", "run.csv", "run.meta.json", "run.html"}
    assert tp.Plan.load(tmp_path / "plan.json").ok


def test_a_run_log_keeps_the_loop_settings_it_ran_with(case1_plan, tmp_path):
    # what a log's reader needs to judge it (the confidence, the pre-flight's allowance, simulate's
    # timing and simulated tracker), beside the robot and scene; a replanner's callable by its repr
    def planner(request, settings):
        raise AssertionError("not a moving world: never asked")

    settings = tp.SimulationSettings(max_cycles=2, confidence=0.95, settled_sigma_mm=0.2,
                                     replan=tp.ReplanSettings(planner=planner))
    tp.simulate(case1_plan, seed=0, log=tmp_path / "run.csv", settings=settings)
    meta = json.loads((tmp_path / "run.meta.json").read_text())
    loop = meta["loop_settings"]
    assert loop == json.loads(json.dumps(settings.to_dict()))
    assert loop["confidence"] == 0.95 and loop["settled_sigma_mm"] == 0.2 and loop["settle_max_s"] == 4.0
    assert loop["checks"]["stale_s"] == settings.checks.stale_s
    assert loop["replan"]["waits_s"] == list(settings.replan.waits_s)
    assert "planner" in loop["replan"]["planner"]  # its repr
    assert loop["speed"] == settings.speed and loop["tracker_noise_mm"] == settings.tracker_noise_mm
    assert loop["refiner_options"] == {} and loop["markers"] is None
