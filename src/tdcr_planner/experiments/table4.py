"""Table 4 and Figures 9-10: UKF shape estimation against the simulated friction robot.

Protocol (the paper's, on the simulated robot of :mod:`tdcr_planner.sim`):
43 configurations spread over the workspace (theta in [0.1, 0.9] bend_max,
phi and z_T uniform), visited one after the other. Each is approached through
a random intermediate configuration, so that the friction state (loading or
unloading) at arrival depends on the path; the robot then holds the target for
0.4 s. The UKF runs every 40 ms cycle throughout, from the tracker's tip pose
(0.5 mm noise) and the encoders. At the end of each hold, 6 observation points
at arc lengths ``i L / 6`` (i = 1..6, the last one the tip) are compared with
the true backbone, for the UKF estimate and for the constant-curvature model
of the encoders.

Metrics (per method): per-configuration error = mean over the 6 points of the
Euclidean error; MinE and MaxE are the smallest and largest of those; MAE the
mean of all point errors; RMSE the root mean square of all point errors;
RMSE/length in percent of the manipulator length.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..campaign.engine import Engine
from ..errors import InputError
from ..estimation.calibrated_model import CalibratedEstimator, ShapeModel
from ..estimation.csvlog import observation_arc_lengths, write_experiment_log
from ..estimation.ukf import ShapeEstimator
from ..io.feedback import Feedback
from ..io.files import atomic_write_text, write_json
from ..io.wording import plural
from ..link.sim import SimLink
from ..model.robot import Robot
from . import reports_progress

__all__ = ["run", "OUTPUTS", "measure", "run_id", "record_calibration_log"]

#: The files :func:`run` writes into its folder (globs; ``reproduce`` refuses a folder holding them).
OUTPUTS = ("table4.md", "table4.json", "fig9.png", "fig10.png")

PAPER = {"MinE_mm": 1.20, "MaxE_mm": 2.64, "MAE_mm": 1.90, "RMSE_mm": 1.94, "RMSE_percent": 1.18,
         "ukf_step_ms": 3.7}
CONFIGURATIONS = 43
QUICK_CONFIGURATIONS = 12
HOLD_CYCLES = 10
OBSERVATION_POINTS = 6
#: The calibration run of the calibrated estimator: its seed (no evaluated seed is this one) and length.
CALIBRATION_SEED = 1000
CALIBRATION_CONFIGURATIONS = 30
#: Body markers of the calibration run, mm from the start of segment 1 (the last near the tip).
MARKER_ARC_LENGTHS = (25.0, 50.0, 75.0, 110.0, 135.0, 160.0)


def _random_configuration(robot, rng) -> np.ndarray:
    th = rng.uniform(0.1, 0.9, 2) * robot.bend_max
    ph = rng.uniform(-np.pi, np.pi, 2)
    return np.array([th[0], ph[0], th[1], ph[1], rng.uniform(robot.z_min, robot.z_max)])


def run_id(robot: Robot, seed: int, plant: str | None = None) -> str:
    """The id of one protocol run: plant model, its parameters and the seed (what a calibration records)."""
    from ..sim.models import plant_model

    params = ",".join(f"{k}={v}" for k, v in sorted(robot.plant.items()) if k != "model")
    return f"{plant_model(robot, plant)}[{params}]/seed={seed}"


def measure(robot: Robot, n_configurations: int, seed: int,
            progress: Callable[[float, str], None] | None = None, plant: str | None = None,
            shape_model: ShapeModel | None = None, markers: ArrayLike | None = None,
            **estimator: Any) -> dict:
    """Run the protocol once; arrays of point errors and the shapes at each hold's end.

    ``plant`` names the simulated robot (:func:`tdcr_planner.sim.make_plant`; default: the
    robot's, else the friction robot). ``estimator`` keywords go to :class:`ShapeEstimator`
    (default: the paper's Q, R). With ``shape_model`` a calibrated estimator runs beside the
    paper's on the same measurements; a model calibrated on this very run (its
    :func:`run_id` among ``shape_model.calibration_runs``) is refused, so an evaluation is
    held out by construction. With ``markers`` (arc lengths, mm) every cycle is also recorded
    as a calibration log, the markers measured with the tracker's noise.

    Returns
    -------
    dict with ``ukf_errors``, ``cc_errors`` (and ``cal_errors``) (n, 6) mm; ``true``, ``ukf``,
    ``cc`` (``cal``) (n, 6, 3) mm; ``dense_true``, ``dense_ukf``, ``dense_cc`` (n, 40, 3) mm;
    ``configurations`` (n, 5); ``friction_state`` (n, 2) the plant's mobilised
    friction per segment at the measurement (+1 loading, -1 unloading);
    ``ukf_step_ms`` (``cal_step_ms``) mean time of one predict + update; ``cycles``; ``run_id``;
    with ``markers``, ``log``: ``t`` (c,), ``encoders`` (c, 5), ``tips`` (c, 6, NaN when
    missing), ``markers`` (c, K, 3) mm.
    """
    rid = run_id(robot, seed, plant)
    if shape_model is not None and rid in shape_model.calibration_runs:
        raise InputError(f"run {rid} is one the shape model was calibrated on: evaluate on another run")
    rng = np.random.default_rng(seed)
    link = SimLink(robot, rng=rng.spawn(1)[0], model=plant)
    estimators: dict[str, ShapeEstimator] = {"ukf": ShapeEstimator(robot, **estimator)}
    if shape_model is not None:
        estimators["cal"] = CalibratedEstimator(robot, shape_model, **estimator)
    fb = link.open()
    s_obs = observation_arc_lengths(robot, OBSERVATION_POINTS)
    s_dense = np.linspace(0.0, robot.total_length, 40)
    s_markers = None if markers is None else np.asarray(markers, dtype=float)
    run = _Cycles(link, fb, estimators, s_markers, rng.spawn(1)[0])
    out: dict[str, list] = {k: [] for k in ("cc_errors", "true", "cc", "dense_true", "dense_cc")}
    for name in estimators:
        out.update({f"{name}_errors": [], name: [], f"dense_{name}": []})
    configs, friction = [], []

    for i in range(n_configurations):
        q = _random_configuration(robot, rng)
        target = robot.clip_actuation(robot.to_actuation(q))
        run.go_to(robot.clip_actuation(robot.to_actuation(_random_configuration(robot, rng))))
        run.go_to(target)
        for _ in range(HOLD_CYCLES):
            run.cycle(target)
        q_cc = robot.to_configuration(run.fb.encoders)
        for s, suffix in ((s_obs, ""), (s_dense, "dense_")):
            out[suffix + "true"].append(link.plant.backbone(s))
            out[suffix + "cc"].append(robot.body_points(q_cc, s))
            for name, est in estimators.items():
                out[suffix + name].append(est.backbone(s))
        for name in ("cc", *estimators):
            out[f"{name}_errors"].append(np.linalg.norm(out[name][-1] - out["true"][-1], axis=1))
        configs.append(q)
        friction.append(link.plant.friction_state)
        if progress is not None:
            progress((i + 1) / n_configurations, f"configuration {i + 1}/{n_configurations}")
    result: dict[str, Any] = {k: np.array(v) for k, v in out.items() if v}
    result.update(configurations=np.array(configs), friction_state=np.array(friction), cycles=run.cycles,
                  run_id=rid)
    result.update({f"{name}_step_ms": 1e3 * run.times[name] / run.cycles for name in estimators})
    if s_markers is not None:
        result["log"] = {k: np.array(v) for k, v in run.record.items()}
    return result


class _Cycles:
    """One :func:`measure` run's control cycles: the simulated robot, the estimators, the marker record."""

    def __init__(self, link: SimLink, fb: Feedback, estimators: dict[str, ShapeEstimator],
                 s_markers: np.ndarray | None, marker_rng: np.random.Generator) -> None:
        self.link, self.fb, self.estimators = link, fb, estimators
        self.s_markers, self.marker_rng = s_markers, marker_rng
        self.sigma = link.sensors.params.mocap_sigma_mm
        self.record: dict[str, list] = {"t": [], "encoders": [], "tips": [], "markers": []}
        self.times = dict.fromkeys(estimators, 0.0)
        self.cycles = 0

    def cycle(self, target: np.ndarray) -> None:
        """Send ``target`` (5,) mm, read the feedback, step every estimator (timed), record the markers."""
        link = self.link
        link.send(target)
        self.fb = fb = link.receive()
        z = None if fb.tip_position is None else np.concatenate([fb.tip_position, fb.tip_direction])
        for name, est in self.estimators.items():
            t0 = time.perf_counter()
            est.predict()
            est.update(z, fb.encoders)
            self.times[name] += time.perf_counter() - t0
        if self.s_markers is not None:
            self.record["t"].append(self.cycles * link.period)
            self.record["encoders"].append(fb.encoders)
            self.record["tips"].append(np.full(6, np.nan) if z is None else z)
            true = link.plant.backbone(self.s_markers)
            self.record["markers"].append(true + self.sigma * self.marker_rng.standard_normal(true.shape))
        self.cycles += 1

    def go_to(self, q_a: np.ndarray) -> None:
        """Cycle towards ``q_a`` (5,) mm until the robot is there (rate limited)."""
        for _ in range(1000):  # reach the target (rate limited), bounded in case of limits
            self.cycle(q_a)
            if np.allclose(self.link.plant.q_a, q_a, atol=1e-9):
                break


def record_calibration_log(robot: Robot, path: str | Path, arc_lengths: ArrayLike, n_configurations: int,
                           seed: int, plant: str | None = None) -> tuple[Path, str]:
    """Run the protocol with body markers and write it as a calibration log; (path, the run's id).

    What a motion-capture session on a real robot records, from the simulated one: the
    experiment log (encoders, tracked tip) plus markers at ``arc_lengths`` (mm), measured with
    the tracker's noise (:func:`measure`).
    """
    log = measure(robot, n_configurations, seed, plant=plant, markers=arc_lengths)
    rec = log["log"]
    return write_experiment_log(path, rec["t"], rec["encoders"], rec["tips"], rec["markers"]), log["run_id"]


def _metrics(errors: np.ndarray, length: float) -> dict:
    per_config = errors.mean(axis=1)
    rmse = float(np.sqrt(np.mean(errors**2)))
    return {"MinE_mm": float(per_config.min()), "MaxE_mm": float(per_config.max()),
            "MAE_mm": float(errors.mean()), "RMSE_mm": rmse, "RMSE_percent": 100 * rmse / length,
            "MAE_percent": 100 * float(errors.mean()) / length}


def _measure_seed(job: tuple[int, int, str | None, ShapeModel | None]) -> dict:
    """:func:`measure` of (configurations, seed, plant, shape model) on the default robot, for an engine."""
    n, seed, plant, model = job
    return measure(Robot.default(), n, seed, plant=plant, shape_model=model)


def calibrate_on_run(robot: Robot, n_configurations: int, seed: int, plant: str | None = None,
                     arc_lengths: ArrayLike = MARKER_ARC_LENGTHS) -> ShapeModel:
    """The calibrated shape model of one protocol run with markers (its :func:`run_id` recorded)."""
    from ..estimation.calibration import CalibrationLog, fit_shape_model

    data = measure(robot, n_configurations, seed, plant=plant, markers=arc_lengths)
    rec = data["log"]
    log = CalibrationLog(np.arange(len(rec["t"])), rec["t"], rec["encoders"], rec["tips"], rec["markers"],
                         np.asarray(arc_lengths, dtype=float), [])
    return fit_shape_model(robot, log, runs=[data["run_id"]])


@reports_progress("table4")
def run(out_dir: Path, runs: int | None, quick: bool, progress: Callable[[float, str], None],
        engine: Engine | None = None, plant: str | None = None) -> dict:
    """Reproduce Table 4 into out_dir (table4.md, table4.json, fig9.png, fig10.png).

    ``runs`` is the number of independent seeds (robot scatter, noise and
    configurations), pooled; default 1. The seeds run on ``engine`` (default:
    in this process), with the same estimates wherever they run. ``plant``
    names the simulated robot (default friction). The calibrated estimator is
    calibrated on its own run first (seed :data:`CALIBRATION_SEED`, another
    trajectory, robot scatter and noise than every evaluated seed).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = Robot.default()
    n = QUICK_CONFIGURATIONS if quick else CONFIGURATIONS
    seeds = list(range(runs or 1))
    progress(0.0, "calibration run")
    model = calibrate_on_run(robot, QUICK_CONFIGURATIONS if quick else CALIBRATION_CONFIGURATIONS,
                             CALIBRATION_SEED, plant)
    parts = (engine or Engine(workers=1)).map(_measure_seed, [(n, seed, plant, model) for seed in seeds],
                                              progress)
    data = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]
            if isinstance(parts[0][key], np.ndarray)}
    L = robot.total_length
    ukf, cc = _metrics(data["ukf_errors"], L), _metrics(data["cc_errors"], L)
    cal = _metrics(data["cal_errors"], L)
    ratio = cc["MAE_mm"] / ukf["MAE_mm"]
    step_ms = float(np.mean([p["ukf_step_ms"] for p in parts]))
    cal_step_ms = float(np.mean([p["cal_step_ms"] for p in parts]))
    cc_tip = data["cc_errors"][:, -1]
    meets = ukf["MAE_percent"] <= 1.2 and ratio >= 3.0
    name = plant or "friction"
    verdict = (f"On the simulated {name} robot the UKF estimate has MAE {ukf['MAE_mm']:.2f} mm "
               f"({ukf['MAE_percent']:.2f} % of the {L:g} mm length; paper 1.90 mm on hardware), "
               f"{ratio:.1f}x lower than the constant-curvature model's {cc['MAE_mm']:.2f} mm: "
               + ("both targets (<= 1.2 %, >= 3x) are met." if meets else "the targets (<= 1.2 %, >= 3x) "
                  "are not both met."))
    summary = {
        "format": "tdcr-table4", "version": 1, "plant": name,
        "configurations": int(data["ukf_errors"].shape[0]), "seeds": seeds, "quick": quick,
        "observation_arc_lengths_mm": observation_arc_lengths(robot, OBSERVATION_POINTS),
        "paper": PAPER, "ukf": ukf, "constant_curvature": cc, "mae_ratio_cc_over_ukf": ratio,
        "ukf_step_ms": step_ms, "calibrated": cal, "calibrated_step_ms": cal_step_ms,
        "mae_ratio_ukf_over_calibrated": ukf["MAE_mm"] / cal["MAE_mm"],
        "calibration": {"run": model.calibration_runs, "configurations": model.calibration["rows"],
                        "marker_arc_lengths_mm": model.calibration["marker_arc_lengths_mm"],
                        "prior_degree": model.degree,
                        "prior_cv_rmse_mm": model.calibration["prior_cv_rmse_mm"]},
        "per_point_MAE_mm": {"constant_curvature": data["cc_errors"].mean(axis=0),
                             "ukf": data["ukf_errors"].mean(axis=0),
                             "calibrated": data["cal_errors"].mean(axis=0)},
        "arrivals_loading_fraction": float(np.mean(data["friction_state"] > 0)),
        "cc_tip_error_percent": {"mean": 100 * float(cc_tip.mean()) / L,
                                 "max": 100 * float(cc_tip.max()) / L},
        "targets": {"MAE_percent_max": 1.2, "ratio_min": 3.0, "met": meets},
        "verdict": verdict, "outcome": "targets met" if meets else "targets not both met",
        **({"quick_settings": quick_settings(len(seeds))} if quick else {}),
    }
    write_json(out_dir / "table4.json", {**summary, "ukf_errors_mm": data["ukf_errors"],
                                         "cc_errors_mm": data["cc_errors"],
                                         "cal_errors_mm": data["cal_errors"],
                                         "configurations_q": data["configurations"]})
    atomic_write_text(out_dir / "table4.md", _markdown(summary))
    _figure9(out_dir / "fig9.png", data)
    _figure10(out_dir / "fig10.png", robot, data)
    progress(1.0, "done")
    return {k: summary[k] for k in ("plant", "configurations", "paper", "ukf", "constant_curvature",
                                    "mae_ratio_cc_over_ukf", "ukf_step_ms", "calibrated",
                                    "calibrated_step_ms", "mae_ratio_ukf_over_calibrated", "verdict",
                                    "outcome", "quick_settings") if k in summary}


def quick_settings(seeds: int) -> str:
    """What ``--quick`` changes, in words."""
    return (f"{plural(QUICK_CONFIGURATIONS, 'configuration')} per seed (full: {CONFIGURATIONS}), "
            f"{plural(seeds, 'seed')}")


def _markdown(s: dict) -> str:
    rows = [("MinE (mm)", "MinE_mm"), ("MaxE (mm)", "MaxE_mm"), ("MAE (mm)", "MAE_mm"),
            ("RMSE (mm)", "RMSE_mm"), ("RMSE / length (%)", "RMSE_percent")]
    lines = [
        "# Table 4: shape estimation accuracy",
        "",
        f"{plural(s['configurations'], 'configuration')} of the simulated {s['plant']} robot "
        f"({plural(len(s['seeds']), 'seed')}: {', '.join(map(str, s['seeds']))}), "
        "6 observation points at i L / 6, i = 1..6. The paper measured a real robot; ours is simulated."
        + (f" Quick mode (`--quick`): {s['quick_settings']}." if s["quick"] else ""),
        "",
        "| metric | paper (UKF, hardware) | ours: UKF | ours: constant curvature | ours: calibrated |",
        "|---|---|---|---|---|",
    ]
    for label, key in rows:
        ours, cc, cal = s["ukf"][key], s["constant_curvature"][key], s["calibrated"][key]
        lines.append(f"| {label} | {s['paper'][key]:.2f} | {ours:.2f} | {cc:.2f} | {cal:.2f} |")
    lines += [
        f"| UKF step (ms) | {PAPER['ukf_step_ms']:.1f} | {s['ukf_step_ms']:.2f} | - "
        f"| {s['calibrated_step_ms']:.2f} |",
        "",
        f"MAE ratio constant curvature / UKF: {s['mae_ratio_cc_over_ukf']:.2f} (target >= 3). "
        f"Constant-curvature tip error: mean {s['cc_tip_error_percent']['mean']:.2f} %, "
        f"max {s['cc_tip_error_percent']['max']:.2f} % of the length. "
        f"{100 * s['arrivals_loading_fraction']:.0f} % of the segment arrivals were loading "
        "(the rest unloading), so both friction branches are measured.",
        "",
        f"**Verdict.** {s['verdict']}",
        "",
        f"Calibrated estimator (`tdcr-planner calibrate`, cubic-bending model): calibrated on run "
        f"{', '.join(s['calibration']['run'])} ({s['calibration']['configurations']} rows, markers at "
        f"{s['calibration']['marker_arc_lengths_mm']} mm), which no evaluated seed is; MAE "
        f"{s['calibrated']['MAE_mm']:.2f} mm ({s['calibrated']['MAE_percent']:.2f} %), "
        f"{s['mae_ratio_ukf_over_calibrated']:.2f}x lower than the paper's UKF.",
        "",
        "Figures: `fig9.png` (error per observation point and per configuration), "
        "`fig10.png` (true vs estimated shapes).",
    ]
    return "\n".join(lines) + "\n"


def _figure9(path: Path, data: dict) -> None:
    from ..viz.figures import plt, save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    idx = np.arange(1, data["ukf_errors"].shape[1] + 1)
    # The calibrated estimator's bars only where measure() ran one (a model was given).
    named = (("ukf", "UKF"), ("cc", "constant curvature"), ("cal", "calibrated"))
    methods = [(key, label) for key, label in named if f"{key}_errors" in data]
    width = 0.8 / len(methods)
    for j, (key, label) in enumerate(methods):
        offset = width * (j - (len(methods) - 1) / 2)
        a.bar(idx + offset, data[f"{key}_errors"].mean(axis=0), width, label=label)
    a.set_xlabel("observation point (base to tip)")
    a.set_ylabel("mean error (mm)")
    a.set_title("per observation point")
    a.legend()
    cfg = np.arange(1, data["ukf_errors"].shape[0] + 1)
    for (key, label), marker in zip(methods, "os^"[:len(methods)], strict=True):
        b.plot(cfg, data[f"{key}_errors"].mean(axis=1), f"{marker}-", ms=3, label=label)
    b.set_xlabel("configuration")
    b.set_ylabel("mean error over the 6 points (mm)")
    b.set_title("per configuration")
    b.legend()
    # The paper's Figure 9 has a third panel (9a, its measurement set-up): ours are its panels b and c.
    fig.suptitle("Figure 9 (the paper's panels b and c): shape-estimation error")
    save_figure(fig, path)


def _figure10(path: Path, robot: Robot, data: dict) -> None:
    from ..viz.figures import save_figure
    from ..viz.robot3d import new_axes, set_equal_aspect

    order = np.argsort(data["ukf_errors"].mean(axis=1))
    picks = order[np.linspace(0, len(order) - 1, min(5, len(order))).astype(int)]
    fig, ax = new_axes((8, 7))
    for j, i in enumerate(picks):
        c = f"C{j}"
        ax.plot(*data["dense_true"][i].T, color=c, lw=3, alpha=0.45,
                label="true" if j == 0 else None)
        ax.plot(*data["dense_ukf"][i].T, color=c, lw=1.2, label="UKF estimate" if j == 0 else None)
        ax.plot(*data["dense_cc"][i].T, color=c, lw=1, ls=":", label="constant curvature" if j == 0 else None)
        ax.scatter(*data["true"][i].T, color="k", s=10, label="observation points (true)" if j == 0 else None)
    shown = data["dense_true"][picks].reshape(-1, 3)
    set_equal_aspect(ax, np.concatenate([shown, [[0, 0, robot.base_length]]]))
    ax.set_title(f"Figure 10: true vs estimated shapes, {len(picks)} configurations (one colour each,\n"
                 "best to worst UKF error): true (thick), UKF (solid), constant curvature (dotted)",
                 fontsize=10)
    ax.legend(loc="upper left")
    save_figure(fig, path, tight=False)
