"""The CLI's error split: the user's mistakes are one line and exit 2, our bugs keep their traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tdcr_planner import cli
from tdcr_planner.errors import ConfigError, InputError, NotCertifiedError


def _fk_raising(monkeypatch, exc: BaseException) -> None:
    """Make ``tdcr-planner fk`` raise ``exc``, as a command's body would."""
    from tdcr_planner.cli.commands import fk

    def broken(args):
        raise exc

    monkeypatch.setattr(fk, "run", broken)


@pytest.mark.parametrize("exc", [ConfigError("robot.toml: [geometry] l1 must be > 0"),
                                 InputError("popsize must be >= 4, got 2"),
                                 # a refusal no command gave its own code: exit 2, as before it
                                 # stopped being an InputError
                                 NotCertifiedError("the plan is not certified collision-free", None),
                                 FileNotFoundError(2, "No such file or directory", "scene.toml")])
def test_user_errors_are_one_line_exit_2(monkeypatch, capsys, exc):
    _fk_raising(monkeypatch, exc)
    code = cli.main(["fk", "--q", "0,0,0,0,0"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("tdcr-planner: error: ") and err.count("\n") == 1
    assert "Traceback" not in err


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast"), KeyError("q11"),
                                 ZeroDivisionError("division by zero")])
def test_internal_errors_keep_their_traceback_exit_1(monkeypatch, capsys, exc):
    _fk_raising(monkeypatch, exc)
    code = cli.main(["fk", "--q", "0,0,0,0,0"])
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback (most recent call last)" in err and type(exc).__name__ in err
    assert "this is a bug in tdcr-planner" in err


def test_a_bad_value_from_the_library_is_an_input_error(capsys):
    # A library function's argument check (here the DE population) reaches the user as exit 2.
    code = cli.main(["plan", "--scene", "case1", "--popsize", "1", "--out", "/dev/null"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "popsize" in err


def test_a_reader_that_stops_early_ends_the_command_quietly():
    # `tdcr-planner ... | head`: the closed pipe is no error to report (exit 141, as SIGPIPE gives).
    code = ("import sys\nfrom tdcr_planner.cli import main\n"
            "sys.exit(main(['fk', '--q', '0,0,0,0,0']))")
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    with subprocess.Popen([sys.executable, "-c", code], **pipes) as proc:
        proc.stdout.close()  # the reader is gone before the command prints
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=60) == 141
    assert err == ""
