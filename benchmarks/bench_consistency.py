"""How soon can a biased tip pose be told from an honest one? The consistency check's latency and why.

    python benchmarks/bench_consistency.py [HONEST_RUNS]     (default 100)

Runs the case-3 plan open loop on the in-process simulated robot with ``bench_faults``' reference
(full speed, 80 mm/s at the tip): ``HONEST_RUNS`` honest runs (seeds 0..) and biased ones, seeds 0-2,
each bias (5 mm along +x, -x, +y, -z; 10 mm along +x, -y) added to the tip position from the
25th, 45th or 65th measurement on. The estimator's innovations are recorded with the consistency
fault off, and the tests are replayed on them offline:

- ``current``: :meth:`RobotChecks.innovation <tdcr_planner.control.watchdog.RobotChecks.innovation>`
  with the default settings (the mean of the capped normalised innovation squared over 20
  measurements against its chi-square bound);
- ``window_at_honest_max`` and ``cusum_at_honest_max``: the same mean, and Page's CUSUM of the
  capped normalised innovation squared less 3, each against 1.1 times its largest value over the
  honest runs: the fastest either test can be with no false fault in these runs, its bound fitted
  to them (a lower bound on the latency, not a design);
- ``step_at_honest_max`` and ``step_unexplained_at_honest_max``: the bias is a step, so a
  two-window change-point test on the residual (the measured tip pose less the model's at the
  encoders, each measurement's increment taken at one state, the prior's): the change of its mean
  over the last ``STEP_W`` measurements from the ``STEP_W`` before, its position part (mm), and
  the part of that change no change of the estimator's state explains (weighted least squares
  through the measurement model's Jacobian, position over ``STEP_SIGMA`` mm and direction over
  ``STEP_SIGMA_DIR``: a tip that really moves turns too, a biased tracker's does not), each
  against 1.1 times its honest maximum, as above.

Per test: honest false faults, and per bias size the latency from the onset (median, max, part
within 1 s; a bias never caught counts as infinite, printed null). ``honest_drift_mm``: over the
honest runs, the largest distance between the measured tip and the tip the estimate of 6
measurements earlier gives at the current encoders, averaged over those 6: how far the tip pose
and the encoders move apart within a quarter second in an honest run (the friction robot at the
z_T reversal), the size of a bias the estimator's innovations cannot tell from honest motion.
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

from tdcr_planner.control import OpenLoop
from tdcr_planner.control.loop import ClosedLoop, LoopSettings
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.watchdog import CheckSettings, RobotChecks, RobotFault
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
STEP_W = 3  # measurements per window of the step tests
STEP_SIGMA, STEP_SIGMA_DIR = 1.0, 0.01  # weights of the unexplained step: mm, unit vector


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


def _run(plan, seed, bias=None, onset=0):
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
    reference = Reference.from_plan(plan, PERIOD, speed=1.0, tip_speed=80.0, hold_s=0.5)
    ClosedLoop(plan, link, OpenLoop(plan.robot), estimator, reference=reference,
               settings=LoopSettings(checks=OFF)).run()
    return estimator


def _current(robot, distances):
    """The measurement at which the default consistency check faults (None: never)."""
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


def _steps(estimator):
    """Per measurement (n,): the two windows' change of the residual's mean, its position part (mm)
    and its part no change of state explains (weighted, see the module docstring)."""
    rec, model = estimator.record, estimator.model
    inc = [np.zeros(6)]
    for (_, enc0, z0, _), (x, enc, z, _) in zip(rec[:-1], rec[1:], strict=True):
        h = model.measure(np.stack([enc0, enc]), np.repeat(x[None], 2, axis=0))
        inc.append((z - z0) - (h[1] - h[0]))
    r = np.cumsum(inc, axis=0)
    w = np.array([1 / STEP_SIGMA] * 3 + [1 / STEP_SIGMA_DIR] * 3)
    position, unexplained = np.zeros(len(r)), np.zeros(len(r))
    for j in range(2 * STEP_W - 1, len(r)):
        change = r[j - STEP_W + 1:j + 1].mean(axis=0) - r[j - 2 * STEP_W + 1:j - STEP_W + 1].mean(axis=0)
        x, enc = rec[j - STEP_W][0], rec[j - STEP_W][1]
        states = x[None] + np.vstack([np.zeros(len(x)), 1e-4 * np.eye(len(x))])
        h = model.measure(enc, states)
        jac = w[:, None] * ((h[1:] - h[0]) / 1e-4).T  # (6, n), weighted
        fit = np.linalg.lstsq(jac, w * change, rcond=None)[0]
        position[j] = np.linalg.norm(change[:3])
        unexplained[j] = np.linalg.norm(w * change - jac @ fit)
    return position, unexplained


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


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else HONEST_RUNS
    plan = Plan.load(PLAN)
    t0 = time.perf_counter()
    honest = [_run(plan, seed) for seed in range(runs)]
    biased = [(round(float(np.linalg.norm(b))), onset, _run(plan, seed, b, onset))
              for seed in range(3) for onset in ONSETS for b in BIASES]
    dist = lambda est: [d for *_, d in est.record]  # noqa: E731
    steps = {id(e): _steps(e) for e in honest + [est for *_, est in biased]}
    tests = {"window_at_honest_max": lambda e: _window(dist(e)),
             "cusum_at_honest_max": lambda e: _cusum(dist(e)),
             "step_at_honest_max": lambda e: steps[id(e)][0],
             "step_unexplained_at_honest_max": lambda e: steps[id(e)][1]}
    out = {"current": {"honest_false_faults": sum(_current(plan.robot, dist(e)) is not None for e in honest),
                       "latency": _latencies([(s, np.inf if (k := _current(plan.robot, dist(e))) is None
                                               else max(0, k - on) * PERIOD) for s, on, e in biased])}}
    for name, stat in tests.items():
        bound = 1.1 * max(stat(e).max() for e in honest)
        caught = []
        for size, onset, est in biased:
            hit = np.flatnonzero(stat(est)[onset:] > bound)
            caught.append((size, hit[0] * PERIOD if hit.size else np.inf))
        out[name] = {"bound": round(float(bound), 2), "latency": _latencies(caught)}
    print(json.dumps({"bench": "consistency", "honest_runs": runs, "tests": out,
                      "honest_drift_mm": round(max(_drift(e) for e in honest), 2),
                      "goal": {"latency_s": 1.0, "honest_false_faults": 0},
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
