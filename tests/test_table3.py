"""Table 3 experiment: aggregation, targets and verdict, files written (planners replaced by fixed plans)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.experiments import get_table, table3
from tdcr_planner.planning.plan import Plan, Verdict
from tdcr_planner.world.scene import Scene

ROBOT = Robot.default()
Q_A = np.array([0.6, 0.93, 0.19, 0.93, 14.4])
Q_B = np.array([0.9, 0.4, 0.5, 0.2, 30.0])


def fixed_plan(method: str, seed: int, wiggle: float, time_s: float, valid: bool = True) -> Plan:
    """A plan from Q_A to Q_B; ``wiggle`` bends its tip path (raises gamma and length)."""
    t = np.linspace(0, 1, 80)[:, None]
    q = Q_A + t * (Q_B - Q_A)
    q[:, 2] += wiggle * np.sin(12 * np.pi * t[:, 0])
    q[:, 2] = np.abs(q[:, 2])
    scene = Scene(clearance=1.0, goal=ROBOT.tip_position(q[-1]), name="fixed")
    ompl = method in ("rrtstar", "cspace-rrtstar")
    info = {"exact": valid, "nodes": 10} if ompl else {}
    verdict = Verdict(valid, "" if valid else "goal not reached (3.0 mm)") if ompl else None
    return Plan.build(method, seed, ROBOT, scene, q[[0, -1]], q, fitness=1.0, time_s=time_s, evaluations=1,
                      info=info, verdict=verdict)


def test_registered_as_table3():
    assert get_table("table3") is table3.run


def test_stats_and_summary_count_invalid_runs_out():
    plans = [fixed_plan("rrtstar", s, 0.05, 2.0, valid=s != 1) for s in range(3)]
    s = table3._summarise(plans)
    assert (s["runs"], s["valid"], s["exact"]) == (3, 2, 2)
    assert s["time"] == {"mean": 2.0, "std": 0.0, "min": 2.0, "max": 2.0}
    assert table3._stats([]) is None
    two = table3._stats([1.0, 3.0])
    assert two == {"mean": 2.0, "std": pytest.approx(np.sqrt(2)), "min": 1.0, "max": 3.0}


def summary(code_len, code_gamma, rrt_len, rrt_gamma):
    def row(length, gamma):
        return {"runs": 1, "valid": 1, "length": {"mean": length}, "gamma": {"mean": gamma}}
    return {c: {"code": row(code_len, code_gamma), "rrtstar": row(rrt_len, rrt_gamma)}
            for c in ("case2", "case3")}


def test_verdict_agrees_when_code_is_shorter_and_ten_times_smoother():
    t = table3._targets(summary(170.0, 1e-3, 250.0, 2e-2))
    assert t["case2"] == {"code_shorter": True, "gamma_ratio": pytest.approx(20.0),
                          "ten_times_smoother": True, "code_length_mm": 170.0, "rrtstar_length_mm": 250.0,
                          "code_gamma": 1e-3, "rrtstar_gamma": 2e-2}
    assert table3._verdict(t).startswith("Agrees with the paper")


def test_verdict_says_plainly_where_it_disagrees():
    t = table3._targets(summary(170.0, 1e-2, 160.0, 2e-2))
    assert t["case3"]["code_shorter"] is False and t["case3"]["ten_times_smoother"] is False
    assert table3._verdict(t) == ("Disagrees with the paper: CoDE is neither shorter nor 10x smoother than "
                                  "W-Space RRT* in case 2 or 3 (case2: CoDE NOT shorter, gamma ratio "
                                  "RRT*/CoDE 2.0; case3: CoDE NOT shorter, gamma ratio RRT*/CoDE 2.0).")
    s = summary(170.0, 1e-2, 160.0, 2e-2)
    s["case2"]["code"]["length"]["mean"] = 150.0
    assert table3._verdict(table3._targets(s)) == (
        "Disagrees with the paper in part (case2: CoDE shorter, gamma ratio RRT*/CoDE 2.0; case3: CoDE NOT "
        "shorter, gamma ratio RRT*/CoDE 2.0).")


def test_verdict_when_a_method_has_no_valid_run():
    s = summary(170.0, 1e-3, 250.0, 2e-2)
    s["case3"]["rrtstar"]["length"] = None
    assert table3._verdict(table3._targets(s)).startswith("Not comparable in case3")


def test_run_writes_markdown_json_plans_and_figure8(tmp_path, monkeypatch):
    calls = []

    def code(robot, scene, seed, quick, preset):
        return fixed_plan("code", seed, 0.0, 3.0 if preset == "default" else 4.0)

    def rrt(robot, scene, seed, budget, code_time):
        calls.append((scene.name, seed, budget, code_time))
        fixed = fixed_plan("rrtstar", seed, 0.08, budget)
        early = fixed_plan("rrtstar", seed, 0.09, 1.0, valid=seed == 0)  # at 1 s one seed of two is valid
        return fixed, fixed_plan("rrtstar", seed, 0.1, code_time), {1.0: early, budget: fixed}

    monkeypatch.setattr(table3, "_run_code", code)
    monkeypatch.setattr(table3, "_run_rrtstar", rrt)
    monkeypatch.setattr(table3, "_run_cspace", lambda robot, scene, seed, budget:
                        fixed_plan("cspace-rrtstar", seed, 0.02, budget))
    out = table3.run(tmp_path, runs=2, quick=True)
    assert calls == [(c, s, table3.QUICK_RRT_BUDGET_S, 3.0) for c in table3.CASES for s in range(2)]
    # The wiggly path is longer and rougher: both presets agree with the paper.
    assert out["verdicts"]["code"].startswith("Agrees with the paper")
    assert out["verdicts"]["code_default"].startswith("Agrees with the paper")
    assert out["verdict"].startswith("Paper preset: Agrees") and "Default preset: Agrees" in out["verdict"]
    assert out["paper"]["case2"]["code"] == {"length": 170.4, "gamma": 5e-4, "time": 27.2, "kappa": 2.16}
    assert out["ours"]["case1"]["rrtstar_same_time"]["time"]["mean"] == 3.0
    data = json.loads((tmp_path / "table3.json").read_text())
    assert len(data["per_run"]["case3"]["rrtstar"]) == 2 and data["per_run"]["case3"]["rrtstar"][0]["exact"]
    md = (tmp_path / "table3.md").read_text()
    assert "| case2 | CoDE (paper preset) | 2/2 |" in md and "| case2 | CoDE (default preset) | 2/2 |" in md
    assert out["ours"]["case1"]["code"]["time"]["mean"] == 4.0
    assert md and "[170.4]" in md and "[5.0e-04]" in md
    assert "| case2 | W-Space RRT* (default's time) | 2/2 |" in md
    assert "- default preset, case2: tip path CoDE " in md and "(CoDE shorter)" in md
    assert "(at least 10x smoother)" in md
    assert "True" not in md and "False" not in md  # words, not Python's booleans
    assert md.count(out["verdict"]) == 1 and "Quick mode** (`--quick`): 2 seeds per case" in md
    assert out["outcome"] == "paper preset: agrees; default preset: agrees"
    names = [f"fig8_{c}_{m}.png" for c in table3.CASES for m in ("code", "code_default", "rrtstar")]
    assert sorted(out["figures"]) == sorted(names)
    assert all((tmp_path / f).stat().st_size > 10_000 for f in out["figures"])
    assert len(list((tmp_path / "plans").glob("*.json"))) == 3 * 6 * 2
    # Both default runs are valid: RRT* matches that at its budget, not at 1 s (one seed of two).
    assert out["matched_budget_s"] == {c: table3.QUICK_RRT_BUDGET_S for c in table3.CASES}
    assert out["ours"]["case1"]["rrtstar_matched"]["valid"] == 2
    assert "case1 at 4 s" in md and "| case1 | W-Space RRT* (default's success) | 2/2 |" in md
    assert "| case3 | C-Space RRT* | 2/2 |" in md and out["ours"]["case3"]["cspace_rrtstar"]["exact"] == 2


def test_the_w_space_rrtstar_rows_are_the_papers_rrtstar(monkeypatch):
    from tdcr_planner.planning import rrtstar

    seen = {}

    def solve(robot, scene, **options):
        seen.update(options)
        return type("Result", (), {"snapshots": []})()

    monkeypatch.setattr(rrtstar, "solve_rrtstar", solve)
    monkeypatch.setattr(rrtstar, "plan_from_result", lambda robot, scene, result, seed: "plan")
    table3._run_rrtstar(ROBOT, Scene(name="s"), 0, 4.0, 4.0)
    # No connect to the goal beyond the search's own samples, the paper's goal bias and range.
    assert seen["goal_connect"] is False
    assert all(seen[k] == v for k, v in table3.PAPER_RRTSTAR.items())
