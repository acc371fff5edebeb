"""reproduce all: every table into its folder, REPORT.md with verdicts and figures, failures kept."""

from __future__ import annotations

import json

import pytest

from tdcr_planner import experiments
from tdcr_planner.cli import main
from tdcr_planner.registry import Registry


def good_table(out_dir, runs, quick, progress, engine=None):
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "good.md").write_text("# Good table\n\n| ours | paper |\n|---|---|\n| 1 | 2 |\n\n"
                                     "![figure](fig1.png)\n\n**Verdict.** The effect holds.\n")
    (out_dir / "fig1.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (out_dir / "fig2.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (out_dir / "fig10.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    progress(1.0, "done")
    return {"verdict": "The effect holds.", "outcome": "holds", "seeds": [0, 1] if not quick else [0],
            "quick": quick, **({"quick_settings": "1 seed (full: 2)"} if quick else {})}


def terse_table(out_dir, runs, quick, progress, engine=None):
    """A table that writes no Markdown and gives no outcome: its verdict is in the report once."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return {"verdict": "Terse but fine.", "runs": 1}


def bad_table(out_dir, runs, quick, progress, engine=None):
    raise RuntimeError("solver exploded")


@pytest.fixture
def fake_tables(monkeypatch):
    tables = Registry("table")
    tables.add("table_a", good_table)
    tables.add("table_b", bad_table)
    tables.add("table_c", terse_table)
    monkeypatch.setattr(experiments, "TABLES", tables)


def test_reproduce_all_writes_report_and_keeps_going_after_a_failure(fake_tables, tmp_path, capsys):
    code = main(["reproduce", "all", "--out", str(tmp_path), "--quick"])
    assert code == 4
    summary = json.loads(capsys.readouterr().out)
    assert summary["failed"] == ["table_b"]
    report = (tmp_path / "REPORT.md").read_text()
    assert "| [table_a](#table_a) | holds |" in report  # the overview gives the outcome...
    assert report.count("The effect holds.") == 1  # ...and the verdict is said once, in the section
    assert "| [table_b](#table_b) | FAILED |" in report
    assert "This table failed: `RuntimeError: solver exploded`" in report
    assert '<a id="table_a"></a>\n\n## Good table' in report  # its own heading, one level down...
    assert "## table_a" not in report  # ...not doubled by the table's name
    assert "## table_b" in report and "## table_c" in report  # no Markdown of their own: a heading
    assert report.count("Terse but fine.") == 2  # overview (no outcome) and its section's verdict line
    assert "![figure](table_a/fig1.png)" in report  # its links point into its folder
    assert "![fig2](table_a/fig2.png)" in report  # figures it did not link are shown too
    assert report.count("table_a/fig1.png") == 1
    assert report.index("table_a/fig2.png") < report.index("table_a/fig10.png")  # in number order
    assert "quick mode (`--quick`)" in report and "- table_a: 1 seed (full: 2)" in report
    assert "Settings and seeds: seeds = 0." in report and "Settings and seeds: runs = 1." in report
    assert "True" not in report and "False" not in report
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["table_a"]["verdict"] == "The effect holds." and "error" in stored["table_b"]


def test_reproduce_rejects_unknown_tables_and_bad_runs(fake_tables, tmp_path, capsys):
    assert main(["reproduce", "table9", "--out", str(tmp_path)]) == 2
    assert "unknown table 'table9' (valid: table_a, table_b, table_c, all)" in capsys.readouterr().err
    assert main(["reproduce", "table_a", "--out", str(tmp_path), "--runs", "0"]) == 2
    assert "argument --runs: 0 is out of range (allowed: an integer in [1, 1e+06])" in capsys.readouterr().err


def test_full_mode_states_no_quick_settings(fake_tables, tmp_path, capsys):
    assert main(["reproduce", "all", "--out", str(tmp_path), "--runs", "1"]) == 4
    report = (tmp_path / "REPORT.md").read_text()
    assert "full settings, 1 run per method (`--runs`)" in report
    assert "Quick mode runs" not in report and "quick_settings" not in report


@pytest.mark.parametrize(("count", "noun", "text"), [(0, "run", "0 runs"), (1, "run", "1 run"),
                                                      (2, "zone", "2 zones"), (1, "zone", "1 zone"),
                                                      (3, "analysis", "3 analyses")])
def test_plural(count, noun, text):
    from tdcr_planner.io.wording import plural

    assert plural(count, noun, "analyses" if noun == "analysis" else None) == text


def _table5_summary(hybrid_gap: float, violated: list[int]) -> dict:
    """A minimal Table 5 summary: one seed, the hybrid safe at ``hybrid_gap`` mm, the others collided."""
    from tdcr_planner.experiments.table5 import LABELS, PAPER

    def method(label, collided, gap):
        return {"label": label, "runs": 1, "collided_runs": int(collided),
                "intruded_obstacles_per_run": [[0] if collided else []], "min_true_clearance_mm": gap,
                "final_tip_error_mm_mean": 1.0, "compute_ms_mean": 3.0, "compute_ms_p99": 4.0,
                "plans_collision_free": 1}

    def row(result, gap, margin):
        return {"result": result, "intruded_obstacles": [0] if result == "collided" else [],
                "margin_violated_obstacles": margin, "min_true_clearance_mm": gap,
                "final_tip_error_mm": 1.0, "plan_min_clearance_mm": 5.0}

    methods = {m: method(LABELS[m], m != "hybrid", hybrid_gap if m == "hybrid" else -1.0) for m in LABELS}
    scenes = {"case3": {"code_open_loop": row("collided", -1.0, [0]),
                        "hybrid": row("safe", hybrid_gap, violated), "nsp": row("collided", -2.0, [0, 1])}}
    return {"plant": "friction", "seeds": [0], "quick": True, "quick_settings": "CoDE 60 generations",
            "clearance_mm": 2.0, "paper": PAPER, "methods": methods, "scenes": scenes, "verdict": "V."}


def test_table5_flags_a_safe_run_below_the_required_clearance():
    from tdcr_planner.experiments.table5 import _markdown

    close = _markdown(_table5_summary(1.4, [2]))
    assert "safe, but below the 2 mm clearance (0 zones, min 1.4 mm)" in close
    assert "| 1.40 (below the 2 mm clearance) |" in close
    assert "collided (1 zone, min -1.0 mm)" in close and "1 zones" not in close
    assert "1 seed (0) (quick mode, `--quick`: CoDE 60 generations)" in close
    clear = _markdown(_table5_summary(6.0, []))
    assert "below the" not in clear and "safe (0 zones, min 6.0 mm)" in clear


def _seeded_table(out_dir, runs, quick, progress, engine=None):
    """A table that writes one plan file per seed, like Table 3's ``plans/``."""
    (out_dir / "plans").mkdir(parents=True, exist_ok=True)
    for seed in range(runs or 1):
        (out_dir / "plans" / f"seed{seed}.json").write_text("{}")
    (out_dir / "seeded.md").write_text(f"{runs} seeds\n")
    return {"verdict": "fine"}


@pytest.fixture
def seeded_table(monkeypatch):
    import sys
    import types

    module = types.ModuleType("seeded_table_module")
    module.OUTPUTS = ("seeded.md", "plans/*.json")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    _seeded_table.__module__ = module.__name__
    tables = Registry("table")
    tables.add("seeded", _seeded_table)
    monkeypatch.setattr(experiments, "TABLES", tables)


def test_reproduce_refuses_a_folder_with_an_earlier_runs_files(seeded_table, tmp_path, capsys):
    assert main(["reproduce", "seeded", "--out", str(tmp_path), "--runs", "5", "--quiet"]) == 0
    (tmp_path / "notes.txt").write_text("mine")
    capsys.readouterr()
    # A second run with fewer seeds would leave seeds 2..4 beside its own: refused, nothing touched.
    assert main(["reproduce", "seeded", "--out", str(tmp_path), "--runs", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--out {tmp_path} holds the results of an earlier `reproduce seeded` (seeded.md, " \
           "5 x plans/*.json)" in err and "--overwrite" in err
    assert len(list((tmp_path / "plans").glob("*.json"))) == 5
    # --overwrite removes the table's own files first and says which; other files stay.
    assert main(["reproduce", "seeded", "--out", str(tmp_path), "--runs", "2", "--quiet", "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert f"removed 6 files of an earlier `reproduce seeded` from {tmp_path} (seeded.md, 5 x plans/*.json)" \
        in err
    assert sorted(p.name for p in (tmp_path / "plans").glob("*.json")) == ["seed0.json", "seed1.json"]
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_earlier_results_of_the_built_in_tables_and_of_all(tmp_path):
    (tmp_path / "plans").mkdir()
    for name in ("table3.json", "plans/case1_code_seed0.json", "plans/case1_code_seed1.json", "notes.txt"):
        (tmp_path / name).write_text("{}")
    found = experiments.earlier_results("table3", tmp_path)
    assert found == {"table3.json": [tmp_path / "table3.json"],
                     "plans/*.json": [tmp_path / "plans" / f"case1_code_seed{s}.json" for s in (0, 1)]}
    assert experiments.earlier_results("table5", tmp_path) == {}
    (tmp_path / "table5").mkdir()
    (tmp_path / "table5" / "case3_seed0_hybrid.csv").write_text("")
    (tmp_path / "REPORT.md").write_text("")
    assert list(experiments.earlier_results("all", tmp_path)) == ["REPORT.md", "table5/*_seed*_*.csv"]
