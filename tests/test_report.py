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
                                     "![figure](fig1.png)\n")
    (out_dir / "fig1.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (out_dir / "fig2.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    progress(1.0, "done")
    return {"verdict": "The effect holds.", "seeds": [0, 1] if not quick else [0]}


def bad_table(out_dir, runs, quick, progress, engine=None):
    raise RuntimeError("solver exploded")


@pytest.fixture
def fake_tables(monkeypatch):
    tables = Registry("table")
    tables.add("table_a", good_table)
    tables.add("table_b", bad_table)
    monkeypatch.setattr(experiments, "TABLES", tables)


def test_reproduce_all_writes_report_and_keeps_going_after_a_failure(fake_tables, tmp_path, capsys):
    code = main(["reproduce", "all", "--out", str(tmp_path), "--quick"])
    assert code == 4
    summary = json.loads(capsys.readouterr().out)
    assert summary["failed"] == ["table_b"]
    report = (tmp_path / "REPORT.md").read_text()
    assert "| [table_a](#table_a) | The effect holds. |" in report
    assert "FAILED: RuntimeError: solver exploded" in report
    assert "## Good table" in report  # the table's own Markdown, one heading level down
    assert "![figure](table_a/fig1.png)" in report  # its links point into its folder
    assert "![fig2](table_a/fig2.png)" in report  # figures it did not link are shown too
    assert report.count("table_a/fig1.png") == 1
    assert "quick mode" in report and "Settings and seeds: seeds = [0]." in report
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["table_a"]["verdict"] == "The effect holds." and "error" in stored["table_b"]


def test_reproduce_rejects_unknown_tables_and_bad_runs(fake_tables, tmp_path, capsys):
    assert main(["reproduce", "table9", "--out", str(tmp_path)]) == 2
    assert "unknown table 'table9' (valid: table_a, table_b, all)" in capsys.readouterr().err
    assert main(["reproduce", "table_a", "--out", str(tmp_path), "--runs", "0"]) == 2
    assert "argument --runs: 0 is out of range (allowed: an integer in [1, 1e+06])" in capsys.readouterr().err
