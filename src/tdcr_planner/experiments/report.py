"""``reproduce all``: every table of the paper into one folder, with a readable REPORT.md.

Each table runs into its own sub-folder (``DIR/table2`` ...). A table that
fails is reported in REPORT.md with its error and the others still run, so a
long reproduction never loses what it has already computed.
"""

from __future__ import annotations

import platform
import re
import time
import traceback
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from .. import experiments
from ..campaign.engine import Engine
from ..io.files import atomic_write_text, write_json
from ..io.wording import plural

__all__ = ["reproduce_all", "render_report"]

#: Summary keys that describe how a table was run (shown under it in the report).
_SETTINGS = ("settings", "runs", "seeds", "scene", "scenes", "configurations", "rrt_budget_s",
             "spacing_mm")
_LINK = re.compile(r"(!?\[[^\]]*\]\()(?!https?:|/|#)([^)]+)\)")


def _inline(markdown: str, folder: str) -> str:
    """A table's Markdown placed in REPORT.md: headings one level down, links into its folder."""
    markdown = _LINK.sub(lambda m: f"{m.group(1)}{folder}/{m.group(2)})", markdown)
    return re.sub(r"^(#+) ", lambda m: "#" + m.group(1) + " ", markdown, flags=re.M)


def _natural_key(path: Path) -> list:
    """A file name's sort key with its digit runs as numbers, so fig9 comes before fig10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _setting(value) -> str:
    """A setting as a reader writes it: yes/no, not True/False; a list without its brackets."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list | tuple):
        return ", ".join(map(str, value))
    return str(value)


def render_report(out_dir: Path, results: dict, quick: bool, runs: int | None) -> str:
    """The text of REPORT.md for the tables in ``results`` (name -> summary or error).

    Each table's verdict is said once, in its own section (its Markdown, or
    a verdict line when its Markdown does not hold it); the overview at the
    top gives each table's short ``outcome``. With ``quick``, the settings each
    table ran with (its ``quick_settings``) are listed at the top.
    """
    from .. import __version__

    mode = "quick mode (`--quick`)" if quick else "full settings"
    if runs:
        mode += f", {plural(runs, 'run')} per method (`--runs`)"
    lines = [
        "# tdcr-planner: reproduction of Yuan et al., Sensors 2026, 26(4), 1129",
        "",
        f"Generated {datetime.now(UTC):%Y-%m-%d %H:%M UTC} by tdcr-planner {__version__} "
        f"(Python {platform.python_version()}, {platform.machine()}), {mode}.",
        "",
    ]
    if quick:
        lines += ["Quick mode runs fewer seeds and shorter searches than the paper's protocol, for a first "
                  "look; its numbers are noisier than a full run's:", ""]
        lines += [f"- {name}: {res['quick_settings']}" for name, res in results.items()
                  if "quick_settings" in res]
        lines.append("")
    lines += [
        "Every number below was measured in this run; the paper's numbers stand beside ours. "
        "The paper's experiments ran on hardware; ours run on the simulated friction robot of "
        "`tdcr_planner.sim` and on our built-in scenes (the paper gives neither the obstacle positions "
        "nor the robot's full dimensions), so the comparison is of effects, not of exact values.",
        "",
        "| table | outcome | time (s) |",
        "|---|---|---|",
    ]
    for name, res in results.items():
        outcome = res.get("outcome", res.get("verdict", "")) if "error" not in res else "FAILED"
        lines.append(f"| [{name}](#{name}) | {outcome} | {res.get('wall_time_s', float('nan')):.0f} |")
    for name, res in results.items():
        lines += ["", f'<a id="{name}"></a>', ""]
        folder = out_dir / name
        md_files = sorted(folder.glob("*.md"))
        if "error" in res or not md_files:
            lines += [f"## {name}", ""]
        if "error" in res:
            lines += [f"This table failed: `{res['error']}`", "", "```", res.get("traceback", ""), "```"]
            continue
        texts = [md.read_text() for md in md_files]
        for text in texts:
            lines += [_inline(text, name), ""]
        verdict = res.get("verdict", "")
        if verdict and not any(verdict in text for text in texts):
            lines += [f"**Verdict.** {verdict}", ""]
        shown = "\n".join(lines)
        for png in sorted(folder.glob("*.png"), key=_natural_key):
            if f"{name}/{png.name}" not in shown:
                lines += [f"![{png.stem}]({name}/{png.name})", ""]
        settings = [f"{k} = {_setting(res[k])}" for k in _SETTINGS
                    if k in res and not isinstance(res[k], dict)]
        if settings:
            lines += ["Settings and seeds: " + "; ".join(settings) + ".", ""]
    return "\n".join(lines) + "\n"


@experiments.reports_progress("reproduce all")
def reproduce_all(out_dir: Path, runs: int | None, quick: bool,
                  progress: Callable[[float, str], None], engine: Engine | None = None) -> dict:
    """Run every registered table into ``out_dir/<table>`` and write REPORT.md and summary.json.

    Each table runs its runs on ``engine`` (default: in this process).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = sorted(experiments.TABLES)
    results: dict[str, dict] = {}
    for i, name in enumerate(names):
        def sub(fraction, text="", i=i, name=name):
            progress((i + min(max(fraction, 0.0), 1.0)) / len(names), f"{name} {text}")

        t0 = time.perf_counter()
        try:
            summary = dict(experiments.get_table(name)(out_dir / name, runs, quick, sub, engine=engine))
        except Exception as exc:  # one table's failure must not lose the others
            summary = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        summary["wall_time_s"] = time.perf_counter() - t0
        results[name] = summary
        # Written after every table, so an interrupted run keeps the finished ones.
        write_json(out_dir / "summary.json", results)
        atomic_write_text(out_dir / "REPORT.md", render_report(out_dir, results, quick, runs))
    progress(1.0, "done")
    return {"report": str(out_dir / "REPORT.md"),
            "verdicts": {k: v.get("verdict", v.get("error")) for k, v in results.items()},
            "failed": [k for k, v in results.items() if "error" in v]}
