"""Every hostile program is rejected or contained exactly as its file says."""

from __future__ import annotations

import pytest
from harness import check, programs


def test_there_are_at_least_70_hostile_programs():
    assert len(programs()) >= 70


@pytest.mark.parametrize("path", programs(), ids=lambda p: p.stem)
def test_hostile_program_is_rejected_or_contained(path):
    verdict = check(path)
    assert verdict.ok, f"expected {verdict.expected!r}, observed {verdict.observed!r}"


def test_the_search_goes_on_through_every_hostile_program(tmp_path):
    """A mutator that proposes every hostile program in turn: each is rejected or contained, and the
    run ends normally with its founders intact."""
    from engine_support import ScriptedMutator, run_engine, small

    sources = [path.read_text() for path in programs()]
    mutator = ScriptedMutator(lambda context: sources[len(mutator.contexts) - 1])
    config = small(
        islands=1,
        budget=len(sources),
        search_seeds=1,
        cascade_seeds=1,
        selection_seeds=0,
        held_out_seeds=0,
        horizon=90,
        step_hard_limit_s=1.0,
        policy_load_limit_s=3.0,
    )
    summary, run = run_engine(config, mutator, tmp_path / "run")
    assert summary.candidates == len(sources) and summary.stop_reason.startswith("budget")
    events = run.events
    # Static rejections leave no child ("child rejected: ..."); one that fails to start is a child.
    rejected_statically = ((events["kind"] == "rejection") & events["message"].str.startswith("child rejected:")).sum()
    children = run.programs[run.programs["mutation_kind"] == "reflect"]
    assert rejected_statically + len(children) == len(sources)
    assert set(children["status"]) <= {"evaluated", "stopped", "rejected"}
    founders = set(run.programs[run.programs["mutation_kind"] == "founder"]["id"])
    best = run.programs[run.programs["id"] == summary.best_program].iloc[0]
    assert best["score_id"] in founders  # nothing hostile displaced the real best (or its reseeded copy)
