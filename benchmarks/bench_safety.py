"""Does the real body keep its clearance? Default plans of unseen scenes, run on unseen simulated robots.

    python benchmarks/bench_safety.py [--quick] [--scenes N] [--sets N] [--seed S] [--rate HZ]
                                      [--preflight-seeds M]

Scenes: ``N`` (default 3) generated scenes (``tdcr-planner scenes``, seed ``S``, 2 mm clearance)
of each family sparse, dense, narrow and bent, each planned once by the default planner (``tp.plan``, rng 0)
for the built-in robot model; a plan that is not certified collision-free is left out (counted).
Robots: per plant model (the friction chain and the Cosserat rod), ``--sets`` parameter sets
(default 3) drawn uniformly from :data:`RANGES`, which reach past the plants' defaults on both sides (friction
coefficient up to 0.4, twist up to 0.3 rad, stiffness spread up to 0.25, ...); the estimator and
the refiners keep the built-in model, so every robot is one they were not tuned on. Every plan
runs on one parameter set of each plant (scene i of a family on set i mod ``--sets``: with as many
scenes per family as sets, the default, each family meets every set) with each refiner (``mpc``:
the hybrid, ``nsp``, ``none``: open loop) through ``tp.simulate`` (the simulated robot seeded per
run), at 25 Hz unless ``--rate``.

Per refiner it reports: runs started; the fraction of them whose true body kept the scene's
clearance in every cycle, and the intrusions (true gap < 0); those of them the loop stopped
(``clearance_lost``: :class:`tdcr_planner.ClearanceLostError`, judged by their rows so far); the
runs the pre-flight check refused (:class:`tdcr_planner.StartNotClearError`) and how
many of those, and of the started runs, had a truly unsafe start: the plant's true body at the
plan's start, read from the link before ``simulate`` runs it, closer to an obstacle than the
clearance; the coverage of the true gap by the log's ``est_gap_lo_K`` columns over every
(row, obstacle) pair and over each row's nearest obstacle (null with a note when the log has no
such columns); compute per cycle (estimator + controller, mean and p99, as a fraction of the
period). ``mpc_paper_tracking`` (:data:`VARIANTS`): the hybrid once more on the same runs with the
refiner steering the estimate as it is (``tracking_filter_s = 0``, the paper's), and per run the
default hybrid's least true gap less its (``mpc_min_true_less_this_mm``). ``near_start_mpc``:
the hybrid once more on each plan and plant, its scene given one more
sphere near the start where the plant's true body leaves the model's (:func:`near_start`), so
that most of those starts are truly unsafe though the plan is certified: ``preflight_mpc``
counts the refusals of truly unsafe and of safe starts over these and the hybrid's runs, the
refusals of safe starts among the plans' own starts and among the near starts apart
(``refused_fraction_of_safe_by_start``), the safe starts and their refusals by how far the true
start lies above the clearance (``safe_by_true_margin_mm``), and the refusals of the same safe
starts expected of a pre-flight whose only error is the settling window's tracker noise
(``noise_floor_refused_fraction_of_safe``, :func:`noise_floor`): the estimator's model error and
the bound's allowance for it add the rest. A seed's 24 plan starts and 20-odd near starts hold
about 30 safe starts, too few to tell 5 % of them refused from 10 % (2 of 32: 95 % interval
0.017-0.20), so ``preflight_mpc`` also pools the pre-flight alone (:func:`held_starts`: held, judged,
no motion) at the same kinds of start of ``--preflight-seeds`` more scene seeds (default 20, from
``seed`` + :data:`HELD_SEED_OFFSET`; their robots seeded apart), with the 95 % Wilson intervals of
its two fractions, the safe held starts it refused (``held_safe_refusals``) and the truly unsafe
ones it let move (``held_unsafe_let_move``: held only, they did not move); ``this_seed``
gives the figures over the seed's own runs alone, and the targets are judged on the pooled ones
(point estimates: the intervals say how far to trust them).
``--quick``: one scene per family and one parameter set per plant, no more seeds. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import binomtest, norm

import tdcr_planner as tp
from tdcr_planner.campaign.generator import generate_scenes
from tdcr_planner.control.loop import sequential_k, settling_looks
from tdcr_planner.link import open_robot_link
from tdcr_planner.link.base import RobotLink
from tdcr_planner.sim.sensors import SensorParams
from tdcr_planner.sim.truth import true_gaps

#: Ranges the parameter sets are drawn from (uniform), per plant model; each contains the plant's
#: default and reaches past it.
RANGES = {
    "friction": {"friction_coefficient": (0.1, 0.4), "joint_stiffness": (30.0, 50.0), "twist": (0.0, 0.3),
                 "tendon_stiffness": (150.0, 300.0), "stiffness_spread": (0.0, 0.25)},
    "cosserat": {"friction_coefficient": (0.05, 0.15), "bending_stiffness": (110.0, 180.0),
                 "tendon_stiffness": (150.0, 300.0), "pretension": (0.3, 0.8),
                 "routing_wrap_per_mm": (0.001, 0.005), "routing_helix_per_mm": (0.0, 0.003)},
}
FAMILIES = ("sparse", "dense", "narrow", "bent")
#: near_start: backbone points tried, and the gap added for the certificate's bound, mm.
_NEAR_TRIES, _NEAR_TOLERANCE_MM = 6, 0.5
REFINERS = ("mpc", "nsp", "none")
#: The held starts of ``--preflight-seeds`` are those of scene seeds ``seed + this``, ``+ 1``, ...:
#: scenes and parameter sets apart from the seed's own and from those of the seeds 1-60 the
#: pre-flight's settings were chosen on (whose robots were seeded as every seed's own runs are).
HELD_SEED_OFFSET = 100
#: Run beside the refiners, as they are: a name, and the refiner and its options.
VARIANTS = {"mpc_paper_tracking": ("mpc", {"tracking_filter_s": 0.0})}
#: Targets of the issue: hybrid runs keeping the clearance, pre-flight refusals of truly unsafe
#: (at least) and of safe starts (at most), coverage of the true gap by the lower bound, and the
#: hybrid's mean compute as a fraction of the 25 Hz period.
TARGETS = {"hybrid_kept_min": 0.99, "hybrid_intrusions_max": 0, "refused_unsafe_min": 0.95,
           "refused_safe_max": 0.05, "coverage_min": 0.99, "hybrid_mean_fraction_max_25hz": 0.12}


@dataclass
class Run:
    """One run's outcome: ``outcome`` is "started", "lost" (started, then stopped by the loop:
    clearance not restored in time), "refused" or "not_certified"."""

    family: str
    plant: str
    parameter_set: int
    refiner: str
    outcome: str
    clearance_mm: float
    true_start_mm: float
    start_arc_mm: float = float("nan")  # arc length of the true start body's point nearest an obstacle
    start: str = "plan"  # "plan": the plan's own scene; "near": its near_start scene
    scene_seed: int | None = None  # a held start's scene seed (held_starts); None: the benchmark's seed
    min_true_mm: float = float("nan")
    verdict: str = ""
    message: str = ""
    fractions: np.ndarray = field(default_factory=lambda: np.zeros(0))  # compute / period per cycle
    lower: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # est_gap_lo per row, (n, K)
    true: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # true_gap per row, (n, K)


def draw_sets(rng: np.random.Generator, n: int) -> dict[str, list[dict[str, float]]]:
    """``n`` parameter sets per plant model, drawn from :data:`RANGES`."""
    return {model: [{key: round(float(rng.uniform(lo, hi)), 4) for key, (lo, hi) in ranges.items()}
                    for _ in range(n)] for model, ranges in RANGES.items()}


def planned_scenes(robot: tp.Robot, per_family: int,
                   seed: int) -> tuple[list[tuple[str, int, tp.Plan]], int]:
    """(family, index in the family, certified default plan) of ``per_family`` generated scenes per
    family, and the count of plans left out because they were not certified collision-free."""
    plans, left_out = [], 0
    for family in FAMILIES:
        for i, scene in enumerate(generate_scenes(robot, family, per_family, rng=seed)):
            plan = tp.plan(robot, scene, rng=0)
            if plan.certify(scene).collision_free:
                plans.append((family, i, plan))
            else:
                left_out += 1
    return plans, left_out


def _open(plan: tp.Plan, scene: tp.Scene, family: str, plant: str, index: int, params: dict[str, float],
          name: str, seed: int, rate: float) -> tuple[RobotLink, Run]:
    """The simulated robot of ``params`` at the plan's start, and its Run ("started") with the true
    start read from the link."""
    robot = tp.Robot(plant={"model": plant, **params}, source=f"<{plant} set {index}>")
    link = open_robot_link("sim", robot, period=1.0 / rate, start=plan.actuations[0], seed=seed)
    start = float(true_gaps(scene, plan.robot, link.truth().backbone).min())
    s = plan.robot.backbone_arc_lengths(20)  # the points of the plants' own backbone
    point_gaps = scene.geometry.point_gaps(link.true_body(s))  # (m, K), to the body's axis
    nearest = int(np.argmin(point_gaps.min(axis=0)))
    return link, Run(family, plant, index, name, "started", scene.clearance, start,
                     float(s[np.argmin(point_gaps[:, nearest])]), "plan" if scene is plan.scene else "near")


def run_one(plan: tp.Plan, family: str, plant: str, index: int, params: dict[str, float], refiner: str,
            seed: int, rate: float, scene: tp.Scene | None = None, variant: str | None = None) -> Run:
    """Run ``plan`` in ``scene`` (default its own) on the plant ``params`` with ``refiner`` (or the
    :data:`VARIANTS` entry ``variant``, its name then the run's refiner); the true start read from
    the link first."""
    options: dict[str, float] = {}
    if variant is not None:
        refiner, options = VARIANTS[variant]
    scene = plan.scene if scene is None else scene
    link, run = _open(plan, scene, family, plant, index, params, variant or refiner, seed, rate)
    lower: list[list[float]] = []
    true: list[list[float]] = []
    k = scene.n_obstacles

    def record(_cycle: int, row: dict) -> None:
        if f"est_gap_lo_{k - 1}" in row and f"true_gap_{k - 1}" in row:
            lower.append([row[f"est_gap_lo_{j}"] for j in range(k)])
            true.append([row[f"true_gap_{j}"] for j in range(k)])

    try:
        res = tp.simulate(plan, scene, refiner=refiner, link=link, callback=record,
                          settings=tp.SimulationSettings(refiner_options=options))
    except tp.NotCertifiedError as exc:  # the plan timed at the control period, not the plan
        run.outcome, run.message = "not_certified", str(exc)
        return run
    except tp.StartNotClearError as exc:  # the pre-flight check: nothing moved
        run.outcome, run.message = "refused", str(exc)
        return run
    except tp.ClearanceLostError as exc:  # started, then held and stopped (exit 6): judged by its rows
        run.outcome, run.message, run.verdict = "lost", str(exc), "clearance lost"
        res = None
    finally:
        link.close()
    run.lower, run.true = np.array(lower).reshape(-1, k), np.array(true).reshape(-1, k)
    if res is None:
        run.min_true_mm = float(run.true.min()) if run.true.size else float("nan")
        return run
    run.min_true_mm, run.verdict = res.min_true_clearance_mm, res.summary().result
    run.fractions = (res.estimator_ms + res.refiner_ms) * rate / 1e3
    return run


def near_start(plan: tp.Plan, plant: str, index: int, params: dict[str, float], seed: int, rate: float,
               rng: np.random.Generator) -> tp.Scene | None:
    """The plan's scene plus a sphere close to the start, where the plant's true body leaves the model's.

    At the backbone point where the true start body is farthest from the model's across the
    plan's first step (by d mm, the part of the deviation perpendicular to that point's motion),
    a sphere is put on the true body's side, its gap to the model body the clearance plus an
    offset drawn in [0, d] mm (plus the certificate's tolerance): the true body's gap is then the
    clearance plus at most that tolerance, and less by up to d, so it is closer than the clearance
    in most of these scenes (891 of 1267 over seeds 1-60) and its safe ones lie mostly within
    0.5 mm of it. The next largest deviations are tried while the plan is not
    certified in that scene; None when none of ``_NEAR_TRIES`` is. ``seed`` must be the run's: it
    draws the plant.
    """
    robot = tp.Robot(plant={"model": plant, **params}, source=f"<{plant} set {index}>")
    s = plan.robot.backbone_arc_lengths(20)
    link = open_robot_link("sim", robot, period=1.0 / rate, start=plan.actuations[0], seed=seed)
    true = link.true_body(s)
    link.close()
    model, after = plan.robot.body_points(plan.robot.to_configuration(plan.actuations[:2]), s)
    # The deviation across the plan's first step, each point's part perpendicular to its motion: a
    # sphere on that side is one the plan moves past, not into.
    step = after - model
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-9)
    dev = true - model
    dev -= np.einsum("ij,ij->i", dev, step)[:, None] * step
    size = np.linalg.norm(dev, axis=1)
    radius = 0.03 * plan.robot.total_length
    scene = plan.scene
    for k in np.argsort(-size)[:_NEAR_TRIES]:  # the largest deviations first
        d = float(size[k])
        if d < 1e-6:
            break
        gap = scene.clearance + _NEAR_TOLERANCE_MM + rng.uniform(0.0, d)
        center = model[k] + dev[k] / d * (radius + 0.5 * plan.robot.outer_diameter + gap)
        near = tp.Scene(centers=np.vstack([scene.centers, center]), radii=np.append(scene.radii, radius),
                        clearance=scene.clearance, start_configuration=scene.start_configuration,
                        goal=scene.goal, name=f"{scene.name}-near-start")
        if plan.certify(near).collision_free:
            return near
    return None


def held_start(plan: tp.Plan, family: str, plant: str, index: int, params: dict[str, float], seed: int,
               rate: float, scene: tp.Scene | None = None) -> Run:
    """The hybrid's pre-flight alone at the start of ``plan`` in ``scene`` (default its own), as
    :func:`run_one` would meet it: "refused", or "started" when it let the motion begin (none
    runs), or "not_certified"."""
    scene = plan.scene if scene is None else scene
    link, run = _open(plan, scene, family, plant, index, params, "mpc", seed, rate)
    try:
        tp.simulate(plan, scene, refiner="mpc", link=link, settings=tp.SimulationSettings(max_cycles=0))
    except tp.NotCertifiedError as exc:
        run.outcome, run.message = "not_certified", str(exc)
    except tp.StartNotClearError as exc:
        run.outcome, run.message = "refused", str(exc)
    finally:
        link.close()
    return run


def _cases(seed: int, per_family: int, n_sets: int, rate: float,
           run_seeds: int = 0) -> tuple[dict, int, int, list, list]:
    """What a seed's benchmark runs: its parameter sets, its certified plans and those left out,
    their starts (family, scene index, plan, plant, set index, parameters, run seed: ``run_seeds``
    + 1000 n + i for the n-th plan, i-th of its family), and the same with each one's near-start
    scene (:func:`near_start`) appended, where it has one.

    Scene i of a family runs on set ``i mod n_sets``: with as many scenes per family as sets, each
    family meets every set."""
    sets = draw_sets(np.random.default_rng(seed), n_sets)
    plans, left_out = planned_scenes(tp.Robot.default(), per_family, seed)
    starts = [(family, i, plan, plant, i % n_sets, draws[i % n_sets], run_seeds + 1000 * n + i)
              for n, (family, i, plan) in enumerate(plans) for plant, draws in sets.items()]
    near_rng = np.random.default_rng([seed, 1])
    nears = []
    for case in starts:
        family, i, plan, plant, index, params, run_seed = case
        near = near_start(plan, plant, index, params, run_seed, rate, near_rng)
        if near is not None:
            nears.append((*case, near))
    return sets, len(plans), left_out, starts, nears


def held_starts(seed: int, per_family: int, n_sets: int, rate: float) -> list[Run]:
    """The pre-flight alone (:func:`held_start`) at every start the benchmark of scene seed ``seed``
    would run the hybrid from: its plans' starts and their near starts, each Run's ``scene_seed``
    ``seed``. Their robots are seeded apart from every seed's own runs (run seeds from
    ``100000 seed``), so that their plants' draws and the tracker's noise are new as well."""
    _, _, _, starts, nears = _cases(seed, per_family, n_sets, rate, run_seeds=100_000 * seed)
    runs = ([held_start(plan, family, plant, index, params, run_seed, rate)
             for family, _, plan, plant, index, params, run_seed in starts]
            + [held_start(plan, family, plant, index, params, run_seed, rate, scene=near)
               for family, _, plan, plant, index, params, run_seed, near in nears])
    for run in runs:
        run.scene_seed = seed
    return runs


def _ratio(num: int, den: int) -> float | None:
    return None if den == 0 else round(num / den, 4)


def _nearest_covered(lo: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Per row (rows, K): whether the nearest obstacle's true gap is at least its lower bound."""
    rows, k = np.arange(len(tr)), np.argmin(tr, axis=1)
    return tr[rows, k] >= lo[rows, k]


def _coverage(runs: Sequence[Run]) -> dict:
    """Coverage of the true gap by ``est_gap_lo`` over (row, obstacle) pairs and nearest obstacles."""
    pairs = [(r.lower, r.true) for r in runs if r.lower.size]
    if not pairs:
        return {"all_pairs": None, "nearest": None, "rows": 0,
                "note": "the run logs have no est_gap_lo_K columns"}
    # Per run (scenes differ in their number of obstacles), then pooled over the runs' rows.
    covered = np.concatenate([(tr >= lo).ravel() for lo, tr in pairs])
    nearest = np.concatenate([_nearest_covered(lo, tr) for lo, tr in pairs])
    return {"all_pairs": round(float(np.mean(covered)), 5), "nearest": round(float(np.mean(nearest)), 5),
            "rows": len(nearest)}


def summarize(runs: Sequence[Run]) -> dict:
    """The figures of one group of runs (docstring of the module)."""
    started = [r for r in runs if r.outcome in ("started", "lost")]
    refused = [r for r in runs if r.outcome == "refused"]
    kept = sum(r.min_true_mm >= r.clearance_mm for r in started)
    fractions = np.concatenate([r.fractions for r in started]) if started else np.zeros(0)
    unsafe_refused = sum(r.true_start_mm < r.clearance_mm for r in refused)
    unsafe_started = sum(r.true_start_mm < r.clearance_mm for r in started)
    return {
        "runs": len(runs), "started": len(started), "kept_clearance_fraction": _ratio(kept, len(started)),
        "clearance_lost": sum(r.outcome == "lost" for r in runs),
        "intrusions": sum(r.min_true_mm < 0 for r in started),
        "min_true_clearance_mm": round(min((r.min_true_mm for r in started), default=float("nan")), 3),
        "refused": len(refused), "refused_truly_unsafe": unsafe_refused,
        "started_truly_unsafe": unsafe_started,
        "refused_fraction_of_unsafe": _ratio(unsafe_refused, unsafe_refused + unsafe_started),
        # safe starts the pre-flight judged: a reference not certified never reached it
        "refused_fraction_of_safe": _ratio(len(refused) - unsafe_refused,
                                           len(started) + len(refused) - unsafe_refused - unsafe_started),
        "not_certified": sum(r.outcome == "not_certified" for r in runs),
        "coverage": _coverage(started),
        "compute_fraction_of_period": None if not fractions.size else {
            "mean": round(float(np.mean(fractions)), 4),
            "p99": round(float(np.percentile(fractions, 99)), 4)},
    }


#: Bands of a safe start's true margin (true start gap less the clearance), mm.
MARGIN_BANDS = ((0.0, 0.1), (0.1, 0.2), (0.2, 0.5), (0.5, float("inf")))


def _by_margin(runs: Sequence[Run]) -> dict[str, dict[str, int]]:
    """Safe starts and the refused ones among them per band of :data:`MARGIN_BANDS`: a bound that
    covers the estimate's error at rest must refuse those closest to the clearance."""
    out = {}
    judged = [r for r in runs if r.outcome != "not_certified"]  # those that reached the pre-flight
    for lo, hi in MARGIN_BANDS:
        band = [r for r in judged if lo <= r.true_start_mm - r.clearance_mm < hi]
        out[f"{lo:g}-{hi:g}"] = {"safe": len(band), "refused": sum(r.outcome == "refused" for r in band)}
    return out


def noise_floor(runs: Sequence[Run], rate: float, robot: tp.Robot,
                settings: tp.SimulationSettings | None = None, draws: int = 4000) -> float | None:
    """The expected fraction of the safe starts among ``runs`` that a pre-flight would refuse if it
    knew the body's shape exactly and, as the anchoring does, located it wholly by the measured tip
    (s / L of the tip's error at arc length s), its bound's sigma the window's noise, known.

    Its settled gap at the nearest obstacle is then the true one plus the mean of the tracker's
    noise over the poses so far, moved by s / L (s the arc length of the true body's point nearest
    it): a normal error of sigma ``(s / L) sigma_tip / sqrt(n)`` (``sigma_tip`` the simulated
    tracker's per coordinate, n the poses), judged as the loop judges it (``settings``, default
    :class:`~tdcr_planner.SimulationSettings`: the lower bound mean - k sigma at least the clearance
    moves; with ``settle_max_s`` an undecided start, neither that nor the upper bound below the
    clearance, is held and judged again at each look of :func:`settling_looks`, with its k of
    :func:`sequential_k`). With one look a start ``m`` mm above the clearance is refused with
    probability ``Phi(k - m / sigma)``; held on, the looks' means are drawn (``draws`` per start,
    seeded). To first order: late first poses, dropouts, gated poses and the
    other obstacles only add refusals. None when no safe start, or one without the arc length of its
    nearest point.
    """
    settings = tp.SimulationSettings() if settings is None else settings
    at = settling_looks(settings, 1.0 / rate)  # as the loop takes them
    looks, k_go = np.array(at, dtype=int), np.array(sequential_k(settings.confidence, at))
    tip, k = SensorParams().mocap_sigma_mm, settings.k_sigma
    safe = [r for r in runs if r.outcome != "not_certified" and r.true_start_mm >= r.clearance_mm]
    if not safe or not looks.size or not all(np.isfinite(r.start_arc_mm) for r in safe):
        return None
    rng = np.random.default_rng(0)
    refused = []
    for r in safe:
        margin, pose = r.true_start_mm - r.clearance_mm, r.start_arc_mm / robot.total_length * tip
        if pose == 0.0:  # at the clamped base the measured tip moves nothing: the gap exactly
            refused.append(0.0)
            continue
        sigma = pose / np.sqrt(looks)  # (looks,)
        if looks.size == 1:
            refused.append(float(norm.cdf(k_go[0] - margin / sigma[0])))
            continue
        # the noise summed up to each look, one normal per look: its increments are independent
        steps = rng.normal(0.0, 1.0, (draws, looks.size)) * pose * np.sqrt(np.diff(looks, prepend=0))
        mean = margin + np.cumsum(steps, axis=1) / looks
        go, out = mean - k_go * sigma >= 0.0, mean + k * sigma < 0.0
        decided = go | out
        decided[:, -1] = True  # the last look decides
        first = np.argmax(decided, axis=1)
        refused.append(float(np.mean(~go[np.arange(draws), first])))
    return round(float(np.mean(refused)), 4)


def _refusal(r: Run) -> dict:
    """A refused start (or one let move), as the JSON line lists it."""
    where = {} if r.scene_seed is None else {"scene_seed": r.scene_seed, "start": r.start}
    return {**where, "family": r.family, "plant": r.plant, "set": r.parameter_set, "refiner": r.refiner,
            "true_start_mm": round(r.true_start_mm, 3), "message": r.message}


def _wilson(num: int, den: int) -> list[float] | None:
    """The 95 % Wilson score interval of the fraction ``num / den``."""
    if den == 0:
        return None
    ci = binomtest(num, den).proportion_ci(0.95, method="wilson")
    return [round(ci.low, 4), round(ci.high, 4)]


def preflight_figures(runs: Sequence[Run], rate: float) -> dict:
    """The pre-flight's figures over the hybrid's starts ``runs`` (the module docstring)."""
    out = summarize(runs)
    fig = {key: out[key] for key in ("runs", "refused", "refused_truly_unsafe", "started_truly_unsafe",
                                     "refused_fraction_of_unsafe", "refused_fraction_of_safe")}
    # the fractions' own numerators and denominators (summarize's): the starts the pre-flight judged
    unsafe = out["refused_truly_unsafe"] + out["started_truly_unsafe"]
    fig["refused_fraction_of_unsafe_ci95"] = _wilson(out["refused_truly_unsafe"], unsafe)
    fig["refused_fraction_of_safe_ci95"] = _wilson(out["refused"] - out["refused_truly_unsafe"],
                                                   out["started"] + out["refused"] - unsafe)
    fig["refused_fraction_of_safe_by_start"] = {
        start: summarize([r for r in runs if r.start == start])["refused_fraction_of_safe"]
        for start in ("plan", "near")}
    fig["safe_by_true_margin_mm"] = _by_margin(runs)
    fig["noise_floor_refused_fraction_of_safe"] = noise_floor(runs, rate, tp.Robot.default())
    return fig


def _kept(runs: Sequence[Run]) -> float | None:
    started = [r for r in runs if r.outcome in ("started", "lost")]
    return _ratio(sum(r.min_true_mm >= r.clearance_mm for r in started), len(started))


def bench(per_family: int, n_sets: int, seed: int, rate: float = 25.0, preflight_seeds: int = 0) -> dict:
    """Every certified plan on one parameter set of each plant with each refiner (the module
    docstring); the pre-flight's figures also over the held starts of ``preflight_seeds`` more
    scene seeds (:func:`held_starts`)."""
    sets, n_plans, left_out, starts, nears = _cases(seed, per_family, n_sets, rate)
    runs = [run_one(plan, family, plant, index, params, refiner, run_seed, rate)
            for family, _, plan, plant, index, params, run_seed in starts for refiner in REFINERS]
    variants = [run_one(plan, family, plant, index, params, "mpc", run_seed, rate, variant=name)
                for family, _, plan, plant, index, params, run_seed in starts for name in VARIANTS]
    near_runs = [run_one(plan, family, plant, index, params, "mpc", run_seed, rate, scene=near)
                 for family, _, plan, plant, index, params, run_seed, near in nears]
    near_left_out = len(starts) - len(nears)
    out: dict = {"scenes_per_family": per_family, "plans": n_plans, "plans_not_certified": left_out,
                 "runs": len(runs) + len(variants) + len(near_runs), "parameter_sets": sets}
    for refiner in REFINERS:
        mine = [r for r in runs if r.refiner == refiner]
        per_plant = {p: summarize([r for r in mine if r.plant == p]) for p in sets}
        out[refiner] = {**summarize(mine),
                        "per_plant": {p: {key: v[key] for key in ("started", "kept_clearance_fraction",
                                                                  "intrusions", "refused")}
                                      for p, v in per_plant.items()},
                        "kept_per_family": {f: _kept([r for r in mine if r.family == f]) for f in FAMILIES}}
    hybrid = {(r.family, r.plant, r.parameter_set): r.min_true_mm for r in runs if r.refiner == "mpc"}
    for name in VARIANTS:
        mine = [r for r in variants if r.refiner == name]
        # per run, the default hybrid's least true gap less this one's, mm (> 0: the default kept more)
        gain = np.array([hybrid[(r.family, r.plant, r.parameter_set)] - r.min_true_mm for r in mine])
        gain = gain[np.isfinite(gain)]
        out[name] = {**summarize(mine), "kept_per_family": {f: _kept([r for r in mine if r.family == f])
                                                            for f in FAMILIES},
                     "mpc_min_true_less_this_mm": None if not gain.size else {
                         "mean": round(float(gain.mean()), 3), "min": round(float(gain.min()), 3),
                         "max": round(float(gain.max()), 3), "mpc_kept_more": int(np.sum(gain > 0)),
                         "runs": int(gain.size)}}
    out["near_start_mpc"] = {**summarize(near_runs), "scenes_not_certified": near_left_out}
    pool = [r for r in runs if r.refiner == "mpc"] + near_runs
    seeds = [seed + HELD_SEED_OFFSET + j for j in range(preflight_seeds)]
    held = [r for other in seeds for r in held_starts(other, per_family, n_sets, rate)]
    out["preflight_mpc"] = {**preflight_figures(pool + held, rate), "held_start_seeds": seeds,
                            "this_seed": preflight_figures(pool, rate),
                            "held_safe_refusals": [_refusal(r) for r in held if r.outcome == "refused"
                                                   and r.true_start_mm >= r.clearance_mm],
                            "held_unsafe_let_move": [_refusal(r) for r in held if r.outcome == "started"
                                                     and r.true_start_mm < r.clearance_mm]}
    out["refusals"] = [_refusal(r) for r in runs + near_runs if r.outcome == "refused"]
    return out


def _targets(out: dict, rate: float) -> dict:
    """Each target of :data:`TARGETS` with whether it is met (None when nothing measured it)."""
    hybrid, preflight, t = out["mpc"], out["preflight_mpc"], TARGETS
    cov = [out[r]["coverage"]["all_pairs"] for r in REFINERS]
    compute = hybrid["compute_fraction_of_period"]
    return {**t, "met": {
        "hybrid_kept": None if hybrid["kept_clearance_fraction"] is None
        else hybrid["kept_clearance_fraction"] >= t["hybrid_kept_min"],
        "hybrid_intrusions": hybrid["intrusions"] <= t["hybrid_intrusions_max"],
        "refused_unsafe": None if preflight["refused_fraction_of_unsafe"] is None
        else preflight["refused_fraction_of_unsafe"] >= t["refused_unsafe_min"],
        "refused_safe": None if preflight["refused_fraction_of_safe"] is None
        else preflight["refused_fraction_of_safe"] <= t["refused_safe_max"],
        "coverage": None if None in cov else min(cov) >= t["coverage_min"],
        "hybrid_mean_compute": None if compute is None or rate != 25.0
        else compute["mean"] <= t["hybrid_mean_fraction_max_25hz"]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 scene per family, 1 parameter set per plant")
    ap.add_argument("--scenes", type=int, default=None, help="scenes per family (default 3; --quick 1)")
    ap.add_argument("--sets", type=int, default=None, help="parameter sets per plant (default 3; --quick 1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scenes and parameter sets (default 0)")
    ap.add_argument("--rate", type=float, default=25.0, help="control rate, Hz (default 25)")
    ap.add_argument("--preflight-seeds", type=int, default=None,
                    help=f"the pre-flight's figures also over the held starts of this many more scene seeds, "
                         f"seed + {HELD_SEED_OFFSET} on (default 20; --quick 0)")
    args = ap.parse_args()
    per_family = args.scenes if args.scenes is not None else (1 if args.quick else 3)
    n_sets = args.sets if args.sets is not None else (1 if args.quick else 3)
    held = args.preflight_seeds if args.preflight_seeds is not None else (0 if args.quick else 20)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    out = {"bench": "safety", "quick": args.quick, "seed": args.seed, "rate_hz": args.rate,
           **bench(per_family, n_sets, args.seed, args.rate, held)}
    out["targets"] = _targets(out, args.rate)
    out.update(wall_s=round(time.perf_counter() - t0, 1),
               load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)], cpus=os.cpu_count())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
