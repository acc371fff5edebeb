"""Table 3 and Figure 8: CoDE (paper preset and default preset) against W-Space RRT* on the built-in cases.

Protocol: for each case (``case1``..``case3``, P_ST -> P_ED among 1, 3 and 5
spheres; the paper does not give its obstacles, these are ours) and each seed
``0 .. runs - 1``: CoDE with the paper's Table 1 settings (``preset="paper"``)
and CoDE with the default preset, both through
:func:`tdcr_planner.planning.planner.plan`; then one RRT* search with the same
seed that runs for ``max(RRT_BUDGET_S, the default's time)`` and returns its
best path at both times: "RRT*" is the fixed budget, "RRT* (default's time)"
the same wall time as that seed's default-preset run; beside the paper's
baseline, "C-Space RRT*" (``cspace-rrtstar``: OMPL's RRT* in the robot's
bending-vector space, :mod:`tdcr_planner.planning.cspace`) with the same
seed and the fixed budget; "RRT* (default's success)" the RRT* search's
snapshots at the first time of :data:`LADDER_S` (or its budget) at which as
many of its seeds are valid as of the default preset's (``matched_budget_s``
says which time, None when even the budget falls short). Every W-Space RRT*
row is the paper's RRT* (:data:`PAPER_RRTSTAR`): no connect to the goal
beyond its own goal-biased samples, the goal bias and range it was
reproduced with (``rrtstar``'s defaults, tuned on generated scenes, differ).
Every plan is judged by
the shared certificate of :func:`~tdcr_planner.planning.plan.plan_metrics`
(clearance of the whole continuous motion).

Metrics (shared by every method, :mod:`tdcr_planner.planning.metrics`): tip
path length (mm); gamma, the standard deviation of the discrete curvature
of the tip path resampled every ``DEFAULT_SPACING_MM`` mm along the cubic
spline through its points (1/mm, eq. 44);
computation time (s, wall clock on this machine); kappa = 1e4 / (length x
time). Mean, standard deviation, min and max over the valid runs (collision
free, goal reached; for RRT* also an exact solution whose configuration
sequence the IK continuation reproduced); invalid runs are counted, not
averaged in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from ..campaign.engine import Engine
from ..io.files import atomic_write_text, write_json
from ..io.wording import plural
from ..model.robot import Robot
from ..planning.metrics import DEFAULT_SPACING_MM
from ..planning.plan import Plan
from ..world.scene import load_scene
from . import reports_progress

__all__ = ["run", "OUTPUTS", "PAPER", "CASES", "METHODS", "RRT_BUDGET_S"]

#: The files :func:`run` writes into its folder (globs; ``reproduce`` refuses a folder holding them).
OUTPUTS = ("table3.md", "table3.json", "fig8_*.png", "plans/*.json")

CASES = ("case1", "case2", "case3")
#: Row keys and labels.
METHODS = {"code": "CoDE (paper preset)", "code_default": "CoDE (default preset)", "rrtstar": "W-Space RRT*",
           "rrtstar_same_time": "W-Space RRT* (default's time)", "cspace_rrtstar": "C-Space RRT*",
           "rrtstar_matched": "W-Space RRT* (default's success)"}
#: Times of the RRT* search's snapshots (s, below its budget) among which the matched row is chosen.
LADDER_S = (1.0, 2.0, 5.0, 10.0, 15.0)
#: The CoDE rows, each compared with RRT*.
CODE_ROWS = {"code": "paper", "code_default": "default"}
RUNS = 5
QUICK_RUNS = 2
#: Fixed time budget of the RRT* row, s (the paper's RRT* took 11-42 s).
RRT_BUDGET_S = 20.0
QUICK_RRT_BUDGET_S = 4.0
QUICK_CODE_ITERATIONS = 20
#: The paper's W-Space RRT* (``rrtstar``'s options, lengths for the default robot of the cases): the
#: goal bias and range it was reproduced with, no connect to the goal beyond its own samples, and
#: its edges checked at the clearance itself.
class _RRTStarOptions(TypedDict):
    goal_bias: float
    range_mm: float
    goal_connect: bool
    check_margin_mm: float


PAPER_RRTSTAR: _RRTStarOptions = {"goal_bias": 0.05, "range_mm": 10.0, "goal_connect": False,
                                  "check_margin_mm": 0.0}
#: The paper's Table 3: tip path length (mm), gamma (1/mm), time (s), kappa.
PAPER = {
    "case1": {"rrtstar": (210.8, 2.5e-2, 11.2, 4.23), "code": (201.9, 2e-3, 18.4, 2.69)},
    "case2": {"rrtstar": (249.8, 7.6e-2, 42.3, 0.95), "code": (170.4, 5e-4, 27.2, 2.16)},
    "case3": {"rrtstar": (207.3, 3.1e-2, 33.1, 1.46), "code": (176.9, 1e-3, 37.5, 1.51)},
}
_METRICS = (("length", "tip_path_length_mm"), ("gamma", "curvature_std"), ("time", "time_s"),
            ("kappa", "kappa"))


def _run_code(robot: Robot, scene, seed: int, quick: bool, preset: str) -> Plan:
    from ..planning.planner import plan

    options: dict[str, Any] = {"maxiter": QUICK_CODE_ITERATIONS} if quick else {}
    return plan(robot, scene, method="code", rng=seed, preset=preset, progress=None, **options)


def _run_rrtstar(robot: Robot, scene, seed: int, budget: float,
                 code_time: float) -> tuple[Plan, Plan, dict[float, Plan]]:
    from ..planning.rrtstar import plan_from_result, solve_rrtstar

    long, short = max(budget, code_time), min(budget, code_time)
    result = solve_rrtstar(robot, scene, rng=seed, time_budget_s=long, **PAPER_RRTSTAR,
                           checkpoints=[short, *(t for t in LADDER_S if t < budget)])
    at = {float(r.settings["time_budget_s"]): r for r in result.snapshots}
    final = plan_from_result(robot, scene, result, seed)
    early = plan_from_result(robot, scene, at[short], seed) if short in at else final
    ladder = {t: plan_from_result(robot, scene, at[t], seed) for t in LADDER_S if t in at}
    ladder[budget] = final if budget >= code_time else early
    return ((final, early) if budget >= code_time else (early, final)) + (ladder,)


def _matched(ladders: list[dict[float, Plan]], default: list[Plan]) -> tuple[float | None, list[Plan]]:
    """The first ladder time at which as many RRT* seeds are valid as default-preset ones, and those plans
    (the budget's plans, with None, when no time gets there)."""
    times = sorted(ladders[0]) if ladders else []
    want = sum(p.ok for p in default)
    for t in times:
        if all(t in lad for lad in ladders) and sum(lad[t].ok for lad in ladders) >= want:
            return t, [lad[t] for lad in ladders]
    return None, [lad[times[-1]] for lad in ladders] if times else []


def _run_cspace(robot: Robot, scene, seed: int, budget: float) -> Plan:
    from ..planning.planner import plan

    return plan(robot, scene, method="cspace-rrtstar", rng=seed, time_budget_s=budget, progress=None)


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "min": float(a.min()), "max": float(a.max())}


def _summarise(plans: list[Plan]) -> dict[str, Any]:
    valid = [p for p in plans if p.ok]
    out: dict[str, Any] = {"runs": len(plans), "valid": len(valid)}
    for name, key in _METRICS:
        out[name] = _stats([float(p.metrics[key]) for p in valid])
    if plans and plans[0].method in ("rrtstar", "cspace-rrtstar"):  # the RRT* rows
        out["exact"] = sum(bool(p.info.get("exact")) for p in plans)
        out["nodes_mean"] = float(np.mean([p.info["nodes"] for p in plans]))
    return out


def _fmt(stats: dict | None, digits: str) -> str:
    if stats is None:
        return "no valid run"
    return f"{stats['mean']:{digits}} ± {stats['std']:{digits}}"


def _median_plan(plans: list[Plan]) -> Plan:
    """The valid plan of median length (the first plan when none is valid), for the figures."""
    pool = [p for p in plans if p.ok] or plans[:1]
    lengths = [p.metrics["tip_path_length_mm"] for p in pool]
    return pool[int(np.argsort(lengths)[(len(pool) - 1) // 2])]


def _markdown(summary: dict, runs: int, budget: float, quick: bool, verdict: dict, targets: dict,
              matched: dict[str, float | None]) -> str:
    lines = [
        "# Table 3: configuration planning, CoDE vs W-Space RRT*", "",
        f"{plural(runs, 'seed')} per case; mean ± standard deviation over the valid runs (certified "
        "collision-free over the whole continuous motion, goal reached); paper value in brackets. "
        f"RRT* budget {budget:g} s; the last row of each case is RRT* stopped at the same wall time as "
        "the default preset's run with the same seed. RRT* times include the set-up (start and goal IK, "
        "as CoDE's do) and the final recomputation of its configuration sequence (a fraction of a second)."
        + (f" **Quick mode** (`--quick`): {quick_settings(runs)}." if quick else ""),
        "gamma: std of the discrete (Menger) curvature of the tip path resampled every "
        f"{DEFAULT_SPACING_MM:g} mm along the cubic spline through the plan's tip positions (1/mm); "
        "kappa = 1e4 / (length × time). Times are wall-clock on this machine.", "",
        "| case | method | valid | tip path length (mm) | gamma (1/mm) | time (s) | kappa |",
        "|---|---|---|---|---|---|---|",
    ]
    for case in CASES:
        for method, label in METHODS.items():
            s = summary[case][method]
            paper = PAPER[case].get(method)
            cells = []
            for (name, _), digits in zip(_METRICS, (".1f", ".2e", ".1f", ".2f"), strict=True):
                cell = _fmt(s[name], digits)
                if paper is not None:
                    cell += f" [{paper[[m for m, _ in _METRICS].index(name)]:{digits.replace('.2e', '.1e')}}]"
                cells.append(cell)
            lines.append(f"| {case} | {label} | {s['valid']}/{s['runs']} | " + " | ".join(cells) + " |")
    lines += ["", "W-Space RRT* (default's success): the RRT* search at the first of "
              f"{', '.join(f'{t:g}' for t in LADDER_S)} s or its budget at which as many seeds are valid as "
              "of the default preset: " + "; ".join(
                  f"{c} at {t:g} s" if t is not None else f"{c} not even at the budget (the budget's plans)"
                  for c, t in matched.items()) + ".",
              "", "## Targets (paper: in cases 2 and 3 CoDE is shorter and >= 10x smoother)", ""]
    for key, preset in CODE_ROWS.items():
        for case, t in targets[key].items():
            if t["gamma_ratio"] is None:
                lines.append(f"- {preset} preset, {case}: not comparable (a method has no valid run)")
                continue
            shorter = "CoDE shorter" if t["code_shorter"] else "CoDE not shorter"
            smoother = "at least 10x smoother" if t["ten_times_smoother"] else "less than 10x smoother"
            lines.append(f"- {preset} preset, {case}: tip path CoDE {t['code_length_mm']:.1f} mm vs RRT* "
                         f"{t['rrtstar_length_mm']:.1f} mm ({shorter}); gamma CoDE "
                         f"{t['code_gamma']:.2e} vs RRT* {t['rrtstar_gamma']:.2e} /mm, "
                         f"ratio {t['gamma_ratio']:.1f} ({smoother})")
    lines += ["", "**Verdict.** " + _combined(verdict), "",
              "The paper does not give its obstacles; the scenes are ours (see `tdcr-planner` built-in "
              "scenes case1-case3), so absolute numbers are not comparable, only the trends.", ""]
    return "\n".join(lines)


def _targets(summary: dict, code_row: str = "code") -> dict:
    out = {}
    for case in ("case2", "case3"):
        code, rrt = summary[case][code_row], summary[case]["rrtstar"]
        shorter = ratio = None
        if code["length"] and rrt["length"]:
            shorter = code["length"]["mean"] < rrt["length"]["mean"]
            g_code = code["gamma"]["mean"]
            ratio = rrt["gamma"]["mean"] / g_code if g_code > 0 else float("inf")
        out[case] = {"code_shorter": shorter, "gamma_ratio": ratio,
                     "ten_times_smoother": None if ratio is None else ratio >= 10.0}
        if ratio is not None:
            out[case].update(code_length_mm=code["length"]["mean"], rrtstar_length_mm=rrt["length"]["mean"],
                             code_gamma=code["gamma"]["mean"], rrtstar_gamma=rrt["gamma"]["mean"])
    return out


def _outcome(targets: dict) -> str:
    """One of "agrees", "disagrees", "disagrees in part", "not comparable" (with the paper's claim)."""
    if any(t["code_shorter"] is None for t in targets.values()):
        return "not comparable"
    held = [bool(t["code_shorter"]) + bool(t["ten_times_smoother"]) for t in targets.values()]
    if sum(held) == 2 * len(targets):
        return "agrees"
    return "disagrees" if sum(held) == 0 else "disagrees in part"


def _verdict(targets: dict) -> str:
    outcome = _outcome(targets)
    if outcome == "not comparable":
        missing = [c for c, t in targets.items() if t["code_shorter"] is None]
        return (f"Not comparable in {', '.join(missing)}: a method had no valid run there, so the paper's "
                "claim could not be checked.")
    if outcome == "agrees":
        return ("Agrees with the paper: in cases 2 and 3 CoDE's tip path is shorter and at least 10x "
                "smoother (gamma) than W-Space RRT*'s.")
    parts = []
    for c, t in targets.items():
        parts.append(f"{c}: CoDE {'shorter' if t['code_shorter'] else 'NOT shorter'}, gamma ratio "
                     f"RRT*/CoDE {t['gamma_ratio']:.1f}")
    head = ("Disagrees with the paper: CoDE is neither shorter nor 10x smoother than W-Space RRT* in case 2 "
            "or 3" if outcome == "disagrees" else "Disagrees with the paper in part")
    return f"{head} ({'; '.join(parts)})."


def _combined(verdicts: dict[str, str]) -> str:
    """Both presets' verdicts as one paragraph."""
    return " ".join(f"{CODE_ROWS[k].capitalize()} preset: {v}" for k, v in verdicts.items())


def quick_settings(runs: int) -> str:
    """What ``--quick`` changes, in words."""
    return (f"{plural(runs, 'seed')} per case (full: {RUNS}), CoDE {QUICK_CODE_ITERATIONS} generations "
            f"(full: the preset's), RRT* budget {QUICK_RRT_BUDGET_S:g} s (full: {RRT_BUDGET_S:g} s)")


def _case_seed(job: tuple[str, int, bool, float]) -> tuple[Plan, Plan, Plan, Plan, Plan, dict[float, Plan]]:
    """The plans of one (case, seed): CoDE paper and default preset, RRT* fixed and at the default's time,
    C-Space RRT* (fixed budget), RRT*'s snapshots by time.

    A module-level function of values, so that an engine can run it on any worker.
    """
    case, seed, quick, budget = job
    robot, scene = Robot.default(), load_scene(case)
    code = _run_code(robot, scene, seed, quick, "paper")
    default = _run_code(robot, scene, seed, quick, "default")
    fixed, same, ladder = _run_rrtstar(robot, scene, seed, budget, float(default.metrics["time_s"]))
    return code, default, fixed, same, _run_cspace(robot, scene, seed, budget), ladder


@reports_progress("table3")
def run(out_dir: Path, runs: int | None, quick: bool, progress: Callable[[float, str], None],
        engine: Engine | None = None) -> dict:
    """Run the comparison and write ``table3.md``, ``table3.json``, plans and Figure 8 panels.

    The (case, seed) runs go to ``engine`` (default: in this process); the
    CoDE plans are the same wherever they run, RRT*'s depend on the machine's
    speed (a wall-clock budget) there as here.
    """
    from ..viz.plan_plots import plot_plan

    out_dir = Path(out_dir)
    runs = runs or (QUICK_RUNS if quick else RUNS)
    budget = QUICK_RRT_BUDGET_S if quick else RRT_BUDGET_S
    plans: dict[str, dict[str, list[Plan]]] = {c: {m: [] for m in METHODS} for c in CASES}
    t_start = time.perf_counter()
    jobs = [(case, seed, quick, budget) for case in CASES for seed in range(runs)]
    ladders: dict[str, list[dict[float, Plan]]] = {c: [] for c in CASES}
    done = (engine or Engine(workers=1)).map(_case_seed, jobs, progress)
    for (case, _, _, _), (*five, ladder) in zip(jobs, done, strict=True):
        ladders[case].append(ladder)
        for method, p in zip(METHODS, five, strict=False):  # all rows but the matched one
            plans[case][method].append(p)
    matched = {}
    for case in CASES:
        matched[case], plans[case]["rrtstar_matched"] = _matched(ladders[case], plans[case]["code_default"])
        for method in METHODS:
            for p in plans[case][method]:
                p.save(out_dir / "plans" / f"{case}_{method}_seed{p.seed}.json")
    progress(1.0, "figures")
    summary = {c: {m: _summarise(plans[c][m]) for m in METHODS} for c in CASES}
    figures = []
    for case in CASES:
        for method, label in (("rrtstar", "W-Space RRT*"), ("code", "CoDE, paper preset"),
                              ("code_default", "CoDE, default preset")):
            p = _median_plan(plans[case][method])
            m = p.metrics
            title = (f"Figure 8: {label}, {case}, seed {p.seed} (median length of the valid runs)\n"
                     f"tip path {m['tip_path_length_mm']:.1f} mm, gamma {m['curvature_std']:.2e} /mm, "
                     f"{m['time_s']:.1f} s, min gap {m['min_clearance_mm']:.1f} mm"
                     + ("" if p.ok else ", NOT VALID"))
            figures.append(plot_plan(p, out_dir / f"fig8_{case}_{method}.png", title=title).name)
    targets = {key: _targets(summary, key) for key in CODE_ROWS}
    verdict = {key: _verdict(t) for key, t in targets.items()}
    per_run = {c: {m: [{"seed": p.seed, "valid": p.ok, **p.metrics,
                        **({"exact": p.info.get("exact"), "invalid_reason": p.failure_reason or ""}
                           if "exact" in p.info else {})}
                       for p in plans[c][m]] for m in METHODS} for c in CASES}
    paper = {c: {m: dict(zip([n for n, _ in _METRICS], v, strict=True)) for m, v in PAPER[c].items()}
             for c in CASES}
    outcome = "; ".join(f"{CODE_ROWS[k]} preset: {_outcome(t)}" for k, t in targets.items())
    result = {"verdict": _combined(verdict), "verdicts": verdict, "outcome": outcome,
              **({"quick_settings": quick_settings(runs)} if quick else {}),
              "targets": targets, "paper": paper, "ours": summary, "matched_budget_s": matched,
              "runs": runs, "quick": quick, "rrt_budget_s": budget, "spacing_mm": DEFAULT_SPACING_MM,
              "wall_time_s": time.perf_counter() - t_start, "figures": figures}
    write_json(out_dir / "table3.json", {**result, "per_run": per_run})
    atomic_write_text(out_dir / "table3.md",
                      _markdown(summary, runs, budget, quick, verdict, targets, matched))
    return result
