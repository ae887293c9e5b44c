"""The run analysis, the HTML report, episode videos and the ablation, on real runs."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import sqlite3

import cv2
import imageio.v3 as iio
import numpy as np
import pytest
from engine_support import ISLANDS_DIR

from evo_aor import ablate, analysis, replay, report
from evo_aor.analysis import plots
from evo_aor.analysis.figure_style import title_of
from evo_aor.cli import run_cli
from evo_aor.config import SearchConfig
from evo_aor.paths import CHECKOUT
from evo_aor.runs.results import load

SECTIONS = [
    "Summary",
    "Islands",
    "Strategy families per island",
    "Best so far",
    "Lineage of the best program",
    "Diversity over time",
    "Failure modes per generation",
    "Timeline: migrations, restarts and other events",
    "Confidence vs score change",
    "Tokens, cost and episodes spent",
    "Programs",
    "Best program",
    "Remaining failures of the best program",
]


def images(html: str) -> list[np.ndarray]:
    """Every inlined image, decoded."""
    found = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    return [cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR) for data in found]


def fails_cleanly(main, argv, capsys, message):
    assert run_cli(main, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err


# == the analysis agrees with the engine ============================================================


def test_the_analysis_reads_the_run_as_the_engine_ran_it(small_run):
    run, summary = load(small_run.path), small_run.summary
    assert len(analysis.candidate_times(run)) == summary.candidates == 4
    best = analysis.best_program(run)
    assert best == summary.best_program
    assert analysis.final_island_bests(run) == {row["island"]: row["best"] for row in summary.islands}
    assert analysis.held_out(run, best) == summary.held_out[best]
    spent = analysis.spent_at(run, [analysis.run_end(run)]).iloc[0]
    assert spent["candidates"] == 4 and spent["episodes"] == summary.episodes and spent["llm_calls"] == 0
    lineage = analysis.lineage(run)
    assert lineage["id"].iloc[-1] == best and lineage["kind"].iloc[0] == "founder"
    assert analysis.founder_of(run, best) == lineage["id"].iloc[0]
    modes = analysis.failure_modes(run)
    assert modes.to_numpy().sum() == (run.evaluations["split"] == "search").sum()


# == report =========================================================================================


def test_the_report_is_one_self_contained_html_file(small_run, tmp_path):
    out = tmp_path / "report.html"
    assert run_cli(report.main, [str(small_run.path), "--out", str(out)]) == 0
    html = out.read_text()
    for section in SECTIONS:
        assert f"<h2>{section}</h2>" in html, section
    assert "Diff from its seed program" in html
    decoded = images(html)
    # Every figure decodes, at least 6 inches wide at 90 dpi (a statement in words is a short strip).
    assert len(decoded) >= 8 and all(image is not None and image.shape[1] >= 540 for image in decoded)
    assert re.findall(r'<img[^>]+src="(?!data:)', html) == []  # nothing outside the file
    best = small_run.summary.best_program
    assert "STRATEGY = " in html and f"program {best}:" in html
    # The settings open the page, before the summary.
    assert html.index('<dl class="settings">') < html.index("<h2>Summary</h2>")


EXAMPLE = "results/examples/inbox-stack"  # an inbox LLM run: long reasoning, no token counts


def values(table) -> dict[str, str]:
    return dict(zip(table.iloc[:, 0], table["value"], strict=True))


def test_the_report_header_names_evidence_model_arm_and_budgets_or_says_why_not(small_run, tmp_path):
    inbox = load(EXAMPLE)
    settings, spent = values(analysis.settings(inbox)), values(analysis.results_summary(inbox))
    assert settings["mutator"] == "llm (inbox)" and settings["arm"] == "1 island"
    assert settings["budget"] == "6 candidates" and settings["LLM call limit"] == "none"
    assert settings["evidence"] == "not recorded in the run's config"
    assert settings["model"] == "not recorded: inbox replies are written outside the run"
    # Tokens of an inbox run are unknown, not zero.
    assert spent["LLM calls"] == "6 (inbox)"
    assert spent["tokens and cost"] == "unknown: the inbox backend has no token counts (its replies are files)"
    assert not any(v in ("0 / 0", "$0.00") for v in spent.values())

    # Keys a newer run records: the evidence preset, the arm, and who answered (its manifest).
    newer = tmp_path / "inbox-stack"
    shutil.copytree(CHECKOUT / EXAMPLE, newer)
    with (newer / "config.toml").open("a") as config:
        config.write('evidence = "paper"\narm = "single"\n')
    (newer / "manifest.toml").write_text('model = "a multimodal model, request folder only"\n')
    settings = values(analysis.settings(load(newer)))
    assert settings["evidence"] == "paper" and settings["arm"] == "single: 1 island"
    assert settings["model"] == "a multimodal model, request folder only"

    tune = load(small_run.path)
    settings, spent = values(analysis.settings(tune)), values(analysis.results_summary(tune))
    no_llm = "does not apply: a tune run makes no LLM calls"
    assert [settings[k] for k in ("model", "evidence", "LLM call limit", "cost limit")] == [no_llm] * 4
    assert settings["arm"] == "2 islands" and settings["episode limit"] == "none"
    assert spent["LLM calls, tokens, cost"] == "none: a tune run makes no LLM calls"


def test_an_ablation_run_shows_its_arm_and_each_island_its_families(tiny_ablation):
    single, islands = (load(tiny_ablation.path / f"{arm}-r0") for arm in ("single", "islands"))
    assert analysis.arm_text(single) == "single: single lineage (one island, always mutating the current best)"
    assert analysis.arm_text(islands) == "islands: 2 islands"
    # The single lineage's one island was founded with both seed programs: two families lived there.
    spans = analysis.family_spans(single)
    assert list(zip(spans["island"], spans["family"], strict=True)) == [(0, "blind"), (0, "grasp")]
    assert spans["held_at_end"].all() and (spans["until_candidates"] == 2).all()
    figure = plots.families(single)
    ax = figure.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["island 0: blind", "island 0: grasp"]
    assert len(ax.patches) == 2 and all(float(t).is_integer() for t in ax.get_xticks())


def panel_texts(figure) -> list[str]:
    """The words written in a figure's panels, each on one line."""
    return [" ".join(text.get_text().split()) for ax in figure.axes for text in ax.texts]


def test_every_figure_has_a_title_count_axes_integer_ticks_and_flat_data_in_words(small_run):
    inbox, tune = load(EXAMPLE), load(small_run.path)
    for run in (inbox, tune):
        best = analysis.best_program(run)
        for figure in (
            plots.families(run),
            plots.best_so_far(run),
            plots.lineage(run, best),
            plots.diversity(run),
            plots.failure_modes(run),
            plots.timeline(run),
            plots.confidence(run),
            plots.spend(run),
        ):
            title = title_of(figure)
            assert title
            drawn = [ax for ax in figure.axes if ax.axison]  # a lineage drawing or a statement has no axes
            if drawn:
                assert any(ax.get_xlabel() for ax in drawn) and any(ax.get_ylabel() for ax in drawn), title
    # The inbox run held one family all along: said in words, not drawn as a flat line at 1.
    diversity = plots.diversity(inbox)
    families, descriptors = diversity.axes[:2]
    assert "constant: every island held 1 strategy family throughout" in panel_texts(diversity)
    assert not families.lines and descriptors.lines
    assert all(float(t).is_integer() for t in descriptors.get_yticks())
    assert "(count)" in descriptors.get_ylabel()
    outcomes = plots.failure_modes(inbox).axes[0]
    assert all(float(t).is_integer() for t in (*outcomes.get_xticks(), *outcomes.get_yticks()))
    assert "unknown: the inbox backend has no token counts (its replies are files)" in panel_texts(plots.spend(inbox))
    # The tune run: one family per island and no best that ever changed, each said in one line.
    assert panel_texts(plots.families(tune)) == [
        "Each island held one strategy family from its founding to the end: island 0: blind; island 1: grasp."
    ]
    assert panel_texts(plots.confidence(tune)) == ["A tune run makes no LLM calls."]


def test_the_report_shows_key_frames_of_the_best_programs_remaining_failures(failing_run):
    assert run_cli(report.main, [str(failing_run), "--failures", "2"]) == 0  # written to RUN_DIR/report.html
    html = (failing_run / "report.html").read_text()
    seeds = re.findall(r"<h3>search seed (\d+)</h3>", html)
    assert len(seeds) == 2
    assert html.count("run again with frames") == 2
    frames = [image for image in images(html) if image.shape == (256, 512, 3)]  # agentview | side
    assert len(frames) >= 4  # at least the start and the last step of each episode
    # Under every frame: its seed, step and phase.
    captions = re.findall(r"<figcaption>seed (\d+), step \d+, phase ([^ <]+) \(([^)<]+)\)</figcaption>", html)
    assert len(captions) == len(frames) and {seed for seed, _, _ in captions} == set(seeds)
    assert all(phase for _, phase, _ in captions)


# == replay =========================================================================================


def test_replay_writes_a_readable_video_of_a_runs_program(small_run, tmp_path, capsys):
    video = tmp_path / "episode.mp4"
    spec = f"{small_run.path}:{small_run.summary.best_program}"
    assert run_cli(replay.main, [spec, "--seed", "5", "--horizon", "12", "--video", str(video)]) == 0
    assert "wrote" in capsys.readouterr().out
    frames = iio.imread(video)  # every frame, decoded
    assert frames.shape == (12 + 20, 320, 512, 3)  # 12 steps, then the outcome held for a second at 20 fps
    assert np.abs(frames[0].astype(int) - frames[11].astype(int)).mean() > 0.5  # the arm moved


def test_replay_writes_a_gif_of_a_program_file(tmp_path):
    video = tmp_path / "episode.gif"
    argv = [str(ISLANDS_DIR / "lift" / "blind.py"), "--task", "lift", "--seed", "2", "--horizon", "6", "--fps", "5"]
    assert run_cli(replay.main, [*argv, "--video", str(video)]) == 0
    frames = iio.imread(video)
    # 6 steps, then the outcome held for a second; GIF stores the identical held frames once or a few times.
    assert frames.shape[1:3] == (320, 512) and 6 < len(frames) <= 6 + 5


# == ablation =======================================================================================


def test_the_ablation_runs_each_arm_on_the_same_seeds_and_prints_its_table(tiny_ablation, capsys):
    rows = {line.split()[0]: line.split() for line in tiny_ablation.stdout.splitlines()[1:3]}
    assert set(rows) == {"single", "islands"} and all(row[1] == "1" for row in rows.values())
    configs = {arm: load(tiny_ablation.path / f"{arm}-r0").config for arm in ("single", "islands")}
    assert configs["single"]["single_lineage"] and not configs["islands"]["single_lineage"]
    assert configs["single"]["seed"] == configs["islands"]["seed"] == 0
    assert configs["single"]["budget"] == configs["islands"]["budget"] == 2
    for arm in ("single", "islands"):
        done = json.loads((tiny_ablation.path / f"{arm}-r0" / analysis.ARM_RUN_DONE).read_text())
        held = analysis.held_out(load(tiny_ablation.path / f"{arm}-r0"), done["best_program"])
        assert done["held_out"] == {"successes": held.successes, "n": held.n} and held.n == 2
        assert rows[arm][4] == f"{held.successes}/{held.n}"

    # Run again: finished arm-repeats are skipped, nothing is evaluated twice.
    def evaluations():
        counts = []
        for arm in ("single", "islands"):
            with sqlite3.connect(tiny_ablation.path / f"{arm}-r0" / "run.sqlite") as db:
                counts.append(db.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0])
        return counts

    before = evaluations()
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert run_cli(ablate.main, tiny_ablation.argv) == 0
    assert capsys.readouterr().err.count("finished earlier, skipped") == 2
    assert evaluations() == before
    assert out.getvalue().splitlines()[:3] == tiny_ablation.stdout.splitlines()[:3]
    # The same directory with other settings is refused.
    changed = [*tiny_ablation.argv, "--search-seeds", "3"]
    fails_cleanly(ablate.main, changed, capsys, "was made with other settings (search_seeds differ)")


def test_repeats_differ_in_seed_and_arms_share_it(tmp_path):
    planned = ablate.plan(SearchConfig(task="lift", seed=7), ["single", "islands"], 2, tmp_path)
    assert [(p.arm, p.repeat, p.config.seed, p.config.single_lineage) for p in planned] == [
        ("single", 0, 7, True),
        ("islands", 0, 7, False),
        ("single", 1, 8, True),
        ("islands", 1, 8, False),
    ]
    assert {p.path.name for p in planned} == {"single-r0", "islands-r0", "single-r1", "islands-r1"}


# == bad input: one line, exit code 2 ===============================================================


def test_report_and_replay_take_a_run_path_given_from_the_project_root(tmp_path, monkeypatch):
    # As a user types it from the checkout, while the working directory is elsewhere (a notebook's).
    monkeypatch.chdir(tmp_path)
    example = "results/examples/inbox-lift"
    out = tmp_path / "report.html"
    assert run_cli(report.main, [example, "--failures", "0", "--out", str(out)]) == 0
    assert "<h2>Summary</h2>" in out.read_text()
    target = replay.resolve(f"{example}:6")
    assert target.task == "lift" and target.label == "inbox-lift:6" and "class Controller" in target.program.source


def test_report_bad_input(tmp_path, capsys):
    fails_cleanly(report.main, [str(tmp_path / "nope")], capsys, "no such run directory")
    fails_cleanly(report.main, [str(tmp_path)], capsys, "is not an evo-aor run")
    fails_cleanly(report.main, [str(tmp_path), "--failures", "many"], capsys, "invalid int value")


def test_replay_bad_input(small_run, tmp_path, capsys):
    program, video = str(ISLANDS_DIR / "lift" / "blind.py"), str(tmp_path / "v.mp4")
    cases = [
        ([f"{small_run.path}:999", "--video", video], "has no program 999"),
        ([f"{tmp_path / 'nope'}:3", "--video", video], "no such run directory"),
        ([f"{small_run.path}:1", "--task", "stack", "--video", video], "is from a lift run, not stack"),
        ([program, "--task", "stak", "--video", video], "unknown task 'stak'"),
        ([program, "--task", "lift", "--seed", "-1", "--video", video], "bad seed '-1'"),
        ([program, "--task", "lift", "--seed", "x", "--video", video], "bad seed 'x'"),
        ([program, "--video", video], "give --task"),
        ([str(tmp_path / "missing.py"), "--task", "lift", "--video", video], "no such program file"),
        ([program, "--task", "lift", "--video", str(tmp_path / "v.avi")], "--video must end in .mp4 or .gif"),
        ([program, "--task", "lift"], "the following arguments are required: --video"),
    ]
    for argv, message in cases:
        fails_cleanly(replay.main, argv, capsys, message)
    assert not (tmp_path / "v.mp4").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["lift", "--repeats", "0"], "--repeats must be at least 1"),
        (["lift", "--budget", "0"], "budget must be a positive integer"),
        (["lift", "--arms", "single,genetic"], "unknown arm 'genetic'"),
        (["lift", "--arms", "single,single"], "--arms needs distinct arms"),
        (["stak"], "unknown task 'stak'"),
        (["lift", "--target", "1.5"], "--target must be in (0, 1]"),
        (["lift", "--repeats", "two"], "invalid int value: 'two'"),
        (["lift", "--single-lineage"], "unrecognized arguments: --single-lineage"),
    ],
)
def test_ablate_bad_input_writes_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "ablation"
    fails_cleanly(ablate.main, [*argv, "--mutator", "tune", "--out", str(out)], capsys, message)
    assert not out.exists()
