"""One rule for every output option: a missing folder is created and said on stderr (command-line tour)."""

from __future__ import annotations

from pathlib import Path

import pytest

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("plans") / "case1.json"
    via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA).save(path)
    return path


def _stub_heavy_work(monkeypatch):
    """reproduce, demo, benchmark --report: only their folder handling is under test here."""
    import tdcr_planner.campaign
    import tdcr_planner.experiments
    from tdcr_planner.cli.commands import demo

    monkeypatch.setattr(tdcr_planner.campaign, "write_report", lambda db, out: {"files": []})
    monkeypatch.setattr(tdcr_planner.experiments, "get_table", lambda name: lambda out, *a, **k: {})
    monkeypatch.setattr(demo, "_plan_case3", lambda robot, out, quiet: 0)
    monkeypatch.setattr(demo, "_run_case3", lambda out, code, quiet: 0)


# (argv with {new} and {plan} placeholders, the folders it must create)
CASES = {
    "plan": (["plan", "--scene", "case1", "--iterations", "2", "--out", "{new}/a/p.json", "--plot",
              "{new}/b/p.png"], ["a", "b"]),
    "scenes": (["scenes", "--family", "sparse", "--count", "1", "--seed", "0", "--out", "{new}/a/b"],
               ["a/b"]),
    "run": (["run", "--plan", "{plan}", "--refiner", "none", "--hold", "0", "--speed", "1", "--tip-speed",
             "80", "--log", "{new}/a/run.csv", "--plot", "{new}/b/run.png", "--overwrite"], ["a", "b"]),
    "estimate": (["estimate", "--log", str(EXAMPLES / "recorded_run.csv"), "--points", "2", "--out",
                  "{new}/a/shapes.csv"], ["a"]),
    "view": (["view", "{plan}", "--out", "{new}/a/v.html"], ["a"]),
    "animate": (["animate", "{plan}", "--max-frames", "2", "--out", "{new}/a/v.gif"], ["a"]),
    "sim-server": (["sim-server", "--port", "0", "--max-seconds", "0.1", "--report", "{new}/a/r.json"],
                   ["a"]),
    "benchmark": (["benchmark", "--scenes", "case1", "--methods", "code:maxiter=2", "--workers", "1",
                   "--quiet", "--resume", "--db", "{new}/a/r.db", "--plans", "{new}/b", "--out", "{new}/c"],
                  ["a", "b", "c"]),
    "benchmark --report": (["benchmark", "--report", "results.db", "--out", "{new}/a/b"], ["a/b"]),
    "reproduce": (["reproduce", "table2", "--quick", "--out", "{new}/a"], ["a"]),
    "demo": (["demo", "--out", "{new}/a"], ["a"]),
}


@pytest.mark.parametrize("case", CASES)
def test_a_missing_output_folder_is_created_and_said(case, plan_file, tmp_path, capsys, monkeypatch):
    _stub_heavy_work(monkeypatch)
    argv, folders = CASES[case]
    new = tmp_path / "new"
    argv = [a.format(new=new, plan=plan_file) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code in (0, 3, 4), err  # 3: a 2-generation plan need not be certified; 4: open loop collided
    for folder in folders:
        assert (new / folder).is_dir()
        assert f"tdcr-planner: created folder {new / folder}\n" in err
    assert err.count("created folder") == len(folders)
    # Nothing is said when the folders exist.
    assert main(argv) in (0, 3, 4)
    assert "created folder" not in capsys.readouterr().err
