"""The figures of an ablation (arms side by side), drawn like the run figures of `plots`."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import PercentFormatter

from evo_aor import analysis
from evo_aor.analysis import Ablation
from evo_aor.analysis import figure_style as style


def ablation_curves(ablation: Ablation) -> Figure:
    """Per arm: the mean over repeats of the run's best confirmed success against candidates, with a
    95% interval (Student-t over repeats; Wilson when there is one repeat)."""
    curves = analysis.ablation_curves(ablation)
    figure = Figure(figsize=(8, 4.2), layout="constrained")
    ax = figure.subplots()
    ax.set_title("Best so far per arm")
    if curves.empty or curves["mean"].isna().all():
        style.say(ax, "no finished arm-repeat yet")
        return figure
    for i, (arm, group) in enumerate(curves.groupby("arm", sort=False)):
        runs = int(group["runs"].iloc[0])
        ax.step(group["candidates"], group["mean"], where="post", color=style.colour(i), label=f"{arm} (n = {runs})")
        ax.fill_between(
            group["candidates"], group["low"], group["high"], step="post", color=style.colour(i), alpha=0.15
        )
    ax.axhline(ablation.target, color="0.5", linestyle=":", label=f"target {ablation.target:.0%}")
    style.rates(ax)
    style.counts(ax, "x")
    ax.set_xlabel(style.AXES["candidates"])
    ax.set_ylabel("best confirmed success (%), mean over repeats")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return figure


def ablation_held_out(ablation: Ablation) -> Figure:
    """Final held-out success of each run's best per arm: the mean with its interval, and every repeat."""
    table, per_run = analysis.ablation_table(ablation), analysis.ablation_runs(ablation)
    figure = Figure(figsize=(6, 4.2), layout="constrained")
    ax = figure.subplots()
    ax.set_title("Final held-out success per arm (dots: repeats)")
    if per_run["held_out"].isna().all():
        style.say(ax, "no held-out scores yet")
        return figure
    for i, row in enumerate(table.itertuples()):
        low, high = (row.low, row.high) if not math.isnan(row.low) else (row.pooled_low, row.pooled_high)
        ax.bar(i, row.held_out_mean, color=style.colour(i), alpha=0.5, width=0.6)
        if not math.isnan(low):
            error = [[row.held_out_mean - low], [high - row.held_out_mean]]
            ax.errorbar(i, row.held_out_mean, error, color="k", capsize=6)
        values = per_run[per_run["arm"] == row.arm]["held_out"]
        ax.scatter(i + np.linspace(-0.12, 0.12, len(values)), values, color="k", s=18, zorder=3)
    ax.set_xticks(range(len(table)), table["arm"])
    ax.set_ylim(0, 1.05)
    ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
    ax.set_xlabel("arm")
    ax.set_ylabel("held-out success of the best program (%)")
    return figure


def ablation_budget(ablation: Ablation) -> Figure:
    """Candidates each run needed before its best reached the target; runs that never did sit above
    the budget line."""
    per_run = analysis.ablation_runs(ablation)
    budget = int(ablation.manifest.get("search", {}).get("budget", 0))
    figure = Figure(figsize=(6, 4.2), layout="constrained")
    ax = figure.subplots()
    ax.set_title("Budget to reach the target (above the line: never)")
    if per_run.empty:
        style.say(ax, "no finished arm-repeat yet")
        return figure
    arms = list(ablation.arms)
    for i, arm in enumerate(arms):
        values = per_run[per_run["arm"] == arm]["candidates_to_target"].to_numpy(float)
        shown = np.where(np.isfinite(values), values, budget * 1.1 + 1)
        ax.scatter(i + np.linspace(-0.12, 0.12, len(values)), shown, color=style.colour(i), s=40, zorder=3)
        median = float(np.median(values)) if len(values) else math.nan
        if math.isfinite(median):
            ax.hlines(median, i - 0.25, i + 0.25, color="k", label="median" if i == 0 else None)
    ax.axhline(budget, color="0.5", linestyle=":", label=f"budget {budget}")
    ax.set_xticks(range(len(arms)), arms)
    ax.set_xlabel("arm")
    ax.set_ylabel(f"candidates to reach {ablation.target:.0%} (count)")
    style.counts(ax)
    ax.set_ylim(-0.5, budget * 1.1 + 2)
    ax.legend(loc="best")
    return figure
