"""benchmarks/bench_safety.py's core on one tiny case, so that the benchmark cannot rot (nothing timed)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

import tdcr_planner as tp
from tdcr_planner.campaign.generator import generate_scene

_PATH = Path(__file__).parent.parent / "benchmarks" / "bench_safety.py"
_spec = importlib.util.spec_from_file_location("bench_safety", _PATH)
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
sys.modules["bench_safety"] = bench  # its dataclass looks its module up there
_spec.loader.exec_module(bench)


@pytest.fixture(scope="module")
def plan():
    robot = tp.Robot.default()
    scene = generate_scene(robot, "bent", rng=4, obstacles=1)
    return tp.plan(robot, scene, rng=0)


def test_one_run_is_started_and_summarized(plan):
    params = bench.draw_sets(np.random.default_rng(0), 1)["friction"][0]
    for key, (lo, hi) in bench.RANGES["friction"].items():
        assert lo <= params[key] <= hi
    run = bench.run_one(plan, "bent", "friction", 0, params, "none", seed=0, rate=25.0)
    assert run.outcome == "started" and run.true_start_mm > run.clearance_mm
    assert run.verdict and np.isfinite(run.min_true_mm) and run.fractions.size > 0
    assert 0.0 <= run.start_arc_mm <= plan.robot.total_length
    out = bench.summarize([run])
    assert out["runs"] == out["started"] == 1 and out["refused"] == 0
    assert out["kept_clearance_fraction"] == float(run.min_true_mm >= run.clearance_mm)
    assert set(out["compute_fraction_of_period"]) == {"mean", "p99"}
    if run.lower.size == 0:  # a log without est_gap_lo_K columns
        assert out["coverage"]["all_pairs"] is None and "note" in out["coverage"]
    json.dumps(out)  # one JSON line


def _refuse(*args, **kwargs):
    # what a pre-flight refusal looks like to the benchmark
    raise tp.StartNotClearError("the robot's estimated body at the start is 0.7 mm from obstacle #0 "
                                "(required 2 mm)", 0, np.array([0.7]), np.array([1.9]), np.array([0.5]), 2.0)


def _lose(*args, callback=None, **kwargs):
    # a run the loop stopped after two cycles: held, then ClearanceLostError (exit 6)
    for cycle in range(2):
        callback(cycle, {"est_gap_lo_0": 1.5, "true_gap_0": 2.5 - cycle})
    raise tp.ClearanceLostError("could not keep clearance: ...", 0, 1.5, 2.0, 1)


def _not_certified(*args, **kwargs):
    raise tp.NotCertifiedError("the plan timed at the control period is not certified", None)


def test_refusals_and_uncertified_references_are_counted_not_raised(plan, monkeypatch):
    params = bench.draw_sets(np.random.default_rng(1), 1)["cosserat"][0]
    monkeypatch.setattr(tp, "simulate", _refuse)
    refused = bench.run_one(plan, "bent", "cosserat", 0, params, "mpc", seed=1, rate=25.0)
    assert refused.outcome == "refused" and "obstacle #0" in refused.message
    assert np.isfinite(refused.true_start_mm)  # read from the plant before simulate ran
    monkeypatch.setattr(tp, "simulate", _not_certified)
    skipped = bench.run_one(plan, "bent", "cosserat", 0, params, "mpc", seed=1, rate=25.0)
    assert skipped.outcome == "not_certified"
    monkeypatch.setattr(tp, "simulate", _lose)
    lost = bench.run_one(plan, "bent", "cosserat", 0, params, "mpc", seed=1, rate=25.0)
    assert lost.outcome == "lost" and lost.min_true_mm == 1.5 and lost.lower.shape == (2, 1)
    assert bench.summarize([lost])["started"] == bench.summarize([lost])["clearance_lost"] == 1
    out = bench.summarize([refused, skipped])
    assert out["started"] == 0 and out["refused"] == 1 and out["not_certified"] == 1
    safe_start = refused.true_start_mm >= refused.clearance_mm
    assert out["refused_truly_unsafe"] == int(not safe_start)
    # the uncertified reference never reached the pre-flight: not a safe start it let move
    assert out["refused_fraction_of_safe"] == (1.0 if safe_start else None)
    assert out["kept_clearance_fraction"] is None and out["compute_fraction_of_period"] is None


def test_coverage_counts_rows_where_the_lower_bound_is_below_the_true_gap():
    run = bench.Run("sparse", "friction", 0, "mpc", "started", 2.0, 10.0, min_true_mm=3.0,
                    lower=np.array([[1.0, 5.0], [2.0, 9.0]]), true=np.array([[1.5, 4.0], [3.0, 8.0]]))
    cov = bench.summarize([run])["coverage"]
    assert cov == {"all_pairs": 0.5, "nearest": 1.0, "rows": 2}


def test_near_start_adds_one_sphere_the_plan_stays_certified_in(plan):
    params = bench.draw_sets(np.random.default_rng(2), 1)["friction"][0]
    near = bench.near_start(plan, "friction", 0, params, 0, 25.0, np.random.default_rng(0))
    again = bench.near_start(plan, "friction", 0, params, 0, 25.0, np.random.default_rng(0))
    assert near is not None and again is not None
    assert near.n_obstacles == plan.scene.n_obstacles + 1 and plan.certify(near).collision_free
    np.testing.assert_array_equal(near.centers, again.centers)
    run = bench.run_one(plan, "bent", "friction", 0, params, "none", seed=0, rate=25.0, scene=near)
    assert run.true.shape[1:] in ((0,), (near.n_obstacles,))  # the run was judged in the near scene
    assert run.outcome in ("started", "refused")


def test_a_variant_runs_its_refiner_with_its_options(plan, monkeypatch):
    seen = {}

    def spy(*args, refiner, settings, **kwargs):
        seen.update(refiner=refiner, **settings.refiner_options)
        raise tp.StartNotClearError("refused", 0, np.array([0.7]), np.array([1.9]), np.array([0.5]), 2.0)

    monkeypatch.setattr(bench.tp, "simulate", spy)
    params = bench.draw_sets(np.random.default_rng(0), 1)["friction"][0]
    run = bench.run_one(plan, "bent", "friction", 0, params, "mpc", seed=0, rate=25.0,
                        variant="mpc_paper_tracking")
    assert seen == {"refiner": "mpc", "tracking_filter_s": 0.0}
    assert run.refiner == "mpc_paper_tracking" and run.outcome == "refused"


def test_safe_starts_are_counted_by_their_true_margin():
    runs = [bench.Run("bent", "friction", 0, "mpc", outcome, 2.0, true)
            for outcome, true in (("refused", 2.05), ("started", 2.15), ("refused", 2.15), ("started", 9.0),
                                  ("refused", 1.5))]
    assert bench._by_margin(runs) == {
        "0-0.1": {"safe": 1, "refused": 1}, "0.1-0.2": {"safe": 2, "refused": 1},
        "0.2-0.5": {"safe": 0, "refused": 0}, "0.5-inf": {"safe": 1, "refused": 0}}


def test_the_noise_floor_is_the_refusal_a_perfectly_shaped_tip_anchored_body_expects():
    robot, rate = tp.Robot.default(), 25.0
    k = tp.SimulationSettings().k_sigma

    def start(margin, arc, outcome="started"):
        return bench.Run("bent", "friction", 0, "mpc", outcome, 2.0, 2.0 + margin, arc)

    # one window, at the clearance at the tip: refused with the bound's own confidence
    assert bench.noise_floor([start(0.0, robot.total_length)], rate, robot,
                             tp.SimulationSettings(settle_max_s=None)) == pytest.approx(0.99, abs=1e-4)
    # a start m above it at the tip: Phi(k - m / sigma), sigma the window's mean of the tracker's noise
    sigma = 0.5 / np.sqrt(12)
    one = tp.SimulationSettings(settle_max_s=None)
    assert bench.noise_floor([start(0.2, robot.total_length)], rate, robot, one) == pytest.approx(
        norm.cdf(k - 0.2 / sigma), abs=1e-4)
    # at the clamped base the measured tip moves nothing; far above the clearance nothing is refused;
    # unsafe starts and uncertified plans are not safe starts
    assert bench.noise_floor([start(0.0, 0.0), start(3.0, robot.total_length)], rate, robot) == 0.0
    assert bench.noise_floor([start(-0.1, 80.0), start(0.0, 80.0, "not_certified")], rate, robot) is None
    assert bench.noise_floor([start(0.3, float("nan"))], rate, robot) is None  # nothing to judge it by
    # held on while undecided (the default, 2 s in windows of 0.5 s): the windows' means drawn. Starts
    # within the one-window bound of the clearance move in a later window in some draws, so fewer
    # are refused than in one window.
    at_tip = [start(m, robot.total_length) for m in (0.0, 0.2)]
    held, single = bench.noise_floor(at_tip, rate, robot), bench.noise_floor(at_tip, rate, robot, one)
    assert single == pytest.approx(np.mean([0.99, norm.cdf(k - 0.2 / sigma)]), abs=1e-4)
    assert 0.5 < held < single
    assert bench.noise_floor(at_tip, rate, robot) == held  # seeded
    # the margin bands count the starts the pre-flight judged, as refused_fraction_of_safe does
    bands = bench._by_margin([start(0.05, 80.0, "not_certified"), start(0.05, 80.0, "refused")])
    assert bands["0-0.1"] == {"safe": 1, "refused": 1}


def test_the_pre_flight_is_counted_over_plan_and_near_starts_and_apart(plan, monkeypatch):
    # bench() with its planning and runs stubbed: a plan start that is safe and let move, and a
    # near start that is safe and refused; pooled 1 of 2 safe starts refused, apart 0 and 1. One
    # more seed's held starts: a safe plan start let move, a truly unsafe near start refused.
    monkeypatch.setattr(bench, "planned_scenes", lambda robot, per_family, seed: ([("sparse", 0, plan)], 0))
    monkeypatch.setattr(bench, "near_start", lambda plan, *args: plan.scene)

    def start(near, outcome, true, name="mpc"):
        return bench.Run("sparse", "friction", 0, name, outcome, 2.0, true, 100.0, "near" if near else "plan",
                         min_true_mm=5.0)

    def run_one(plan, family, plant, index, params, refiner, seed, rate, scene=None, variant=None):
        near = scene is not None
        return start(near, "refused" if near else "started", 2.1 if near else 6.0, variant or refiner)

    held = []

    def held_start(plan, family, plant, index, params, seed, rate, scene=None):
        held.append(seed)  # the run seed
        near = scene is not None
        # the friction robot's plan start is truly unsafe and let go: listed
        true = 1.5 if near else (1.9 if plant == "friction" else 6.0)
        return start(near, "refused" if near else "started", true)

    monkeypatch.setattr(bench, "run_one", run_one)
    monkeypatch.setattr(bench, "held_start", held_start)
    monkeypatch.setattr(bench, "noise_floor", lambda *args, **kwargs: 0.0)
    alone = bench.bench(1, 1, seed=0)["preflight_mpc"]
    assert held == [] and alone["held_start_seeds"] == []
    apart = ("this_seed", "held_start_seeds", "held_safe_refusals", "held_unsafe_let_move")
    pooled = {k: v for k, v in alone.items() if k not in apart}
    assert pooled == alone["this_seed"]
    out = bench.bench(1, 1, seed=0, preflight_seeds=1)["preflight_mpc"]
    assert out["held_start_seeds"] == [bench.HELD_SEED_OFFSET]
    # 2 plants, plan and near; their robots seeded apart from the seed's own runs' (run seed 0)
    assert held == [100_000 * bench.HELD_SEED_OFFSET] * 4
    mine = out["this_seed"]
    assert mine["runs"] == 4 and mine["refused"] == 2 and mine["refused_truly_unsafe"] == 0
    assert mine["refused_fraction_of_safe"] == 0.5 and mine["refused_fraction_of_unsafe"] is None
    assert mine["refused_fraction_of_safe_by_start"] == {"plan": 0.0, "near": 1.0}
    assert mine["safe_by_true_margin_mm"]["0.1-0.2"] == {"safe": 2, "refused": 2}
    # pooled: 2 of 5 safe starts refused, 2 of 3 truly unsafe ones
    assert out["runs"] == 8 and out["refused"] == 4 and out["refused_truly_unsafe"] == 2
    assert out["started_truly_unsafe"] == 1
    assert out["refused_fraction_of_safe"] == round(2 / 5, 4)
    assert out["refused_fraction_of_unsafe"] == round(2 / 3, 4)
    low, high = out["refused_fraction_of_safe_ci95"]
    assert 0.0 < low < 2 / 5 < high < 1.0 and out["refused_fraction_of_unsafe_ci95"][1] < 1.0
    assert out["refused_fraction_of_safe_by_start"] == {"plan": 0.0, "near": 1.0}
    # the held refusals of safe starts are listed with their scene seed (none here: the held near
    # starts refused are truly unsafe), and so are the truly unsafe ones let go
    assert out["held_safe_refusals"] == []
    let_go = [(r["scene_seed"], r["start"], r["plant"], r["true_start_mm"])
              for r in out["held_unsafe_let_move"]]
    assert let_go == [(bench.HELD_SEED_OFFSET, "plan", "friction", 1.9)]
