"""Progress bars: drawn on a terminal's stderr only, never into a pipe or a file, never with --quiet."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

from helpers import QUICK_PLAN
from tdcr_planner.cli import main
from tdcr_planner.cli.progress import fraction_progress, progress_bar

#: What a percentage bar of fraction_progress shows (tqdm's "  50%|" in front of the bar).
BAR = "%|"


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal, keeping what is written."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def tty_stderr(monkeypatch):
    """Call it in the test to make sys.stderr a terminal (a fixture's own patch would not last: pytest
    sets sys.stderr to its capture again when the test's call starts)."""
    def patch() -> _Terminal:
        stream = _Terminal()
        monkeypatch.setattr(sys, "stderr", stream)
        return stream

    return patch


def _report(**options) -> None:
    with fraction_progress("work", **options) as progress:
        progress(0.5, "half way")
        progress(1.0, "done")


def test_fraction_progress_draws_a_percentage_bar_on_a_terminal(tty_stderr):
    stream = tty_stderr()
    _report()
    text = stream.getvalue()
    assert "work: 100%|" in text and "done" in text
    assert text.endswith("\n")  # closed: what the command prints next starts a line of its own
    assert "/100" not in text  # a fraction, not a count of 100 items


def test_no_bar_with_quiet_even_on_a_terminal(tty_stderr):
    stream = tty_stderr()
    _report(quiet=True)
    with progress_bar(10, "count", quiet=True) as bar:
        bar.update(10)
    assert stream.getvalue() == ""


def test_no_bar_when_stderr_is_not_a_terminal(monkeypatch):
    stream = io.StringIO()  # a pipe or a file: isatty() is false
    monkeypatch.setattr(sys, "stderr", stream)
    _report()
    with progress_bar(None, "count") as bar:
        bar.update(3)
    assert stream.getvalue() == ""


def test_out_of_range_fractions_are_clipped(tty_stderr):
    stream = tty_stderr()
    with fraction_progress("work") as progress:
        progress(-0.5)
        progress(7.0, "x" * 500)  # a long text is cut, the bar stays on one line
    line = stream.getvalue().rstrip("\n").split("\r")[-1]
    assert "100%|" in line and len(line) < 200


def test_plan_animate_and_view_draw_on_a_terminal(tty_stderr, tmp_path, plan_dict):
    import json

    stream = tty_stderr()
    plan = tmp_path / "p.json"
    assert main(["plan", "--scene", "case1", *QUICK_PLAN, "--out", str(plan)]) in (0, 3)
    assert "plan code: 100%|" in stream.getvalue()
    path = tmp_path / "d.json"
    path.write_text(json.dumps(plan_dict))
    assert main(["animate", str(path), "--out", str(tmp_path / "a.gif"), "--max-frames", "4"]) == 0
    assert "frame 4/4" in stream.getvalue()
    assert main(["view", str(path), "--out", str(tmp_path / "v.html"), "--max-frames", "5"]) == 0
    assert "frame 5/5" in stream.getvalue()
    before = stream.getvalue()
    assert main(["animate", str(path), "--out", str(tmp_path / "b.gif"), "--max-frames", "4", "--quiet"]) == 0
    assert stream.getvalue() == before


def test_commands_print_no_bar_into_captured_stderr(tmp_path, capsys):
    assert main(["plan", "--scene", "case1", *QUICK_PLAN, "--out", str(tmp_path / "p.json")]) in (0, 3)
    assert BAR not in capsys.readouterr().err


def _run_on_a_terminal(*args: str, columns: int = 100) -> tuple[int, str]:
    """Run Python with ``args`` in a process whose stderr is a pseudo-terminal; its exit code and stderr."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24 if columns else 0, columns, 0, 0))
    proc = subprocess.Popen([sys.executable, *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave, cwd=Path(__file__).parent)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the other end closed (Linux raises EIO)
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    return proc.wait(timeout=120), b"".join(chunks).decode(errors="replace")


@pytest.mark.slow  # two planning processes
def test_a_real_terminal_gets_the_bar_and_quiet_silences_it(tmp_path):
    plan = ["-m", "tdcr_planner.cli", "plan", "--scene", "case1", *QUICK_PLAN,
            "--out", str(tmp_path / "p.json")]
    code, err = _run_on_a_terminal(*plan)
    assert code in (0, 3) and "plan code: 100%|" in err
    code, err = _run_on_a_terminal(*plan, "--quiet")
    assert code in (0, 3) and BAR not in err


def test_a_terminal_that_reports_no_width_still_gets_a_bar():
    # A pseudo-terminal nobody sized says 0 columns: tqdm alone would draw an empty line there.
    script = ("from tdcr_planner.cli.progress import fraction_progress\n"
              "with fraction_progress('work') as progress:\n    progress(1.0, 'done')\n")
    code, err = _run_on_a_terminal("-c", script, columns=0)
    assert code == 0 and "work: 100%|" in err and "done" in err


def test_plan_and_run_campaign_draw_their_own_bar_on_a_terminal(tty_stderr, tmp_path):
    import tdcr_planner as tp
    from tdcr_planner.campaign import Engine, parse_methods

    stream = tty_stderr()
    robot, scene = tp.load_robot(), tp.load_scene("case1")
    tp.plan(robot, scene, rng=0, maxiter=3, popsize=4)
    assert "plan code: 100%|" in stream.getvalue() and stream.getvalue().endswith("\n")
    before = stream.getvalue()
    tp.plan(robot, scene, rng=0, maxiter=3, popsize=4, progress=False)
    calls = []
    tp.plan(robot, scene, rng=0, maxiter=3, popsize=4, progress=lambda f, text: calls.append(f))
    assert stream.getvalue() == before and calls[-1] == 1.0  # a callable is called instead
    # A campaign's bar counts its runs; its plans draw none of their own.
    tp.run_campaign(robot, [scene], parse_methods("code:preset=paper:maxiter=2"), tmp_path / "r.db", runs=2,
                    engine=Engine(workers=1))
    text = stream.getvalue()[len(before):]
    assert "campaign: 100%|" in text and "2/2 runs, 0 failed" in text and "plan code" not in text
    # The commands pass their own bar (silenced by --quiet): the library draws none beside it.
    before = stream.getvalue()
    plan = ["plan", "--scene", "case1", *QUICK_PLAN, "--out", str(tmp_path / "p.json"), "--quiet"]
    assert main(plan) in (0, 3)
    assert main(["benchmark", "--scenes", "case1", "--methods", "code:preset=paper:maxiter=2",
                 "--workers", "1", "--db", str(tmp_path / "b.db"), "--quiet"]) == 0
    assert BAR not in stream.getvalue()[len(before):]


def test_a_notebook_kernel_is_watched_and_a_pipe_is_not(monkeypatch):
    import types

    from tdcr_planner.io.progress import reporting, watched

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not watched()
    with reporting(True, "x") as report:
        assert report is None
    kernel = types.SimpleNamespace(config={"IPKernelApp": {"connection_file": "k.json"}})
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: kernel))
    assert watched()
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: None))
    assert not watched()  # IPython imported in a plain script: no kernel


def test_a_reproduced_table_draws_its_own_bar_on_a_terminal(tty_stderr, tmp_path):
    from tdcr_planner.experiments import reports_progress

    @reports_progress("table_x")
    def run(out_dir, runs, quick, progress, engine=None):
        progress(0.5, "half way")
        progress(1.0, "done")
        return {"out": out_dir, "runs": runs}

    stream = tty_stderr()
    assert run(str(tmp_path)) == {"out": tmp_path, "runs": None}
    assert "table_x: 100%|" in stream.getvalue()
    before, calls = stream.getvalue(), []
    run(tmp_path, 2, False, False)
    run(tmp_path, 2, False, lambda fraction, text: calls.append((fraction, text)))
    assert stream.getvalue() == before and calls == [(0.5, "half way"), (1.0, "done")]


def test_simulate_reports_its_cycles_to_a_progress_callable():
    import tdcr_planner as tp

    plan = tp.Plan.load("tests/data/case3_plan_seed1.json")
    seen = []
    run = tp.simulate(plan, seed=0, settings=tp.SimulationSettings(
        max_cycles=8, progress=lambda fraction, text: seen.append((fraction, text))))
    assert len(seen) == run.cycles == 8
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and 0 < fractions[0] and seen[-1][1] == "cycle 8"
