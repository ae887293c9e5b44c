"""What every figure of the notebooks and the report shares: colours, axis formats, and the words a
panel or figure shows instead of an empty or flat plot."""

from __future__ import annotations

import textwrap

from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator, PercentFormatter

AXES = {"candidates": "candidates proposed", "episodes": "search + selection episodes", "llm_calls": "LLM calls"}


def colour(index: int) -> str:
    return f"C{index % 10}"


def title_of(figure: Figure) -> str:
    """A figure's title: its suptitle, else the first panel title ("" if it has none)."""
    titles = [figure.get_suptitle(), *(ax.get_title() for ax in figure.axes)]
    return next((t for t in titles if t), "")


def say(ax, text: str) -> None:
    """Write `text` in an empty panel instead of a plot."""
    wrapped = textwrap.fill(text, 60)
    ax.text(0.5, 0.5, wrapped, ha="center", va="center", transform=ax.transAxes, fontsize=11, color="0.35")
    ax.tick_params(left=False, bottom=False, labelleft=False, labelbottom=False)  # shared axes keep theirs


def statement(title: str, text: str) -> Figure:
    """A figure that states in words what its data is (constant, or nothing yet), under its title."""
    figure = Figure(figsize=(12, 1.1), layout="constrained")
    ax = figure.subplots()
    ax.text(0.5, 0.5, textwrap.fill(text, 110), ha="center", va="center", transform=ax.transAxes, fontsize=11)
    ax.axis("off")
    figure.suptitle(title)
    return figure


def counts(ax, axis: str = "y") -> None:
    """Integer ticks on a count axis ("x", "y" or "both")."""
    for name in ("x", "y") if axis == "both" else (axis,):
        getattr(ax, f"{name}axis").set_major_locator(MaxNLocator(integer=True))


def rates(ax) -> None:
    """A success-rate axis in percent, 0 to 100."""
    ax.set_ylim(-0.03, 1.03)
    ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
