"""Table 5 and Figures 11, 13, 14: collision avoidance on the friction robot, four methods.

Protocol (the paper's section 6.3.3 on the simulated friction robot of
:mod:`tdcr_planner.sim` instead of hardware): scene ``case3`` (five spheres),
the default robot. Per seed: a W-Space RRT* plan and a CoDE plan of the scene
(planner seeded with it), and one simulated robot (stiffness scatter and
sensor noise seeded with it) on which every method runs from the plan's start:

* ``rrtstar_open_loop``: the RRT* plan's actuation sent as planned;
* ``code_open_loop``: the CoDE plan without refinement;
* ``hybrid``: the CoDE plan with the UKF and the MPC/SQP refiner (the paper's framework);
* ``nsp``: the CoDE plan's tip path tracked by the NSP baseline (eq. 45).

The loop runs at 25 Hz with the UKF in every method (it drives the logged
estimated clearance; the open-loop methods ignore it). A method *collided*
when the true body entered an obstacle (gap < 0) in any cycle; *intruded* is
the number of distinct obstacles it entered (the paper's "zones").
The hybrid is also run on every built-in scene (one CoDE plan each) against
the same open-loop and NSP baselines.

Outputs in ``out_dir``: ``table5.md``, ``table5.json``, one CSV run log per
run, ``fig11.png`` (compute time per cycle of the hybrid), ``fig13.png``
(planned vs actual tip and mid paths and the actuation of the hybrid),
``fig14.png`` (minimum true gap per method over time), all from the first seed.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..campaign.engine import Engine
from ..io.files import atomic_write_text, write_json
from ..io.runlog import read_run_log
from ..io.wording import plural
from ..model.robot import Robot
from ..pipeline import SimulationSettings, UncertifiedMotionWarning, simulate
from ..planning.plan import Plan
from ..world.scene import BUILTIN_SCENES, load_scene
from . import reports_progress

__all__ = ["run", "OUTPUTS", "PIPELINES", "PAPER"]

#: The files :func:`run` writes into its folder (globs; ``reproduce`` refuses a folder holding them):
#: its Markdown, JSON, figures and one run log (CSV and ``.meta.json``) per scene, seed and method.
OUTPUTS = ("table5.md", "table5.json", "fig11.png", "fig13.png", "fig14.png", "*_seed*_*.csv",
           "*_seed*_*.meta.json")

#: The compared pipelines: label -> (planning method, controller name) of the protocol.
PIPELINES = {"rrtstar_open_loop": ("rrtstar", "none"), "code_open_loop": ("code", "none"),
             "hybrid": ("code", "mpc"), "nsp": ("code", "nsp")}
LABELS = {"rrtstar_open_loop": "W-Space RRT* (open loop)", "code_open_loop": "CoDE without refinement",
          "hybrid": "Hybrid: CoDE + UKF + MPC/SQP", "nsp": "NSP (CoDE tip path)"}
#: Paper Table 5 (and Fig. 14 for NSP, which collided; its zone count is not given).
PAPER = {"rrtstar_open_loop": {"collided": True, "intruded": 2},
         "code_open_loop": {"collided": True, "intruded": 1},
         "hybrid": {"collided": False, "intruded": 0},
         "nsp": {"collided": True, "intruded": None}}
#: RRT*'s time budget, s, and the quick mode's settings.
RRT_BUDGET_S = 10.0
QUICK_RRT_BUDGET_S = 3.0
QUICK_CODE_ITERATIONS = 60


def _plans(job: tuple[str, int, bool, tuple[str, ...]]) -> dict:
    """The plans of one (scene name, seed, quick, methods) job, default robot; an engine runs it anywhere."""
    from ..planning.planner import plan

    name, seed, quick, methods = job
    robot, scene = Robot.default(), load_scene(name)
    out = {}
    if "code" in methods:
        quick_options: dict[str, Any] = {"maxiter": QUICK_CODE_ITERATIONS} if quick else {}
        out["code"] = plan(robot, scene, "code", rng=seed, preset="paper", progress=None, **quick_options)
    if "rrtstar" in methods:
        budget = QUICK_RRT_BUDGET_S if quick else RRT_BUDGET_S
        out["rrtstar"] = plan(robot, scene, "rrtstar", rng=seed, time_budget_s=budget, progress=None)
    return out


def _run_one(plan: Plan, controller: str, seed: int, log_path: Path, plant: str | None = None) -> dict:
    # The paper's experiment runs plans that are not collision-free on purpose (the open-loop
    # baselines collide): forced, and their warning is this table's subject, not noise. Each run
    # goes to the plan's end as the paper's did (no stop when a clearance cannot be kept), so that
    # every method's row counts the same runs.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UncertifiedMotionWarning)
        res = simulate(plan, refiner=controller, seed=seed, log=log_path, force=True,
                       settings=SimulationSettings(plant=plant, recover_s=None, progress=None))
    s = {k: v for k, v in res.summary().to_dict().items()
         if k not in ("plan_certified_clearance_mm", "reference_certified_clearance_mm")}
    s["intruded_count"] = len(res.intruded)
    s["plan_min_clearance_mm"] = float(plan.metrics.min_clearance_mm)
    s["plan_collision_free"] = bool(plan.metrics.collision_free)
    s["plan_valid"] = plan.ok
    s["plan_note"] = plan.failure_reason or ""
    s["log"] = log_path.name
    return s


@reports_progress("table5")
def run(out_dir: Path, runs: int | None, quick: bool, progress: Callable[[float, str], None],
        engine: Engine | None = None, plant: str | None = None) -> dict:
    """Reproduce Table 5 into out_dir; ``runs`` seeds (default 1), pooled per method.

    The plans are made on ``engine`` (default: in this process), the same
    wherever they are made but RRT*'s (a wall-clock budget); the closed loops
    run here, where their logs are written. ``plant`` names the simulated robot
    (:func:`tdcr_planner.sim.make_plant`; default friction).
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = load_scene("case3")
    seeds = list(range(runs or 1))
    other_scenes = [s for s in BUILTIN_SCENES if s != "case3"]
    steps = len(seeds) * 5 + len(other_scenes) * 4
    done = 0

    def tick(text):
        nonlocal done
        done += 1
        progress(min(done / steps, 0.99), text)

    jobs: list[tuple[str, int, bool, tuple[str, ...]]] = [("case3", seed, quick, ("code", "rrtstar"))
                                                         for seed in seeds]
    jobs += [(name, seeds[0], quick, ("code",)) for name in other_scenes]
    made = (engine or Engine(workers=1)).map(_plans, jobs)
    per_run: list[dict] = []
    for seed, plans in zip(seeds, made[:len(seeds)], strict=True):
        tick(f"seed {seed}: plans")
        for method, (planner, controller) in PIPELINES.items():
            s = _run_one(plans[planner], controller, seed, out_dir / f"case3_seed{seed}_{method}.csv",
                         plant)
            per_run.append({"scene": "case3", "seed": seed, "method": method, **s})
            tick(f"seed {seed}: {method}")
    scenes_rows = [r for r in per_run if r["seed"] == seeds[0] and r["method"] != "rrtstar_open_loop"]
    for name, plans in zip(other_scenes, made[len(seeds):], strict=True):
        code = plans["code"]
        tick(f"{name}: plan")
        for method in ("code_open_loop", "hybrid", "nsp"):
            log = out_dir / f"{name}_seed{seeds[0]}_{method}.csv"
            s = _run_one(code, PIPELINES[method][1], seeds[0], log, plant)
            scenes_rows.append({"scene": name, "seed": seeds[0], "method": method, **s})
            tick(f"{name}: {method}")

    methods = _methods(per_run)
    hybrid_collided = methods["hybrid"]["collided_runs"]
    hybrid_rows = [r for r in per_run + scenes_rows if r["method"] == "hybrid"]
    hybrid_safe_everywhere = hybrid_collided == 0 and all(r["result"] == "safe" for r in hybrid_rows)
    # "Safe" is only "did not touch": a run closer than the scene's required clearance is flagged.
    too_close = sorted({r["scene"] for r in hybrid_rows
                        if r["result"] == "safe" and r["margin_violated_obstacles"]})
    intruding = [LABELS[m] for m in ("rrtstar_open_loop", "code_open_loop", "nsp")
                 if methods[m]["collided_runs"]]
    name = plant or "friction"
    verdict = _verdict(methods, name, len(seeds), hybrid_safe_everywhere, too_close, intruding)
    outcome = ("hybrid " + ("safe" if hybrid_collided == 0 else "collided")
               + (" (closer than the clearance on " + ", ".join(too_close) + ")" if too_close else "")
               + f"; {len(intruding)} of 3 baselines collided")
    summary = {
        "format": "tdcr-table5", "version": 1, "plant": name, "scene": "case3", "seeds": seeds,
        "quick": quick, "clearance_mm": scene.clearance, "outcome": outcome,
        "hybrid_below_clearance_on": too_close,
        **({"quick_settings": quick_settings(len(seeds))} if quick else {}),
        "paper": PAPER, "methods": methods, "scenes": _scene_table(scenes_rows),
        "hybrid_safe_on_every_scene": hybrid_safe_everywhere, "verdict": verdict,
        "wall_time_s": time.perf_counter() - t0,
    }
    write_json(out_dir / "table5.json", {**summary, "runs": per_run + [r for r in scenes_rows
                                                                       if r["scene"] != "case3"]})
    atomic_write_text(out_dir / "table5.md", _markdown(summary))
    _figures(out_dir, scene, seeds[0])
    progress(1.0, "done")
    return {k: summary[k] for k in ("plant", "scene", "seeds", "paper", "methods", "scenes",
                                    "hybrid_safe_on_every_scene", "hybrid_below_clearance_on", "verdict",
                                    "outcome", "quick_settings") if k in summary}


def _methods(per_run: list[dict]) -> dict:
    """Each method's runs on case3, pooled over the seeds."""
    methods = {}
    for method in PIPELINES:
        rows = [r for r in per_run if r["method"] == method]
        methods[method] = {
            "label": LABELS[method], "runs": len(rows),
            "collided_runs": sum(r["result"] == "collided" for r in rows),
            "intruded_obstacles_per_run": [r["intruded_obstacles"] for r in rows],
            "max_intruded": max(r["intruded_count"] for r in rows),
            "min_true_clearance_mm": min(r["min_true_clearance_mm"] for r in rows),
            "final_tip_error_mm_mean": float(np.mean([r["final_tip_error_mm"] for r in rows])),
            "plans_collision_free": sum(r["plan_collision_free"] for r in rows),
            "compute_ms_mean": float(np.mean([r["compute_ms_mean"] for r in rows])),
            "compute_ms_p99": float(max(r["compute_ms_p99"] for r in rows)),
            "fallback_cycles": sum(r["status_counts"].get("fallback", 0) for r in rows),
        }
    return methods


def _verdict(methods: dict, plant: str, seeds: int, safe_everywhere: bool, too_close: list[str],
             intruding: list[str]) -> str:
    """The table's verdict in one sentence."""
    hybrid_collided = methods["hybrid"]["collided_runs"]
    return (f"Case 3 on the simulated {plant} robot, {plural(seeds, 'seed')}: the hybrid framework "
            + ("never collided" if hybrid_collided == 0 else
               f"collided in {plural(hybrid_collided, 'run')}")
            + (" and was safe on every built-in scene" if safe_everywhere else "")
            + (f", but came closer than the required clearance on {', '.join(too_close)}; " if too_close
               else "; ")
            + (f"{', '.join(intruding)} intruded" if len(intruding) == 3 else
               f"intruding baselines: {', '.join(intruding) or 'none'} (the paper: all three)")
            + " (collided runs: " + ", ".join(f"{LABELS[m]} {methods[m]['collided_runs']}/{seeds}"
                                              for m in PIPELINES) + ").")


def quick_settings(seeds: int) -> str:
    """What ``--quick`` changes, in words."""
    return (f"CoDE {QUICK_CODE_ITERATIONS} generations (full: Table 1's 150), RRT* {QUICK_RRT_BUDGET_S:g} s "
            f"(full: {RRT_BUDGET_S:g} s), {plural(seeds, 'seed')}")


def _judged(run: dict, clearance: float) -> str:
    """A run's result as the table shows it: "collided", or "safe", flagged when closer than the clearance."""
    if run["result"] == "safe" and run["margin_violated_obstacles"]:
        return f"safe, but below the {clearance:g} mm clearance"
    return str(run["result"])


def _scene_table(rows: list[dict]) -> dict:
    table: dict = {}
    for r in rows:
        keys = ("result", "intruded_obstacles", "margin_violated_obstacles", "min_true_clearance_mm",
                "final_tip_error_mm", "plan_min_clearance_mm")
        table.setdefault(r["scene"], {})[r["method"]] = {k: r[k] for k in keys}
    return table


def _figures(out_dir: Path, scene, seed: int) -> None:
    from ..viz.run_plots import figure11, figure13, figure14

    logs = {m: read_run_log(out_dir / f"case3_seed{seed}_{m}.csv") for m in PIPELINES}
    figure11(logs["hybrid"], out_dir / "fig11.png")
    figure13(logs["hybrid"], scene, out_dir / "fig13.png")
    figure14({LABELS[m]: lg for m, lg in logs.items()}, scene, out_dir / "fig14.png")


def _markdown(s: dict) -> str:
    def yes(b):
        return "collided" if b else "safe"

    lines = [
        f"# Table 5: collision avoidance on case 3 ({s['plant']} robot)",
        "",
        f"Simulated {s['plant']} robot, scene case3 (5 spheres), "
        f"{plural(len(s['seeds']), 'seed')} ({', '.join(map(str, s['seeds']))})"
        f"{' (quick mode, `--quick`: ' + s['quick_settings'] + ')' if s['quick'] else ''}. The paper ran "
        "hardware; a run *collided* when the true body entered an obstacle; zones = distinct obstacles "
        f"entered; a *safe* run closer than the scene's required clearance ({s['clearance_mm']:g} mm) is "
        "flagged.",
        "",
        "| method | paper | paper zones | ours: collided runs | ours: zones (per run) | min true gap (mm) "
        "| final tip error (mm) | compute mean / p99 (ms) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m, r in s["methods"].items():
        p = s["paper"][m]
        zones = "; ".join(str(len(z)) for z in r["intruded_obstacles_per_run"])
        paper_zones = "-" if p["intruded"] is None else p["intruded"]
        gap = f"{r['min_true_clearance_mm']:.2f}"
        if r["min_true_clearance_mm"] >= 0 and r["min_true_clearance_mm"] < s["clearance_mm"]:
            gap += f" (below the {s['clearance_mm']:g} mm clearance)"
        lines.append(f"| {r['label']} | {yes(p['collided'])} | {paper_zones} "
                     f"| {r['collided_runs']} / {r['runs']} | {zones} | {gap} "
                     f"| {r['final_tip_error_mm_mean']:.2f} "
                     f"| {r['compute_ms_mean']:.2f} / {r['compute_ms_p99']:.2f} |")
    notes = [f"{r['label']}: {r['plans_collision_free']} of {r['runs']} plans collision-free for the "
             "constant-curvature model" for r in s["methods"].values()
             if r["plans_collision_free"] < r["runs"]]
    if notes:
        lines += ["", "Plans: " + "; ".join(notes) + " (every plan is run as it is, like the paper's)."]
    lines += ["", "Every built-in scene (first seed, one CoDE plan each):", "",
              "| scene | plan min gap (mm) | CoDE open loop | hybrid | NSP |", "|---|---|---|---|---|"]
    for name, row in s["scenes"].items():
        cells = []
        for m in ("code_open_loop", "hybrid", "nsp"):
            r = row[m]
            zones = plural(len(r["intruded_obstacles"]), "zone")
            gap = f"min {r['min_true_clearance_mm']:.1f} mm"
            cells.append(f"{_judged(r, s['clearance_mm'])} ({zones}, {gap})")
        plan_gap = row["hybrid"]["plan_min_clearance_mm"]
        lines.append(f"| {name} | {plan_gap:.2f} | " + " | ".join(cells) + " |")
    lines += ["", f"**Verdict.** {s['verdict']}", "",
              "Figures: `fig11.png` (compute time per cycle, hybrid), "
              "`fig13.png` (planned vs actual tip and mid paths and actuation, hybrid), "
              "`fig14.png` (minimum true gap per method)."]
    return "\n".join(lines) + "\n"
