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

from ..campaign.engine import Engine
from ..estimation.csvlog import observation_arc_lengths
from ..estimation.ukf import ShapeEstimator
from ..io import atomic_write_text, write_json
from ..link.sim import SimLink
from ..robot import Robot
from ..wording import plural

__all__ = ["run", "measure"]

PAPER = {"MinE_mm": 1.20, "MaxE_mm": 2.64, "MAE_mm": 1.90, "RMSE_mm": 1.94, "RMSE_percent": 1.18,
         "ukf_step_ms": 3.7}
CONFIGURATIONS = 43
QUICK_CONFIGURATIONS = 12
HOLD_CYCLES = 10
OBSERVATION_POINTS = 6


def _random_configuration(robot, rng) -> np.ndarray:
    th = rng.uniform(0.1, 0.9, 2) * robot.bend_max
    ph = rng.uniform(-np.pi, np.pi, 2)
    return np.array([th[0], ph[0], th[1], ph[1], rng.uniform(robot.z_min, robot.z_max)])


def measure(robot: Robot, n_configurations: int, seed: int,
            progress: Callable[[float, str], None] | None = None, plant: str | None = None,
            **estimator: Any) -> dict:
    """Run the protocol once; arrays of point errors and the shapes at each hold's end.

    ``plant`` names the simulated robot (:func:`tdcr_planner.sim.make_plant`; default: the
    robot's, else the friction robot). ``estimator`` keywords go to :class:`ShapeEstimator`
    (default: the paper's Q, R).

    Returns
    -------
    dict with ``ukf_errors``, ``cc_errors`` (n, 6) mm; ``true``, ``ukf``, ``cc``
    (n, 6, 3) mm; ``dense_true``, ``dense_ukf``, ``dense_cc`` (n, 40, 3) mm;
    ``configurations`` (n, 5); ``friction_state`` (n, 2) the plant's mobilised
    friction per segment at the measurement (+1 loading, -1 unloading);
    ``ukf_step_ms`` mean time of one predict + update; ``cycles``.
    """
    rng = np.random.default_rng(seed)
    link = SimLink(robot, rng=rng.spawn(1)[0], model=plant)
    est = ShapeEstimator(robot, **estimator)
    fb = link.open()
    s_obs = observation_arc_lengths(robot, OBSERVATION_POINTS)
    s_dense = np.linspace(0.0, robot.total_length, 40)
    keys = ("ukf_errors", "cc_errors", "true", "ukf", "cc", "dense_true", "dense_ukf", "dense_cc")
    out: dict[str, list] = {k: [] for k in keys}
    configs, friction, ukf_time, cycles = [], [], 0.0, 0

    def cycle(target):
        nonlocal fb, ukf_time, cycles
        link.send(target)
        fb = link.receive()
        z = None if fb.tip_position is None else np.concatenate([fb.tip_position, fb.tip_direction])
        t0 = time.perf_counter()
        est.predict()
        est.update(z, fb.encoders)
        ukf_time += time.perf_counter() - t0
        cycles += 1

    def go_to(q_a):
        for _ in range(1000):  # reach the target (rate limited), bounded in case of limits
            cycle(q_a)
            if np.allclose(link.plant.q_a, q_a, atol=1e-9):
                break

    for i in range(n_configurations):
        q = _random_configuration(robot, rng)
        target = robot.clip_actuation(robot.to_actuation(q))
        go_to(robot.clip_actuation(robot.to_actuation(_random_configuration(robot, rng))))
        go_to(target)
        for _ in range(HOLD_CYCLES):
            cycle(target)
        q_cc = robot.to_configuration(fb.encoders)
        for s, suffix in ((s_obs, ""), (s_dense, "dense_")):
            true = link.plant.backbone(s)
            out[suffix + "true"].append(true)
            out[suffix + "ukf"].append(est.backbone(s))
            out[suffix + "cc"].append(robot.body_points(q_cc, s))
        out["ukf_errors"].append(np.linalg.norm(out["ukf"][-1] - out["true"][-1], axis=1))
        out["cc_errors"].append(np.linalg.norm(out["cc"][-1] - out["true"][-1], axis=1))
        configs.append(q)
        friction.append(link.plant.friction_state)
        if progress is not None:
            progress((i + 1) / n_configurations, f"configuration {i + 1}/{n_configurations}")
    result: dict[str, Any] = {k: np.array(v) for k, v in out.items()}
    result.update(configurations=np.array(configs), friction_state=np.array(friction),
                  ukf_step_ms=1e3 * ukf_time / cycles, cycles=cycles)
    return result


def _metrics(errors: np.ndarray, length: float) -> dict:
    per_config = errors.mean(axis=1)
    rmse = float(np.sqrt(np.mean(errors**2)))
    return {"MinE_mm": float(per_config.min()), "MaxE_mm": float(per_config.max()),
            "MAE_mm": float(errors.mean()), "RMSE_mm": rmse, "RMSE_percent": 100 * rmse / length,
            "MAE_percent": 100 * float(errors.mean()) / length}


def _measure_seed(job: tuple[int, int, str | None]) -> dict:
    """:func:`measure` of (configurations, seed, plant) on the default robot, for an engine to run it."""
    n, seed, plant = job
    return measure(Robot.default(), n, seed, plant=plant)


def run(out_dir: Path, runs: int | None, quick: bool, progress: Callable[[float, str], None],
        engine: Engine | None = None, plant: str | None = None) -> dict:
    """Reproduce Table 4 into out_dir (table4.md, table4.json, fig9.png, fig10.png).

    ``runs`` is the number of independent seeds (robot scatter, noise and
    configurations), pooled; default 1. The seeds run on ``engine`` (default:
    in this process), with the same estimates wherever they run. ``plant``
    names the simulated robot (default friction).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = Robot.default()
    n = QUICK_CONFIGURATIONS if quick else CONFIGURATIONS
    seeds = list(range(runs or 1))
    parts = (engine or Engine(workers=1)).map(_measure_seed, [(n, seed, plant) for seed in seeds], progress)
    data = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]
            if isinstance(parts[0][key], np.ndarray)}
    L = robot.total_length
    ukf, cc = _metrics(data["ukf_errors"], L), _metrics(data["cc_errors"], L)
    ratio = cc["MAE_mm"] / ukf["MAE_mm"]
    step_ms = float(np.mean([p["ukf_step_ms"] for p in parts]))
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
        "ukf_step_ms": step_ms,
        "arrivals_loading_fraction": float(np.mean(data["friction_state"] > 0)),
        "cc_tip_error_percent": {"mean": 100 * float(cc_tip.mean()) / L,
                                 "max": 100 * float(cc_tip.max()) / L},
        "targets": {"MAE_percent_max": 1.2, "ratio_min": 3.0, "met": meets},
        "verdict": verdict, "outcome": "targets met" if meets else "targets not both met",
        **({"quick_settings": quick_settings(len(seeds))} if quick else {}),
    }
    write_json(out_dir / "table4.json", {**summary, "ukf_errors_mm": data["ukf_errors"],
                                         "cc_errors_mm": data["cc_errors"],
                                         "configurations_q": data["configurations"]})
    atomic_write_text(out_dir / "table4.md", _markdown(summary))
    _figure9(out_dir / "fig9.png", data)
    _figure10(out_dir / "fig10.png", robot, data)
    progress(1.0, "done")
    return {k: summary[k] for k in ("plant", "configurations", "paper", "ukf", "constant_curvature",
                                    "mae_ratio_cc_over_ukf", "ukf_step_ms", "verdict", "outcome",
                                    "quick_settings") if k in summary}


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
        "| metric | paper (UKF, hardware) | ours: UKF | ours: constant curvature |",
        "|---|---|---|---|",
    ]
    for label, key in rows:
        ours, cc = s["ukf"][key], s["constant_curvature"][key]
        lines.append(f"| {label} | {s['paper'][key]:.2f} | {ours:.2f} | {cc:.2f} |")
    lines += [
        f"| UKF step (ms) | {PAPER['ukf_step_ms']:.1f} | {s['ukf_step_ms']:.2f} | - |",
        "",
        f"MAE ratio constant curvature / UKF: {s['mae_ratio_cc_over_ukf']:.2f} (target >= 3). "
        f"Constant-curvature tip error: mean {s['cc_tip_error_percent']['mean']:.2f} %, "
        f"max {s['cc_tip_error_percent']['max']:.2f} % of the length. "
        f"{100 * s['arrivals_loading_fraction']:.0f} % of the segment arrivals were loading "
        "(the rest unloading), so both friction branches are measured.",
        "",
        f"**Verdict.** {s['verdict']}",
        "",
        "Figures: `fig9.png` (error per observation point and per configuration), "
        "`fig10.png` (true vs estimated shapes).",
    ]
    return "\n".join(lines) + "\n"


def _figure9(path: Path, data: dict) -> None:
    from ..viz.figures import plt, save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    idx = np.arange(1, data["ukf_errors"].shape[1] + 1)
    a.bar(idx - 0.2, data["ukf_errors"].mean(axis=0), 0.4, label="UKF")
    a.bar(idx + 0.2, data["cc_errors"].mean(axis=0), 0.4, label="constant curvature")
    a.set_xlabel("observation point (base to tip)")
    a.set_ylabel("mean error (mm)")
    a.set_title("per observation point")
    a.legend()
    cfg = np.arange(1, data["ukf_errors"].shape[0] + 1)
    b.plot(cfg, data["ukf_errors"].mean(axis=1), "o-", ms=3, label="UKF")
    b.plot(cfg, data["cc_errors"].mean(axis=1), "s-", ms=3, label="constant curvature")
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
