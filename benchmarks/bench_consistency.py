"""How soon can a biased tip pose be told from an honest one? The consistency checks' latency.

    python benchmarks/bench_consistency.py [HONEST_RUNS]     (default 100)

Runs the case-3 plan open loop on the in-process simulated robot with ``bench_faults``' reference
(full speed, 80 mm/s at the tip, where the friction robot's body lags its encoders most):
``HONEST_RUNS`` honest runs (seeds 0..) and biased ones, seeds 0-2, each bias (5 mm along +x, -x,
+y, -z; 10 mm along +x, -y) added to the tip position from the 25th, 45th or 65th measurement on.
The estimator's measurements and innovations are recorded with the consistency fault off, and
the tests are replayed on them offline:

- ``default``: both of :class:`RobotChecks <tdcr_planner.control.watchdog.RobotChecks>`' consistency
  tests with the default settings, whichever fires first;
- ``step``: the step test alone (:mod:`tdcr_planner.control.tipjump`: two line fits of the tip's
  offset from the model's tip at the encoders); ``honest_step_ratio_max`` is the largest step
  over its bound in the honest runs (below 1: no false fault; the margin left);
- ``window``: the windowed test alone (:meth:`RobotChecks.innovation
  <tdcr_planner.control.watchdog.RobotChecks.innovation>`: the mean of the capped normalised
  innovation squared over 20 measurements against its chi-square bound);
- ``window_at_honest_max`` and ``cusum_at_honest_max``: the same mean, and Page's CUSUM of the
  capped normalised innovation squared less 3, each against 1.1 times its largest value over the
  honest runs: the fastest either innovation test can be with no false fault in these runs, its
  bound fitted to them (a lower bound on their latency, not a design).

Per test: honest false faults, and per bias size the latency from the onset (median, max, part
within 1 s; a bias never caught counts as infinite, printed null). ``mpc``: the same tests (but the
fitted ones) on the hybrid loop as ``run`` runs it (``tp.simulate``, refiner ``mpc``, the default
speed and pre-flight), the same seeds, onsets and biases; ``mpc_paper_tracking``: the same with the
refiner steering the estimate as it is (``tracking_filter_s = 0``, the paper's), whose commands
chatter with the tracker's noise, which the step test's bound takes for motion. ``honest_drift_mm``: over the
honest runs, the largest distance between the measured tip and the tip the estimate of 6
measurements earlier gives at the current encoders, averaged over those 6: how far the tip pose
and the encoders move apart within a quarter second in an honest run (the friction robot at the
z_T reversal), what the innovations alone cannot tell from a bias.
Goal (issue 31): each bias within 1 s, no false fault. Prints one JSON line.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

import tdcr_planner as tp
from tdcr_planner.control import OpenLoop
from tdcr_planner.control.loop import ClosedLoop, LoopSettings
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.watchdog import CheckSettings, RobotChecks, RobotFault, tip_jump_test
from tdcr_planner.estimation.ukf import ShapeEstimator
from tdcr_planner.link.sim import SimLink
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).resolve().parent.parent / "tests" / "data" / "case3_plan_seed1.json"
#: Honest runs counted for false faults (the first command-line argument overrides it).
HONEST_RUNS = 100
PERIOD = 0.04
ONSETS = (25, 45, 65)
BIASES = ((5, 0, 0), (-5, 0, 0), (0, 5, 0), (0, 0, -5), (10, 0, 0), (0, -10, 0))
#: The consistency fault off while recording: its bound is then infinite.
OFF = CheckSettings(consistency_p=1e-300)
CAP = float(chi2.ppf(1 - CheckSettings().consistency_p, 6))
LAG = 6  # measurements: the honest drift's window


class RecordingEstimator(ShapeEstimator):
    """The paper's UKF, keeping per measurement its prior state, encoders, tip and distance."""

    def __init__(self, robot):
        super().__init__(robot)
        self.record = []  # (x_prior (4,), encoders (5,), z (6,), Mahalanobis distance)

    def update(self, z, encoders):
        super().update(z, encoders)
        if z is not None:
            self.record.append((self.x_prior.copy(), self.encoders.copy(), np.asarray(z, float).copy(),
                                self.mahalanobis))


def _run(plan, seed, bias=None, onset=0, refiner=None, options=None):
    """The recording estimator of one run: open loop at 80 mm/s, or (``refiner``) ``tp.simulate``'s
    with the refiner's ``options``."""
    link = SimLink(plan.robot, rng=seed, q_a0=plan.actuations[0])
    if bias is not None:
        measure, count = link.sensors.measure, [0]

        def biased(plant, t):
            fb = measure(plant, t)
            count[0] += 1
            if count[0] > onset and fb.tip_position is not None:
                fb = dataclasses.replace(fb, tip_position=fb.tip_position + np.asarray(bias, float))
            return fb

        link.sensors.measure = biased
    estimator = RecordingEstimator(plan.robot)
    if refiner is not None:
        tp.simulate(plan, refiner=refiner, link=link, estimator=estimator,
                    settings=tp.SimulationSettings(checks=OFF, refiner_options=options or {}))
        return estimator
    reference = Reference.from_plan(plan, PERIOD, speed=1.0, tip_speed=80.0, hold_s=0.5)
    ClosedLoop(plan, link, OpenLoop(plan.robot), estimator, reference=reference,
               settings=LoopSettings(checks=OFF)).run()
    return estimator


def _current(robot, distances):
    """The measurement at which the windowed innovation test faults (None: never)."""
    checks = RobotChecks(robot)
    for k, d in enumerate(distances):
        try:
            checks.innovation(k, d)
        except RobotFault:
            return k
    return None


def _window(distances, n=20):
    d2 = np.minimum(np.asarray(distances) ** 2, CAP)
    out = np.convolve(d2, np.ones(n) / n)[:len(d2)]
    out[:n - 1] = 0.0
    return out


def _cusum(distances, k=3.0):
    g, out = 0.0, []
    for d in distances:
        g = max(0.0, g + min(d * d, CAP) - k)
        out.append(g)
    return np.array(out)


def _step_ratios(robot, estimator):
    """Per measurement (n,): the step test's step over its bound (0 where it does not judge)."""
    test, out = tip_jump_test(robot), []
    for k, (_, enc, z, _) in enumerate(estimator.record):
        before = test.last
        test.add(k * PERIOD, enc, z[:3])
        judged = test.last is not before and test.last is not None
        out.append(test.last.size_mm / test.last.bound_mm if judged else 0.0)
    return np.array(out)


def _drift(estimator):
    """Largest mean distance, mm, between the measured tip and the lagged estimate's (LAG measurements)."""
    rec, worst = estimator.record, 0.0
    for n in range(10, len(rec) - LAG + 1):  # after the filter's first convergence
        x0 = rec[n][0][None]
        r = [z[:3] - estimator.model.measure(enc, x0)[0][:3] for _, enc, z, _ in rec[n:n + LAG]]
        worst = max(worst, float(np.linalg.norm(np.mean(r, axis=0))))
    return worst


def _latencies(caught):
    """{size: summary} of (bias size, seconds from the onset or inf)."""
    out = {}
    for size in sorted({s for s, _ in caught}):
        lat = np.array([t for s, t in caught if s == size])
        out[f"{size}mm"] = {"median_s": _finite(np.median(lat)), "max_s": _finite(lat.max()),
                            "within_1s": round(float(np.mean(lat <= 1.0)), 3), "runs": len(lat)}
    return out


def _finite(x):
    return round(float(x), 2) if np.isfinite(x) else None


def _judge(robot, honest, biased, fitted=True):
    """Per test, its honest false faults and latencies (the module docstring) over the recorded
    runs: ``honest`` estimators, ``biased`` (size mm, onset, estimator)."""
    dist = lambda est: [d for *_, d in est.record]  # noqa: E731
    window = lambda e: _current(robot, dist(e))  # noqa: E731
    # the step test faults where its step first exceeds its bound (None: never)
    ratios = {id(e): _step_ratios(robot, e) for e in honest + [est for *_, est in biased]}
    step = lambda e: next((int(k) for k in np.flatnonzero(ratios[id(e)] > 1.0)), None)  # noqa: E731
    firsts = {"window": window, "step": step,
              "default": lambda e: min((k for k in (window(e), step(e)) if k is not None), default=None)}
    out = {}
    for name, first in firsts.items():
        caught = [(s, np.inf if (k := first(e)) is None else max(0, k - on) * PERIOD) for s, on, e in biased]
        out[name] = {"honest_false_faults": sum(first(e) is not None for e in honest),
                     "latency": _latencies(caught)}
    out["step"]["honest_step_ratio_max"] = round(max(float(ratios[id(e)].max()) for e in honest), 3)
    if not fitted:
        return out
    stats = {"window_at_honest_max": lambda e: _window(dist(e)),
             "cusum_at_honest_max": lambda e: _cusum(dist(e))}
    for name, stat in stats.items():
        bound = 1.1 * max(stat(e).max() for e in honest)
        caught = []
        for size, onset, est in biased:
            hit = np.flatnonzero(stat(est)[onset:] > bound)
            caught.append((size, hit[0] * PERIOD if hit.size else np.inf))
        out[name] = {"bound": round(float(bound), 2), "latency": _latencies(caught)}
    return out


def _runs(plan, runs, refiner=None, options=None):
    """Honest recorded runs (seeds 0..runs-1) and biased ones (size mm, onset, estimator)."""
    honest = [_run(plan, seed, refiner=refiner, options=options) for seed in range(runs)]
    biased = [(round(float(np.linalg.norm(b))), onset, _run(plan, seed, b, onset, refiner, options))
              for seed in range(3) for onset in ONSETS for b in BIASES]
    return honest, biased


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else HONEST_RUNS
    plan = Plan.load(PLAN)
    t0 = time.perf_counter()
    honest, biased = _runs(plan, runs)
    out = _judge(plan.robot, honest, biased)
    drift = round(max(_drift(e) for e in honest), 2)
    mpc = _judge(plan.robot, *_runs(plan, runs, "mpc"), fitted=False)
    paper = _judge(plan.robot, *_runs(plan, runs, "mpc", {"tracking_filter_s": 0.0}), fitted=False)
    print(json.dumps({"bench": "consistency", "honest_runs": runs, "tests": out,
                      "honest_drift_mm": drift, "mpc": {"tests": mpc}, "mpc_paper_tracking": {"tests": paper},
                      "goal": {"latency_s": 1.0, "honest_false_faults": 0},
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
