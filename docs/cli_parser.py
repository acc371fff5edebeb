"""The ``tdcr-planner`` parser as the CLI reference page reads it (``guide/cli.rst``).

sphinx-argparse renders help texts as reStructuredText, in which a bare ``*`` (``every *.toml``)
starts emphasis; the texts are plain for ``--help``, so they are escaped here, not at their source.
"""

import argparse

from tdcr_planner.cli import build_parser


def _escape(parser: argparse.ArgumentParser) -> None:
    for action in parser._actions:
        if action.help:
            action.help = action.help.replace("*", r"\*")
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _escape(sub)


def parser() -> argparse.ArgumentParser:
    """The CLI's parser with reStructuredText-safe help texts."""
    p = build_parser()
    _escape(p)
    return p
