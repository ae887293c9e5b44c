"""One self-contained HTML report of a run: `python -m evo_aor.report RUN_DIR [--out report.html]`.

The page holds a summary and an island table, the population plots (`evo_aor.plots`), the lineage of
the best program, its source with a diff from its seed program, and key frames (agentview beside the
side view) of a few of its remaining failures. Those frames come from RUN_DIR/frames when the run
saved them for that program and seed; otherwise the failed seeds are run again with frames into a
temporary directory (the same program and seed give the same episode). Images are inlined as base64
PNG, so the file can be mailed or archived on its own.
"""

from __future__ import annotations

import base64
import difflib
import html
import io
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from evo_aor import analysis, plots
from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.paths import existing_path
from evo_aor.results import Run, episode_config, load
from evo_aor.rundir import parse_key_frame_file_name, program_file, program_frames_dir, seed_frames_dir

MAX_FRAMES_PER_EPISODE = 8
SPLIT_ORDER = {"search": 0, "selection": 1, "held_out": 2}
STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1250px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; font-size: .9em; margin: .5em 0; }
td, th { border: 1px solid #ddd; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
img { max-width: 100%; }
pre { background: #f7f7f7; padding: .8em; overflow-x: auto; font-size: .85em; }
.diff .add { background: #e6ffec; } .diff .del { background: #ffebe9; } .diff .hunk { color: #0550ae; }
.frames { display: flex; flex-wrap: wrap; gap: .8em; }
.frames figure { margin: 0; } .frames figcaption { font-size: .8em; color: #555; }
.note { color: #555; }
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
    from evo_aor.episode import run_episode  # the simulator stack, only when an episode must run

    frames_dir = program_frames_dir(workdir, program_id)
    run_episode(_source(run, program_id), run.config["task"], seed, episode_config(run), frames_dir)
    return key_frames(seed_frames_dir(frames_dir, seed))


def _source(run: Run, program_id: int) -> str:
    return program_file(run.path, program_id).read_text()


# == HTML pieces ==================================================================================


def _figure_html(figure) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    return _img(buffer.getvalue())


def _img(png: bytes, alt: str = "") -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _table_html(frame: pd.DataFrame, index: bool = False) -> str:
    return frame.to_html(index=index, border=0, na_rep="", float_format=lambda v: f"{v:.3g}")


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
    head += f'<p>{html.escape(episode.failure)} <span class="note">({where})</span></p>'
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
        caption = f"step {frame.step}, {frame.why}, phase {frame.phase} (agentview | side)"
        figures.append(f"<figure>{_img(png, caption)}<figcaption>{html.escape(caption)}</figcaption></figure>")
    return head + f'<div class="frames">{"".join(figures)}</div>'


def render(run: Run, failures: int = 2) -> str:
    """The report's HTML for a loaded run, re-running up to `failures` failed seeds for frames."""
    best = analysis.best_program(run)
    title = f"evo-aor run {run.path.name}"
    parts = [f"<h1>{html.escape(title)}</h1>", "<h2>Summary</h2>", _table_html(analysis.summary(run))]
    parts += ["<h2>Islands</h2>", _table_html(analysis.island_table(run))]
    lineage = analysis.lineage(run, best) if best is not None else None
    lineage_html = _table_html(lineage.drop(columns=["main_line", "rate"])) if lineage is not None else ""
    sections = [
        ("Best so far", plots.best_so_far(run), ""),
        ("Lineage of the best program", plots.lineage(run, best, lineage), lineage_html),
        ("Diversity over time", plots.diversity(run), ""),
        ("Failure modes per generation", plots.failure_modes(run), ""),
        ("Timeline: migrations, restarts and other events", plots.timeline(run), ""),
        ("Confidence vs score change", plots.confidence(run), ""),
        ("Tokens, cost and episodes spent", plots.spend(run), ""),
    ]
    for heading, figure, after in sections:
        parts += [f"<h2>{heading}</h2>", _figure_html(figure), after]
    parts.append("<h2>Best program</h2>")
    if best is None:
        parts.append('<p class="note">no best program yet</p>')
    else:
        founder = analysis.founder_of(run, best)
        parts += [f"<p>program {best}: programs/{best:05d}.py</p>", f"<pre>{html.escape(_source(run, best))}</pre>"]
        parts += [
            f"<h3>Diff from its seed program ({founder})</h3>",
            _diff_html(_source(run, founder), _source(run, best), f"program {founder} (seed)", f"program {best}"),
        ]
        parts.append("<h2>Remaining failures of the best program</h2>")
        with tempfile.TemporaryDirectory(prefix="evo-aor-report-") as workdir:
            episodes = failed_episodes(run, best, failures, Path(workdir))
            parts += [_frames_html(episode) for episode in episodes]
        score = analysis.scores(run, SPLIT_ORDER)[best]
        if score.successes == score.n:
            parts.append(f'<p class="note">none: it succeeded on all {score.n} seeds it ran</p>')
        elif not episodes:
            parts.append(f'<p class="note">{score.n - score.successes} failed episode(s), not shown</p>')
    body = "\n".join(parts)
    head = f'<meta charset="utf-8"><title>{html.escape(title)}</title><style>{STYLE}</style>'
    return f"<!doctype html>\n<html><head>{head}</head>\n<body>\n{body}\n</body></html>\n"


def write_report(run_dir: str | Path, out: str | Path | None = None, failures: int = 2) -> Path:
    """Write the report of a run directory (default RUN_DIR/report.html); returns its path."""
    run = load(run_dir)
    path = Path(out) if out else run.path / "report.html"
    path.write_text(render(run, failures), encoding="utf-8")
    return path


def _parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m evo_aor.report", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a run directory (results/<run-id>)")
    parser.add_argument("--out", help="the HTML file to write (default RUN_DIR/report.html)")
    parser.add_argument("--failures", type=int, default=2, help="failed episodes of the best to show (default 2)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not existing_path(args.run_dir).is_dir():
        raise UsageError(f"no such run directory: {args.run_dir}")
    if args.failures < 0:
        raise UsageError(f"--failures must be 0 or more, got {args.failures}")
    path = write_report(args.run_dir, args.out, args.failures)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
