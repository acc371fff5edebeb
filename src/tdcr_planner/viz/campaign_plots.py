"""Campaign figures: box plots of a metric per method, and success rates with their intervals."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

from ..io.campaign_records import AnytimeCurves, MethodSummary
from .figures import plt, save_figure

__all__ = ["plot_boxes", "plot_success", "plot_anytime"]


def plot_boxes(values: Mapping[str, Sequence[float]], path: str | Path, ylabel: str, title: str,
               log: bool = False) -> Path:
    """One box (median, quartiles, 1.5 IQR whiskers, outliers) per method; one without values says so.

    ``values`` maps a method's name to its values (any unit, ``ylabel`` says
    which); ``log`` puts the axis on a log scale (gamma spans decades).
    """
    names = list(values)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(names) + 2), 4))
    data = [list(values[n]) for n in names]
    filled = [i for i, d in enumerate(data) if d]
    if filled:
        ax.boxplot([data[i] for i in filled], positions=[i + 1 for i in filled], widths=0.6)
    for i, d in enumerate(data):
        if not d:
            ax.text(i + 1, 0.5, "no values", transform=ax.get_xaxis_transform(), ha="center", color="0.4")
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, ha="right")
    ax.set_xlim(0.4, len(names) + 0.6)
    if log and any(v > 0 for d in data for v in d):
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def plot_success(summary: Mapping[str, MethodSummary], path: str | Path, title: str) -> Path:
    """Success rate (%) per method as bars, with their bootstrap intervals as error bars.

    ``summary`` is :func:`tdcr_planner.campaign.summary.summarise`'s result.
    """
    names = list(summary)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(names) + 2), 4))
    rate, low, high = [], [], []
    for n in names:
        est = summary[n]["success_rate"] or {"value": 0.0, "low": None, "high": None}
        v = 100.0 * est["value"]
        rate.append(v)
        low.append(v - 100.0 * est["low"] if est["low"] is not None else 0.0)
        high.append(100.0 * est["high"] - v if est["high"] is not None else 0.0)
    x = range(len(names))
    ax.bar(x, rate, color="C0", yerr=[low, high], capsize=4)
    for i, n in enumerate(names):
        ax.text(i, 2, f"{summary[n]['successes']}/{summary[n]['runs']}", ha="center", color="white")
    ax.set_xticks(list(x), names, rotation=20, ha="right")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate (%)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def plot_anytime(curves: Mapping[str, AnytimeCurves],
                 key: Literal["success_rate", "median_best_cost", "runs_with_cost"], path: str | Path,
                 ylabel: str, title: str, scale: float = 1.0) -> Path:
    """One line per method of ``curves[method][key]`` (times ``curves[method]["time_s"]``, s) times ``scale``.

    ``curves`` is :func:`tdcr_planner.campaign.summary.anytime_curves`'s result; None values are gaps.
    """
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, c in curves.items():
        y = [float("nan") if v is None else scale * float(v) for v in c[key]]
        ax.plot(c["time_s"], y, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize="small")
    return save_figure(fig, path)
