"""The figures of the notebooks and the report, drawn with plain matplotlib from `evo_aor.analysis`.

Each function takes a run (or an ablation) and returns a `matplotlib.figure.Figure` made without
pyplot, so nothing depends on a GUI backend or global state: a notebook displays the figure it is
given, the report saves it as PNG. Every figure has a title (`figure_style.title_of`), axis labels with their
units, and integer ticks on count axes; a plot with nothing to show yet, or whose data is constant,
says so in words instead of drawing an empty or flat line.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import PercentFormatter

from evo_aor import analysis
from evo_aor.analysis import figure_style as style
from evo_aor.runs.results import Run

EVENT_STYLE = {
    "new_best": ("*", "tab:green", "new best"),
    "migration": (">", "tab:blue", "migration (arrives)"),
    "restart": ("X", "tab:red", "restart"),
    "cascade_stop": ("|", "0.5", "cascade stop"),
    "duplicate": ("d", "tab:purple", "duplicate"),
    "rejection": ("x", "tab:orange", "rejection"),
    "dropped": ("_", "tab:brown", "dropped proposal"),
}


def best_so_far(run: Run) -> Figure:
    """Each island's best confirmed success with its Wilson interval, against candidates, episodes and
    LLM calls; migrations (arrivals) and restarts are marked on the island they happened to."""
    bests, marks = analysis.island_bests(run), analysis.markers(run)
    end = analysis.spent_at(run, [analysis.run_end(run)]).iloc[0]
    if bests.empty:
        return style.statement("Best so far per island", "No island best yet.")
    if bests.groupby("island")["rate"].nunique().max() <= 1:  # flat lines: say it instead
        last = bests.groupby("island").tail(1)
        held = "; ".join(
            f"island {r.island} {r.successes}/{r.n} (now program {r.program_id})" for r in last.itertuples()
        )
        return style.statement("Best so far per island", f"No island's best success changed during the run: {held}.")
    figure = Figure(figsize=(14, 4.2), layout="constrained")
    figure.suptitle("Best so far per island")
    axes = figure.subplots(1, 3, sharey=True)
    for ax, x in zip(axes, style.AXES, strict=True):
        ax.set_xlabel(style.AXES[x])
        if x == "llm_calls" and end["llm_calls"] == 0:
            style.say(ax, analysis.no_llm_reason(run.config) or "no LLM call was made")
            continue
        for island, group in bests.groupby("island"):
            xs = np.append(group[x].to_numpy(float), end[x])
            ys = np.append(group["rate"].to_numpy(float), group["rate"].iloc[-1])
            low = np.append(group["low"].to_numpy(float), group["low"].iloc[-1])
            high = np.append(group["high"].to_numpy(float), group["high"].iloc[-1])
            colour = style.colour(int(island))
            ax.step(xs, ys, where="post", color=colour, label=f"island {island}")
            ax.fill_between(xs, low, high, step="post", color=colour, alpha=0.12, linewidth=0)
            for kind in ("migration", "restart"):
                events = marks[(marks["kind"] == kind) & (marks["island"] == island)]
                if events.empty:
                    continue
                index = np.searchsorted(group["time"].to_numpy(), events["time"].to_numpy(), side="right") - 1
                marker, _, label = EVENT_STYLE[kind]
                ax.scatter(
                    events[x], ys[np.clip(index, 0, None)], marker=marker, color=colour, edgecolor="k", s=70, zorder=3
                )
        style.rates(ax)
        style.counts(ax, "x")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("best confirmed success (%), band: 95% Wilson")
    handles, labels = axes[0].get_legend_handles_labels()
    for kind in ("migration", "restart"):
        marker, _, label = EVENT_STYLE[kind]
        handles.append(axes[0].scatter([], [], marker=marker, color="w", edgecolor="k", s=70))
        labels.append(label)
    if handles:
        figure.legend(handles, labels, loc="outside right upper")
    return figure


def lineage(run: Run, program_id: int | None = None, table: pd.DataFrame | None = None) -> Figure:
    """The ancestry of a program (default: the run's best), oldest at the top: one row per program with
    its mutation kind, search score, change against its parent and diagnosis; the first-parent line is
    the left column, other parents (crossover partners) and their ancestors the column to its right.
    `table`: `analysis.lineage(run, program_id)` when the caller has it already."""
    table = analysis.lineage(run, program_id) if table is None else table
    if table.empty:
        return style.statement("Lineage of the best program", "No best program yet.")
    figure = Figure(figsize=(12, max(2.5, 0.55 * len(table) + 1.2)), layout="constrained")
    ax = figure.subplots()
    rows = {int(r.id): i for i, r in enumerate(table.itertuples())}
    columns = {int(r.id): 0 if r.main_line else 1 for r in table.itertuples()}
    for r in table.itertuples():
        for parent in r.parents:
            if parent in rows:
                ax.annotate(
                    "",
                    xy=(columns[r.id], -rows[r.id]),
                    xytext=(columns[parent], -rows[parent]),
                    arrowprops={"arrowstyle": "->", "color": "0.5", "shrinkA": 7, "shrinkB": 7},
                )
    label_x = max(columns.values()) + 0.6
    for r in table.itertuples():
        y = -rows[r.id]
        colour = "0.6" if math.isnan(r.rate) else _rate_colour(r.rate)
        ax.scatter(columns[r.id], y, s=140, color=colour, edgecolor="k", zorder=3)
        change = "" if math.isnan(r.change) else f"  Δ {r.change:+.0%}"
        text = f"#{r.id} {r.kind} ({r.mutator}), island {r.island}: search {r.search}{change}"
        detail = "; ".join(t for t in (r.diagnosis, r.note, _confidence(r.confidence)) if t)
        if r.other_children:
            detail += f"{'; ' if detail else ''}{r.other_children} other child(ren) not kept on this line"
        ax.text(label_x, y + 0.12, text, va="center", fontsize=9, weight="bold" if r.main_line else "normal")
        if detail:
            ax.text(label_x, y - 0.22, textwrap.shorten(detail, 150), va="center", fontsize=8, color="0.3")
    ax.set_xlim(-0.5, label_x + 9)
    ax.set_ylim(-len(table) + 0.4, 0.6)
    ax.axis("off")
    best = int(table["id"].iloc[-1])
    figure.suptitle(f"Lineage of program {best} (node colour: search success, red 0% to green 100%)")
    return figure


def _rate_colour(rate: float) -> tuple[float, float, float]:
    return (1.0 - rate) * 0.85 + 0.1, rate * 0.7 + 0.2, 0.25


def _confidence(value) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else f"confidence {value:.2f}"


def diversity(run: Run) -> Figure:
    """Strategy families and behaviour descriptors held by each island's members, against candidates."""
    table = analysis.diversity(run)
    title = "Diversity over time (lines offset slightly per island)"
    if table.empty:
        return style.statement(title, "No island members yet.")
    if table["families"].nunique() == table["descriptors"].nunique() == 1:
        families, descriptors = int(table["families"].iloc[0]), int(table["descriptors"].iloc[0])
        return style.statement(
            title,
            f"Constant: every island held {families} strategy {'family' if families == 1 else 'families'} and "
            f"{descriptors} behaviour descriptor{'' if descriptors == 1 else 's'} throughout.",
        )
    end = analysis.spent_at(run, [analysis.run_end(run)]).iloc[0]["candidates"]
    figure = Figure(figsize=(12, 3.8), layout="constrained")
    figure.suptitle(title)
    axes = figure.subplots(1, 2, sharex=True)
    panels = (
        ("families", "strategy families", "strategy family"),
        ("descriptors", "behaviour descriptors", "behaviour descriptor"),
    )
    for ax, (column, title, one) in zip(axes, panels, strict=True):
        ax.set_title(f"{title} held")
        ax.set_xlabel(style.AXES["candidates"])
        ax.set_ylabel(f"{title} (count)")
        if table[column].nunique() == 1:
            count = int(table[column].iloc[0])
            style.say(ax, f"constant: every island held {count} {title if count != 1 else one} throughout")
            continue
        for island, group in table.groupby("island"):
            group = group.drop_duplicates("candidates", keep="last")  # several changes at one budget: the last
            xs = np.append(group["candidates"].to_numpy(float), end)
            ys = np.append(group[column].to_numpy(float), group[column].iloc[-1])
            ax.step(
                xs, ys + 0.04 * int(island), where="post", color=style.colour(int(island)), label=f"island {island}"
            )
        ax.set_ylim(bottom=0)
        style.counts(ax, "both")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    return figure


def families(run: Run) -> Figure:
    """Per island, the strategy families that lived there against candidates proposed: one bar per
    stretch in which at least one member held the family, from its arrival to its departure (a
    restart) or the run's end, labelled with its most members at once."""
    spans = analysis.family_spans(run)
    title = "Strategy families held per island"
    if spans.empty:
        return style.statement(title, "No island members yet.")
    per_island = spans.groupby("island")
    if (per_island.size() == 1).all() and spans["held_at_end"].all():
        held = "; ".join(f"island {r.island}: {r.family}" for r in spans.itertuples())
        return style.statement(title, f"Each island held one strategy family from its founding to the end: {held}.")
    lanes = list(dict.fromkeys(zip(spans["island"], spans["family"], strict=True)))
    colours = {family: style.colour(i) for i, family in enumerate(sorted(set(spans["family"])))}
    end = int(spans["until_candidates"].max())
    figure = Figure(figsize=(12, 1.4 + 0.32 * len(lanes)), layout="constrained")
    ax = figure.subplots()
    for r in spans.itertuples():
        lane = lanes.index((r.island, r.family))
        width = max(r.until_candidates - r.since_candidates, 0.2)  # a family held briefly stays visible
        ax.barh(lane, width, left=r.since_candidates, height=0.6, color=colours[r.family])
        ax.text(r.since_candidates + width + 0.1, lane, f"{r.members}", va="center", fontsize=8, color="0.3")
    ax.set_yticks(range(len(lanes)), [f"island {island}: {family}" for island, family in lanes])
    ax.set_ylim(len(lanes) - 0.5, -0.5)
    ax.set_ylabel("island: strategy family")
    ax.set_xlim(-0.3, end + 1)
    ax.set_xlabel(style.AXES["candidates"])
    style.counts(ax, "x")
    ax.grid(alpha=0.3, axis="x")
    ax.set_title(f"{title} (bar: while at least one member held it; number: most members at once)")
    return figure


def failure_modes(run: Run) -> Figure:
    """Search episodes per generation, stacked by outcome: success and each failure mode."""
    table = analysis.failure_modes(run)
    if table.empty:
        return style.statement("Outcomes of search episodes per generation", "No search episodes yet.")
    figure = Figure(figsize=(10, 4), layout="constrained")
    ax = figure.subplots()
    ax.set_title("Outcomes of search episodes per generation")
    bottom = np.zeros(len(table))
    generations = table.index.to_numpy()
    for i, mode in enumerate(table.columns):
        colour = "tab:green" if mode == "success" else style.colour(i + 2)
        ax.bar(generations, table[mode], bottom=bottom, color=colour, label=mode, width=0.8)
        bottom += table[mode].to_numpy()
    ax.set_xlabel("generation (children decided on the island before it; founders 0)")
    ax.set_ylabel("search episodes (count)")
    style.counts(ax, "both")
    figure.legend(loc="outside right upper")
    return figure


def timeline(run: Run) -> Figure:
    """The run's events per island against minutes since it started: new bests, migrations,
    restarts, cascade stops, duplicates, rejections and dropped proposals."""
    events = run.events[run.events["kind"].isin(EVENT_STYLE)]
    start = analysis.run_start(run)
    islands = sorted(int(i) for i in run.programs["island"].unique()) or [0]
    if events.empty:
        return style.statement("Timeline", "No events yet.")
    figure = Figure(figsize=(12, 1.2 + 0.6 * len(islands)), layout="constrained")
    ax = figure.subplots()
    ax.set_title("Timeline")
    for kind, (marker, colour, label) in EVENT_STYLE.items():
        chosen = events[events["kind"] == kind]
        if chosen.empty:
            continue
        minutes = (chosen["time"] - start) / 60
        ax.scatter(minutes, chosen["island"].fillna(-1), marker=marker, color=colour, s=60, label=label)
    for event in run.events[run.events["kind"] == "budget"].itertuples():
        ax.axvline((event.time - start) / 60, color="0.4", linestyle=":", label="budget reached")
    ax.set_yticks(islands, [str(i) for i in islands])
    ax.set_ylim(min(islands) - 0.6, max(islands) + 0.6)
    ax.set_ylabel("island")
    ax.set_xlabel("minutes since the run started")
    ax.grid(alpha=0.3, axis="x")
    figure.legend(loc="outside right upper")
    return figure


def confidence(run: Run) -> Figure:
    """The confidence a mutator stated for each child against the score change that followed."""
    table = analysis.confidence_changes(run)
    title = "Confidence vs the score change that followed"
    if run.calls.empty:
        reason = analysis.no_llm_reason(run.config) or "no LLM call was made yet"
        return style.statement(title, f"{reason[:1].upper()}{reason[1:]}.")
    if table.empty:
        return style.statement(title, f"{len(run.calls)} LLM call(s), no child with a stated confidence was scored.")
    figure = Figure(figsize=(6, 4.2), layout="constrained")
    ax = figure.subplots()
    ax.set_title(title)
    jitter = np.random.default_rng(0).uniform(-0.01, 0.01, len(table))
    for i, (kind, group) in enumerate(table.groupby("kind")):
        ax.scatter(
            group["confidence"], group["change"] + jitter[group.index], color=style.colour(i), label=kind, alpha=0.8
        )
    if len(table) >= 3:
        slope, intercept = np.polyfit(table["confidence"], table["change"], 1)
        xs = np.linspace(0, 1, 2)
        ax.plot(xs, slope * xs + intercept, color="0.4", linestyle="--", label=f"fit, slope {slope:+.2f}")
    ax.axhline(0, color="0.7", linewidth=1)
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-1.05, 1.05)
    ax.set_xlabel("stated confidence (0 to 1)")
    ax.set_ylabel("child − parent success, shared search seeds (%)")
    ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
    ax.legend(loc="best")
    return figure


def spend(run: Run) -> Figure:
    """Episodes per split, and LLM tokens and cost, accumulated over the run's wall-clock time."""
    table = analysis.spend_over_time(run)
    figure = Figure(figsize=(12, 3.8), layout="constrained")
    episodes, llm = figure.subplots(1, 2)
    figure.suptitle("Spend over the run's wall-clock time")
    episodes.set_title("Episodes per split")
    llm.set_title("LLM tokens and cost")
    if table.empty:
        style.say(episodes, "nothing spent yet")
    else:
        for split in ("search", "selection", "held_out"):
            episodes.step(table["minutes"], table[f"{split}_episodes"], where="post", label=split)
        episodes.set_xlabel("minutes since the run started")
        episodes.set_ylabel("episodes run (cumulative count)")
        style.counts(episodes)
        episodes.legend(loc="upper left")
        episodes.grid(alpha=0.3)
    reason = analysis.token_reason(run)
    if reason:
        style.say(llm, f"{'unknown' if len(run.calls) else 'none'}: {reason}")
    else:
        llm.step(table["minutes"], table["tokens"], where="post", color="tab:purple")
        llm.set_ylabel("tokens, in + out + cache (cumulative)", color="tab:purple")
        style.counts(llm)
        llm.set_xlabel("minutes since the run started")
        cost = llm.twinx()
        cost.step(table["minutes"], table["cost_usd"], where="post", color="tab:red", linestyle="--")
        cost.set_ylabel("cost (USD, dashed)", color="tab:red")
        llm.grid(alpha=0.3)
    return figure
