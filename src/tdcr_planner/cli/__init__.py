"""The ``tdcr-planner`` command line.

Each sub-command lives in its own module under :mod:`tdcr_planner.cli.commands`
with a ``register(subparsers)`` function that adds its parser and sets
``func(args) -> int``. Errors in user input (:class:`~tdcr_planner.errors.InputError`
and its subclasses, a file that cannot be read or written) and refusals to move
(:class:`~tdcr_planner.errors.SafetyError`) are reported in one line with exit 2
(or the command's own code); any other exception is a bug in tdcr-planner: its
traceback is printed with a line saying so, exit 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sqlite3
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError, SafetyError
from ..io.ranges import flag

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["main", "parse_vector", "load_robot", "add_robot_option", "add_engine_options", "CliError",
           "make_output_folder", "which_obstacles", "obstacles_touched", "OBSTACLE_NUMBERING",
           "add_plan_scene_option", "check_plan_scene", "print_scene_hash", "add_json_option",
           "print_written"]

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS = ("fk", "ik", "plan", "scenes", "run", "demo", "reproduce", "benchmark", "sim_server", "move",
            "estimate", "calibrate", "view", "animate", "export")

EXIT_USAGE = 2
EXIT_BUG = 1
#: What a command killed by SIGPIPE exits with in a shell, so `set -o pipefail` sees the same.
EXIT_BROKEN_PIPE = 128 + 13


class CliError(Exception):
    """A user-facing error: printed as one line, ``PROG: error: message``, exit code ``code``.

    ``prog`` is the command that refused (``"tdcr-planner view"`` for a sub-command's bad
    arguments), so the line names it once.
    """

    def __init__(self, message: str, code: int = EXIT_USAGE, prog: str = "tdcr-planner"):
        super().__init__(message)
        self.code = code
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse takes "-48.5,65,292.8" for an option (only a lone number like "-48.5" counts as
        # a value), so `ik --tip -48.5,65,292.8` failed with "expected one argument". No option
        # here starts with a digit: anything that does is a value, such as a vector.
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):  # one line, not usage + traceback
        raise CliError(message, prog=self.prog)


def parse_vector(text: str, n: int, name: str) -> np.ndarray:
    """Parse ``"a,b,c"`` into n finite floats, each in the flag's range
    (:data:`~tdcr_planner.io.ranges.VECTOR_FLAG_RANGES`); CliError naming the option otherwise."""
    from ..io.ranges import VECTOR_FLAG_RANGES

    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise CliError(f"{name} must be {n} comma-separated numbers, got {text!r}") from None
    if values.size != n or not np.all(np.isfinite(values)):
        raise CliError(f"{name} must be {n} comma-separated finite numbers, got {text!r}")
    allowed = VECTOR_FLAG_RANGES[name]
    for i, (v, r) in enumerate(zip(values, allowed if isinstance(allowed, tuple) else (allowed,) * n,
                                   strict=True)):
        if r.outside(v):
            raise CliError(f"{name}[{i}] = {v:g} is out of range (allowed: {r})")
    return values


def add_robot_option(parser: argparse.ArgumentParser) -> None:
    """The ``--robot FILE`` option every robot-using command has."""
    parser.add_argument("--robot", metavar="FILE", type=Path, default=None,
                        help="robot TOML file (default: the paper-like built-in robot)")


def add_engine_options(parser: argparse.ArgumentParser, default: str) -> None:
    """``--workers N`` or ``--scheduler ADDRESS``: where a command's runs execute (its ``Engine``).

    ``default`` says what happens with neither.
    """
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=flag("--workers"), default=None, metavar="N",
                       help=f"worker processes of an embedded Dask LocalCluster (default: {default})")
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="use a running Dask cluster")


def add_plant_option(parser: argparse.ArgumentParser) -> None:
    """The ``--plant friction|cosserat`` option of the commands that simulate the robot."""
    from ..sim.models import PLANT_MODELS

    parser.add_argument("--plant", choices=PLANT_MODELS, default=None,
                        help="simulated robot: friction (the 42-vertebra chain) or cosserat (the Cosserat "
                             "rod); default: the robot file's [plant] model, else friction")


def make_output_folder(path: Path, folder: bool = False) -> Path:
    """Create the missing folder an output option names, saying so on stderr; returns ``path``.

    The one rule of every command's output options (``--out``, ``--log``, ``--plot``,
    ``--report``, ...): a missing folder is created and ``tdcr-planner: created folder X`` is
    printed. ``folder``: ``path`` is itself a folder (``--out DIR``), else its parent is. Each
    command calls this once its inputs are checked, just before its first write.
    """
    where = path if folder else path.parent
    if not where.exists():
        where.mkdir(parents=True, exist_ok=True)
        print(f"tdcr-planner: created folder {where}", file=sys.stderr)
    return path


def add_json_option(parser: argparse.ArgumentParser, what: str) -> None:
    """The ``--json`` flag: print ``what`` as one JSON object instead of a line of text."""
    parser.add_argument("--json", action="store_true", help=f"print {what} as one JSON object")


def print_written(args: argparse.Namespace, **details: object) -> None:
    """Say what a file-writing command (``view``, ``animate``) wrote: ``wrote OUT``, or with ``--json``
    one object ``{"wrote": [OUT], "input": INPUT, "kind": "plan"|"run", **details}``.

    ``wrote`` is a list as in ``plan``'s output; ``kind`` follows the input's suffix, as the
    commands read it (``.json`` a plan file, ``.csv`` a run log).
    """
    if not args.json:
        print(f"wrote {args.out}")
        return
    import json

    kind = "plan" if args.input.suffix.lower() == ".json" else "run"
    print(json.dumps({"wrote": [str(args.out)], "input": str(args.input), "kind": kind, **details}))


def which_obstacles(obstacles: Sequence[int]) -> str:
    """``"none"``, or the count and the obstacles' numbers: ``"2 (#0, #3)"``."""
    if not obstacles:
        return "none"
    return f"{len(obstacles)} ({', '.join(f'#{j}' for j in obstacles)})"


#: How every message numbers obstacles: from 0, in the scene file's order, as the run log's
#: per-obstacle columns (``est_gap_K``, ``true_gap_K``) and sim-server's report number them.
OBSTACLE_NUMBERING = "#K counts from 0 in the scene file's order, as the run log's est_gap_K"


def obstacles_touched(intruded: Sequence[int], below: Sequence[int], scene: Scene) -> str:
    """``"obstacles intruded: 1 (#2) of 5; below the 2 mm clearance: 1 (#2)"``: the obstacles a true
    body entered and those it came closer to than the scene's clearance, with
    :data:`OBSTACLE_NUMBERING` after them when any is named."""
    text = (f"obstacles intruded: {which_obstacles(intruded)} of {scene.n_obstacles}; "
            f"below the {scene.clearance:g} mm clearance: {which_obstacles(below)}")
    return f"{text} ({OBSTACLE_NUMBERING})" if len(intruded) or len(below) else text


def add_shape_model_option(parser: argparse.ArgumentParser) -> None:
    """The ``--shape-model paper|model.toml`` option of the commands that estimate the shape."""
    parser.add_argument("--shape-model", default="paper", metavar="paper|model.toml",
                        help="shape model of the UKF: paper (the paper's linear-curvature model, default) or "
                             "a model.toml written by `tdcr-planner calibrate`")


def add_refiner_option(parser: argparse.ArgumentParser, more: str = "") -> None:
    """The ``--refiner NAME`` option (a name of ``tdcr_planner.control.CONTROLLERS``, default mpc)."""
    from ..control import CONTROLLERS

    parser.add_argument("--refiner", default="mpc",
                        help=f"one of: {', '.join(CONTROLLERS)} (default: mpc{more})")


def check_refiner(name: str) -> None:
    """CliError (exit 2) unless ``name`` is one of ``CONTROLLERS``: before anything is loaded or contacted."""
    from ..control import CONTROLLERS

    if name not in CONTROLLERS:
        raise CliError(f"unknown --refiner {name!r} (valid: {', '.join(CONTROLLERS)})")


def add_plan_scene_option(parser: argparse.ArgumentParser) -> None:
    """``--use-plan-scene``: on a udp:// link, take the plan file's own scene (:func:`check_plan_scene`)."""
    parser.add_argument("--use-plan-scene", action="store_true",
                        help="with --link udp://...: certify against the plan file's own scene (without "
                             "it, a real robot's run needs --scene: the world the robot is really in)")


def check_plan_scene(link: str, scene: str | None, use_plan_scene: bool) -> None:
    """CliError unless the scene of a run on a real robot (``udp://``) is given or explicitly the plan's.

    A plan file's scene can be edited after planning with nothing to tell (its hash is recomputed
    by whoever edits it); the obstacles a real robot meets are the user's to name."""
    if use_plan_scene and scene is not None:
        raise CliError("--use-plan-scene and --scene exclude each other: give one")
    if str(link).startswith("udp://") and scene is None and not use_plan_scene:
        raise CliError(f"--link {link} needs --scene (the obstacles the robot is really among), or "
                       "--use-plan-scene to certify against the plan file's own scene")


def print_scene_hash(link: str, scene: Scene, quiet: bool) -> None:
    """On a udp:// link, say on stderr which scene the motion is certified against (its SHA-256)."""
    from ..io.files import content_sha256

    if str(link).startswith("udp://") and not quiet:
        print(f"tdcr-planner: scene {scene.name!r}, SHA-256 {content_sha256(scene.to_dict())}",
              file=sys.stderr)


def load_robot(path: Path | None) -> Robot:
    """The robot named by ``--robot`` (built-in default when None), ``[plant]`` table included."""
    from ..pipeline import load_robot as load

    return load(path)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered sub-command."""
    parser = _Parser(prog="tdcr-planner", description="Plan and execute collision-free motion of "
                     "two-segment tendon-driven continuum robots (Yuan et al., Sensors 2026).")
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"tdcr-planner {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f".commands.{name}", __package__).register(sub)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Our own warnings as one ``tdcr-planner: warning:`` line; others as Python shows them."""
    from ..pipeline import UncertifiedMotionWarning

    if issubclass(category, UncertifiedMotionWarning):
        print(f"tdcr-planner: warning: {message}", file=sys.stderr if file is None else file)
    else:
        _python_show_warning(message, category, filename, lineno, file, line)


_python_show_warning = warnings.showwarning


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            args = build_parser().parse_args(argv)
            return int(args.func(args) or 0)
    except BrokenPipeError:
        # The reader went away (`tdcr-planner ... | head`): not an error to report. Python would
        # complain again flushing stdout at exit, so stdout goes to devnull first.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except CliError as exc:
        print(f"{exc.prog}: error: {exc}", file=sys.stderr)
        return exc.code
    # OSError: a file that cannot be read or written. SafetyError: a refusal no command gave its own
    # code is the user's to act on, like bad input (exit 2).
    except (InputError, SafetyError, OSError) as exc:
        print(f"tdcr-planner: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("tdcr-planner: interrupted", file=sys.stderr)
        return 130
    except sqlite3.DatabaseError as exc:  # a results database damaged after it was opened
        print(f"tdcr-planner: error: the results database is damaged or not one ({exc})", file=sys.stderr)
        return EXIT_USAGE
    except Exception:  # noqa: BLE001 - anything else is our bug: keep its traceback for the report
        traceback.print_exc()
        print(f"tdcr-planner: internal error (this is a bug in tdcr-planner {_version()}, not in your input; "
              "please report it with the traceback above)", file=sys.stderr)
        return EXIT_BUG


def _version() -> str:
    from .. import __version__

    return __version__

