"""One self-contained HTML report of a run: `python -m evo_aor.report RUN_DIR [--out report.html]`.

The page opens with the run's settings (task, mutator, model, evidence preset, arm, budgets), then a
summary and an island table, the strategy families each island held over time, the population plots
(`evo_aor.analysis.plots`), the lineage of the best program, every program with its mutator's words, the best
program's source with a diff from its seed program, and key frames (agentview beside the side view)
of a few of its remaining failures. Those frames come from RUN_DIR/frames when the run saved them
for that program and seed; otherwise the failed seeds are run again with frames into a temporary
directory (the same program and seed give the same episode). Images are inlined as base64 PNG, so
the file can be mailed or archived on its own.

The page is laid out for a laptop screen: tables and code wrap within its width, and long text
(reasoning, notes, diagnoses, strategies) is collapsed to a one-line summary that opens on a click.
"""

from __future__ import annotations

import base64
import difflib
import html
import io
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from evo_aor import analysis
from evo_aor.analysis import plots
from evo_aor.analysis.figure_style import title_of
from evo_aor.runs.results import Run, episode_config, load
from evo_aor.runs.rundir import parse_key_frame_file_name, program_file, program_frames_dir, seed_frames_dir

MAX_FRAMES_PER_EPISODE = 8
SUMMARY_CHARS = 80  # longer text is collapsed to a one-line summary of about this length
WORD_CHARS = 24  # a cell with more text than this may break inside its words to keep the table narrow
SPLIT_ORDER = {"search": 0, "selection": 1, "held_out": 2}
KEY_FRAME_WHY = {"start": "first step", "phase": "phase change", "interval": "periodic", "last": "last step"}
STYLE = """
* { box-sizing: border-box; }
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1250px; padding: 0 1.5em; color: #222; }
h1 { font-size: 1.6em; margin-bottom: .3em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
.settings { display: grid; grid-template-columns: max-content minmax(0, 1fr) max-content minmax(0, 1fr);
  gap: .25em 1em; margin: 0; padding: .8em 1em; background: #f5f7fa; border: 1px solid #dde3ea; }
.settings dt { font-weight: 600; color: #444; } .settings dd { margin: 0; overflow-wrap: anywhere; }
table { border-collapse: collapse; font-size: .9em; margin: .5em 0; max-width: 100%; }
td, th { border: 1px solid #ddd; padding: .25em .5em; text-align: left; vertical-align: top;
  overflow-wrap: break-word; }
td.words { min-width: 8em; overflow-wrap: anywhere; } td.long { min-width: 12em; overflow-wrap: anywhere; }
th { background: #f3f3f3; }
tr.more td { border-top: none; padding: .1em .5em .4em 1.5em; overflow-wrap: anywhere; }
details > summary { cursor: pointer; }
details .full { white-space: pre-wrap; margin-top: .3em; }
img { max-width: 100%; height: auto; }
figure { margin: .8em 0; } figcaption { font-size: .85em; color: #555; }
pre { background: #f7f7f7; padding: .8em; font-size: .85em; white-space: pre-wrap; overflow-wrap: anywhere; }
.diff .add { background: #e6ffec; } .diff .del { background: #ffebe9; } .diff .hunk { color: #0550ae; }
.frames { display: flex; flex-wrap: wrap; gap: .8em; }
.frames figure { margin: 0; max-width: 512px; }
.note { color: #555; }
@media (max-width: 1100px) { body { padding: 0 .8em; } table { font-size: .8em; } td, th { padding: .2em .35em; } }
"""


@dataclass(frozen=True)
class KeyFrame:
    """One saved key frame of an episode: both views at one step."""

    step: int
    why: str  # start, phase, interval, last
    phase: str
    agentview: Path
    side: Path


@dataclass(frozen=True)
class FailedEpisode:
    """A failed episode of the reported program, with its key frames (possibly none)."""

    split: str
    seed: int
    failure: str
    frames: tuple[KeyFrame, ...]
    rerun: bool  # True when the frames come from running the seed again


def key_frames(seed_dir: Path) -> tuple[KeyFrame, ...]:
    """The key frames saved by `run_episode(..., frames_dir)` in one seed's directory, by step."""
    pairs: dict[tuple[int, str, str], dict[str, Path]] = {}
    for path in seed_dir.glob("*.png"):
        step, why, phase, camera = parse_key_frame_file_name(path.name)
        pairs.setdefault((step, why, phase), {})[camera] = path
    return tuple(
        KeyFrame(step, why, phase, views["agentview"], views["side"])
        for (step, why, phase), views in sorted(pairs.items())
        if "agentview" in views and "side" in views
    )


def failed_episodes(run: Run, program_id: int, limit: int, workdir: Path) -> list[FailedEpisode]:
    """Up to `limit` failed episodes of a program (search seeds first), with key frames."""
    score_id = int(run.programs.loc[run.programs["id"] == program_id, "score_id"].iloc[0])
    evaluations = run.evaluations
    failed = evaluations[(evaluations["program_id"] == score_id) & ~evaluations["success"]]
    failed = failed.sort_values(["split", "seed"], key=lambda c: c.map(SPLIT_ORDER) if c.name == "split" else c)
    episodes = []
    for row in failed.head(limit).itertuples():
        saved = [seed_frames_dir(program_frames_dir(run.path, p), int(row.seed)) for p in (program_id, score_id)]
        found = next((key_frames(d) for d in saved if d.is_dir() and key_frames(d)), ())
        rerun = not found
        if rerun:
            found = _rerun_with_frames(run, program_id, int(row.seed), workdir)
        episodes.append(FailedEpisode(row.split, int(row.seed), str(row.failure or row.failure_mode), found, rerun))
    return episodes


def _rerun_with_frames(run: Run, program_id: int, seed: int, workdir: Path) -> tuple[KeyFrame, ...]:
    from evo_aor.sim.episode import run_episode  # the simulator stack, only when an episode must run

    frames_dir = program_frames_dir(workdir, program_id)
    run_episode(_source(run, program_id), run.config["task"], seed, episode_config(run), frames_dir)
    return key_frames(seed_frames_dir(frames_dir, seed))


def _source(run: Run, program_id: int) -> str:
    return program_file(run.path, program_id).read_text()


# == HTML pieces ==================================================================================


class RawHtml(str):
    """HTML made by this module, put into a table cell as it is."""


def _figure_html(figure, note: str) -> str:
    """A plot as a <figure>: the PNG with its title as alt text, the title and `note` as its caption."""
    title = title_of(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    caption = f"<b>{html.escape(title)}</b>: {html.escape(note)}"
    return f"<figure>{_img(buffer.getvalue(), title)}<figcaption>{caption}</figcaption></figure>"


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _escape(text: str) -> str:
    """Text as HTML; in longer text, a line-break opportunity after each underscore (names like
    fingers_hit_cubeB_during_grasp), while a short name stays on one line."""
    escaped = html.escape(text)
    return escaped.replace("_", "_<wbr>") if len(text) > WORD_CHARS else escaped


def _text_html(text: str, summary: str | None = None) -> str:
    """Text as HTML; a long or multi-line one collapsed to a one-line summary (`summary`, else its
    start), the full text one click away."""
    if len(text) <= SUMMARY_CHARS and "\n" not in text:
        return _escape(text)
    line = " ".join((summary or text).split())
    if len(line) > SUMMARY_CHARS:
        line = line[:SUMMARY_CHARS].rsplit(" ", 1)[0] + " …"
    return f'<details><summary>{_escape(line)}</summary><div class="full">{_escape(text)}</div></details>'


def _cell_html(value) -> str:
    if isinstance(value, RawHtml):
        return value
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() else f"{value:.3g}"
    return _text_html(str(value))


def _td(cell: str) -> str:
    """A cell whose words stay whole when short; long text (collapsed or not) may break anywhere."""
    if "<details" in cell:
        return f'<td class="long">{cell}</td>'
    return f'<td class="words">{cell}</td>' if len(cell) > WORD_CHARS else f"<td>{cell}</td>"


def _table_html(frame: pd.DataFrame, more: list[str] | None = None) -> str:
    """A table that keeps to the page's width, long cells collapsed. `more`: per row, text for a
    full-width line under it (long text gets the page's width there instead of a narrow column)."""
    head = "".join(f"<th>{html.escape(str(column))}</th>" for column in frame.columns)
    rows = []
    for i, row in enumerate(frame.itertuples(index=False)):
        rows.append("<tr>" + "".join(_td(_cell_html(value)) for value in row) + "</tr>")
        if more and more[i]:
            rows.append(f'<tr class="more"><td colspan="{len(frame.columns)}">{_cell_html(more[i])}</td></tr>')
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _settings_html(settings: pd.DataFrame) -> str:
    """The run's settings as a compact grid of name and value pairs."""
    pairs = "".join(
        f"<dt>{html.escape(name)}</dt><dd>{_escape(value)}</dd>" for name, value in settings.itertuples(index=False)
    )
    return f'<dl class="settings">{pairs}</dl>'


def _programs_html(run: Run) -> str:
    """Every program, with its strategy and the mutator's reason on a collapsed line under it."""
    table = analysis.programs_table(run)
    words = [
        RawHtml(_text_html(f"Strategy: {strategy}" + (f"\n\nReason: {reason}" if reason else ""), strategy))
        for strategy, reason in zip(table.pop("strategy"), table.pop("note"), strict=True)
    ]
    table["parents"] = table["parents"].map(_ids)
    return _table_html(table.rename(columns={"id": "program"}), words)


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids)) or "-"


def _lineage_html(lineage: pd.DataFrame) -> str:
    """The lineage's rows, oldest first, each with the mutator's reason on a collapsed line under it."""
    table = pd.DataFrame(
        {
            "program": lineage["id"],
            "parents": lineage["parents"].map(_ids),
            "island": lineage["island"],
            "generation": lineage["generation"],
            "kind": lineage["kind"],
            "family": lineage["family"],
            "search": lineage["search"],
            "change vs parent": lineage["change"].map(lambda c: "" if math.isnan(c) else f"{c:+.0%}"),
            "confidence": lineage["confidence"],
            "diagnosis": lineage["diagnosis"],
            "other children": lineage["other_children"],
        }
    )
    return _table_html(table, list(lineage["note"]))


def _family_table(run: Run) -> pd.DataFrame:
    """The families each island held: from and until (candidates proposed), most members at once."""
    spans = analysis.family_spans(run)
    until = spans["until_candidates"].astype(str).where(~spans["held_at_end"], "the end")
    return pd.DataFrame(
        {
            "island": spans["island"],
            "family": spans["family"],
            "from (candidates)": spans["since_candidates"],
            "until (candidates)": until,
            "most members": spans["members"],
        }
    )


def _diff_html(before: str, after: str, before_name: str, after_name: str) -> str:
    lines = list(difflib.unified_diff(before.splitlines(), after.splitlines(), before_name, after_name, lineterm=""))
    if not lines:
        return '<p class="note">identical to its seed program</p>'
    classes = {"+": "add", "-": "del", "@": "hunk"}
    body = "\n".join(f'<span class="{classes.get(line[:1], "")}">{html.escape(line)}</span>' for line in lines)
    return f'<pre class="diff">{body}</pre>'


def _frames_html(episode: FailedEpisode) -> str:
    where = "run again with frames" if episode.rerun else "frames saved by the run"
    head = f"<h3>{episode.split} seed {episode.seed}</h3>"
    head += (
        f'<p>{html.escape(episode.failure)} <span class="note">({where}; each frame: agentview | side view)</span></p>'
    )
    if not episode.frames:
        return head + '<p class="note">no key frames</p>'
    frames = list(episode.frames)
    if len(frames) > MAX_FRAMES_PER_EPISODE:  # keep the first, the last, and evenly spaced ones between
        keep = np.linspace(0, len(frames) - 1, MAX_FRAMES_PER_EPISODE).round().astype(int)
        frames = [frames[i] for i in sorted(set(keep))]
    figures = []
    for frame in frames:
        views = [cv2.imread(str(path)) for path in (frame.agentview, frame.side)]
        png = cv2.imencode(".png", np.hstack(views))[1].tobytes()
        caption = (
            f"seed {episode.seed}, step {frame.step}, phase {frame.phase} ({KEY_FRAME_WHY.get(frame.why, frame.why)})"
        )
        figures.append(f"<figure>{_img(png, caption)}<figcaption>{html.escape(caption)}</figcaption></figure>")
    return head + f'<div class="frames">{"".join(figures)}</div>'


def render(run: Run, failures: int = 2) -> str:
    """The report's HTML for a loaded run, re-running up to `failures` failed seeds for frames."""
    best = analysis.best_program(run)
    title = f"evo-aor run {run.path.name}"
    parts = [f"<h1>{html.escape(title)}</h1>", _settings_html(analysis.settings(run))]
    parts += ["<h2>Summary</h2>", _table_html(analysis.results_summary(run))]
    parts += ["<h2>Islands</h2>", _table_html(analysis.island_table(run))]
    lineage = analysis.lineage(run, best) if best is not None else None
    sections = [
        (
            "Strategy families per island",
            plots.families(run),
            "the families each island's members held over the run, a restart ending them",
            _table_html(_family_table(run)),
        ),
        (
            "Best so far",
            plots.best_so_far(run),
            "each island's best on its confirmed (search + selection) seeds with a 95% Wilson band, against "
            "candidates proposed, episodes run and LLM calls made; migrations and restarts marked",
            "",
        ),
        (
            "Lineage of the best program",
            plots.lineage(run, best, lineage),
            "its ancestors, oldest at the top: the first-parent line on the left, crossover partners right of it",
            _lineage_html(lineage) if lineage is not None else "",
        ),
        (
            "Diversity over time",
            plots.diversity(run),
            "strategy families and behaviour descriptors (family x dominant failure) held by each island",
            "",
        ),
        (
            "Failure modes per generation",
            plots.failure_modes(run),
            "the search episodes of each generation's programs, by outcome",
            "",
        ),
        (
            "Timeline: migrations, restarts and other events",
            plots.timeline(run),
            "the run's events per island against wall-clock minutes",
            "",
        ),
        (
            "Confidence vs score change",
            plots.confidence(run),
            "each child's stated confidence against its success change over its parent on shared search seeds",
            "",
        ),
        (
            "Tokens, cost and episodes spent",
            plots.spend(run),
            "episodes per split, LLM tokens and cost, accumulated over wall-clock minutes",
            "",
        ),
    ]
    for heading, figure, note, after in sections:
        parts += [f"<h2>{heading}</h2>", _figure_html(figure, note), after]
    parts += ["<h2>Programs</h2>", _programs_html(run)]
    parts.append("<h2>Best program</h2>")
    if best is None:
        parts.append('<p class="note">no best program yet</p>')
    else:
        parts += _best_program_html(run, best, failures)
    body = "\n".join(parts)
    head = '<meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">'
    head += f"<title>{html.escape(title)}</title><style>{STYLE}</style>"
    return f"<!doctype html>\n<html><head>{head}</head>\n<body>\n{body}\n</body></html>\n"


def _best_program_html(run: Run, best: int, failures: int) -> list[str]:
    """The best program's source (collapsed), its diff from its seed program, and its remaining failures."""
    founder, source = analysis.founder_of(run, best), _source(run, best)
    lines = len(source.splitlines())
    parts = [f"<details><summary>program {best}: programs/{best:05d}.py ({lines} lines)</summary>"]
    parts += [f"<pre>{html.escape(source)}</pre></details>", f"<h3>Diff from its seed program ({founder})</h3>"]
    parts.append(_diff_html(_source(run, founder), source, f"program {founder} (seed)", f"program {best}"))
    parts.append("<h2>Remaining failures of the best program</h2>")
    with tempfile.TemporaryDirectory(prefix="evo-aor-report-") as workdir:
        episodes = failed_episodes(run, best, failures, Path(workdir))
        parts += [_frames_html(episode) for episode in episodes]
    score = analysis.scores(run, SPLIT_ORDER)[best]
    if score.successes == score.n:
        parts.append(f'<p class="note">none: it succeeded on all {score.n} seeds it ran</p>')
    elif not episodes:
        parts.append(f'<p class="note">{score.n - score.successes} failed episode(s), not shown</p>')
    return parts


def write_report(run_dir: str | Path, out: str | Path | None = None, failures: int = 2) -> Path:
    """Write the report of a run directory (default RUN_DIR/report.html); returns its path."""
    run = load(run_dir)
    path = Path(out) if out else run.path / "report.html"
    path.write_text(render(run, failures), encoding="utf-8")
    return path
