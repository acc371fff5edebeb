"""Table 2 and Figure 7: DE against CoDE on the planning cost, five runs from P_ST to P_ED.

Protocol: the default robot plans from P_ST = (48.5, 65, 292.8) to
P_ED = (98.5, 81.2, 232) mm with the paper's Table 1 settings (CoDE: two
sub-populations of N_p = 20; DE: one population of 2 N_p = 40; F = 1,
CR = 0.8, 150 generations, w_eta = 10, w_a = 5, P = 50), one run per seed
0..runs-1 for each method. The paper does not say which obstacles Table 2
used; we use the built-in one-sphere scene ``case1`` (our placement).

Reported per method: best, worst, mean and RMS over the runs of the final
plan's fitness (eq. 20 on the written plan), how many plans are
collision-free, mean wall time and evaluations; Figure 7 is the best
fitness per generation of every run.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..campaign.engine import Engine
from ..io.files import atomic_write_text, write_json
from ..io.wording import plural
from ..model.robot import Robot
from ..planning.plan import Plan
from ..world.scene import load_scene
from . import reports_progress

__all__ = ["run", "OUTPUTS", "PAPER", "SCENE", "TARGET_RATIO"]

#: The files :func:`run` writes into its folder (globs; ``reproduce`` refuses a folder holding them).
OUTPUTS = ("table2.md", "table2.json", "fig7.png")

#: The paper's Table 2 (fitness).
PAPER = {"de": {"best": 228.6, "worst": 251.6, "mean": 245.9, "rms": 246.2},
         "code": {"best": 179.3, "worst": 188.6, "mean": 183.6, "rms": 183.6}}
SCENE = "case1"
RUNS = 5
#: Our target: CoDE's mean best fitness at most this fraction of DE's (paper: 0.75).
TARGET_RATIO = 0.85
QUICK = {"runs": 2, "maxiter": 30}


def _stats(values) -> dict:
    v = np.asarray(values, float)
    return {"best": float(v.min()), "worst": float(v.max()), "mean": float(v.mean()),
            "rms": float(np.sqrt(np.mean(v**2)))}


def _plan_run(job: tuple[str, int, dict[str, Any]]) -> Plan:
    """One (method, seed, options) plan of the protocol; a module-level function, so an engine can ship it."""
    from ..planning.planner import plan

    method, seed, options = job
    return plan(Robot.default(), load_scene(SCENE), method, rng=seed, progress=None, **options)


@reports_progress("table2")
def run(out_dir: Path, runs: int | None, quick: bool, progress: Callable[[float, str], None],
        engine: Engine | None = None) -> dict:
    """Reproduce Table 2 into out_dir (table2.md, table2.json, fig7.png); the plans run on ``engine``
    (default: in this process), with the same results wherever they run."""
    from ..viz.plan_plots import plot_convergence

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n_runs = runs or (QUICK["runs"] if quick else RUNS)
    options = {"preset": "paper", **({"maxiter": QUICK["maxiter"]} if quick else {})}
    results: dict[str, list] = {"de": [], "code": []}
    settings = {}  # each method's search settings, as its plans record them
    jobs = [(method, seed, options) for seed in range(n_runs) for method in ("de", "code")]
    plans = (engine or Engine(workers=1)).map(_plan_run, jobs, progress)
    for (method, seed, _), p in zip(jobs, plans, strict=True):
        settings[method] = p.info["settings"]
        results[method].append({"seed": seed, "fitness": p.metrics["fitness"],
                                "collision_free": p.metrics["collision_free"],
                                "tip_path_length_mm": p.metrics["tip_path_length_mm"],
                                "time_s": p.metrics["time_s"], "evaluations": p.metrics["evaluations"],
                                "history": p.history})
    ours = {}
    for method, rows in results.items():
        ours[method] = {**_stats([r["fitness"] for r in rows]),
                        "collision_free": int(sum(r["collision_free"] for r in rows)), "runs": len(rows),
                        "mean_time_s": float(np.mean([r["time_s"] for r in rows])),
                        "mean_evaluations": float(np.mean([r["evaluations"] for r in rows]))}
    ratio = ours["code"]["mean"] / ours["de"]["mean"]
    paper_ratio = PAPER["code"]["mean"] / PAPER["de"]["mean"]
    met = ratio <= TARGET_RATIO
    verdict = (f"CoDE's mean fitness {ours['code']['mean']:.1f} is {ratio:.2f} x DE's "
               f"{ours['de']['mean']:.1f} over {plural(n_runs, 'run')} on {SCENE} "
               f"(paper: {paper_ratio:.2f}); "
               f"the target <= {TARGET_RATIO} is "
               + ("met." if met else "not met."))
    summary = {"format": "tdcr-table2", "version": 1, "scene": SCENE, "runs": n_runs, "quick": quick,
               "outcome": f"CoDE / DE {ratio:.2f}: target {'met' if met else 'not met'}",
               **({"quick_settings": quick_settings(n_runs)} if quick else {}),
               "settings": settings,
               "paper": PAPER, "ours": ours, "code_over_de": ratio, "paper_code_over_de": paper_ratio,
               "target": {"code_over_de_max": TARGET_RATIO, "met": met}, "verdict": verdict}
    write_json(out_dir / "table2.json", {**summary, "runs_detail": results})
    atomic_write_text(out_dir / "table2.md", _markdown(summary))
    plot_convergence({"DE": [r["history"] for r in results["de"]],
                      "CoDE": [r["history"] for r in results["code"]]}, out_dir / "fig7.png",
                     title=f"Figure 7: best fitness per generation ({n_runs} runs each, {SCENE})")
    progress(1.0, "done")
    return {k: summary[k] for k in ("scene", "runs", "paper", "ours", "code_over_de", "verdict", "outcome",
                                    "quick_settings") if k in summary}


def quick_settings(runs: int) -> str:
    """What ``--quick`` changes, in words."""
    return (f"{plural(runs, 'run')} per method (full: {RUNS}), {QUICK['maxiter']} generations "
            "(Table 1: 150)")


def _markdown(s: dict) -> str:
    seeds = "seed 0" if s["runs"] == 1 else f"seeds 0..{s['runs'] - 1}"
    lines = [
        "# Table 2: performance of DE and CoDE over repeated runs",
        "",
        f"{plural(s['runs'], 'run')} per method ({seeds}) from P_ST to P_ED on scene `{s['scene']}` "
        "(the paper does not give Table 2's obstacles; ours are the built-in case1). Fitness is eq. (20) of "
        "the written plan; Table 1 settings"
        + (f" except for quick mode (`--quick`): {s['quick_settings']}" if s["quick"] else "") + ".",
        "",
        "| Method | Best | Worst | Average | RMS | paper Best | paper Worst | paper Average | paper RMS "
        "| collision-free | mean time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, name in (("de", "DE"), ("code", "CoDE")):
        o, p = s["ours"][key], s["paper"][key]
        lines.append(f"| {name} | {o['best']:.1f} | {o['worst']:.1f} | {o['mean']:.1f} | {o['rms']:.1f} | "
                     f"{p['best']} | {p['worst']} | {p['mean']} | {p['rms']} | "
                     f"{o['collision_free']}/{o['runs']} | {o['mean_time_s']:.2f} |")
    lines += ["", f"CoDE / DE mean fitness: {s['code_over_de']:.3f} (paper {s['paper_code_over_de']:.3f}, "
              f"target <= {s['target']['code_over_de_max']}).", "", f"**Verdict.** {s['verdict']}", "",
              "Figure 7: `fig7.png`.", ""]
    return "\n".join(lines)
