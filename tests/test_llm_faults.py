"""LLM faults during a search: each is retried, repaired or dropped, recorded, and visible in the
run's events; an endless stream of bad replies makes the mutator back off and the budget ends it."""

from __future__ import annotations

import json

import pytest
from engine_support import BLIND, llm_config
from llm_server import MessagesServer, Scripted

from evo_aor.runs.results import load
from evo_aor.search import run as search


@pytest.fixture
def server(monkeypatch):
    server = MessagesServer().start()
    monkeypatch.setenv("ANTHROPIC_BASE_URL", server.url)
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-test")
    yield server
    server.stop()


@pytest.mark.slow
def test_endless_bad_replies_back_off_and_three_in_a_row_stop_the_run(server, tmp_path):
    server.fallback = Scripted(fault="server_error", retry_after=0)
    config = llm_config(tmp_path, budget=10, max_llm_calls=8, llm_backoff_s=0.3, failure_episodes=0)
    summary = search(config, out=tmp_path / "run", quiet=True)
    run = load(tmp_path / "run")
    assert summary.failed.startswith("3 proposals in a row failed (LLM call failed: InternalServerError)")
    assert summary.children == 0 and summary.candidates == 3
    assert len(run.calls) == 3 and run.calls["error"].str.contains("500").all()
    dropped = run.events[run.events["kind"] == "dropped"]
    assert len(dropped) == 3 and dropped["message"].str.contains("LLM call failed").all()
    assert "failed" in set(run.events["kind"])
    firsts = [r.arrived for r in server.requests if r.headers.get("x-stainless-retry-count") == "0"]
    assert len(firsts) == 3
    assert firsts[1] - firsts[0] >= 0.3 and firsts[2] - firsts[1] >= 0.6  # 1x, then 2x the back-off


@pytest.mark.slow
def test_the_call_budget_ends_a_run_that_makes_children(server, tmp_path):
    good = {"diagnosis": ["x"], "reasoning": "r", "strategy": "s", "confidence": 0.5}
    server.script(
        *[Scripted(good | {"code": BLIND.replace('"speed": (0.5,', f'"speed": (0.{n},')}) for n in (6, 7, 8, 9)]
    )
    config = llm_config(tmp_path, budget=10, max_llm_calls=3, failure_episodes=0)
    summary = search(config, out=tmp_path / "run", quiet=True)
    assert summary.stop_reason == "max-llm-calls 3 reached" and summary.failed is None
    assert summary.children == 3 and len(load(tmp_path / "run").calls) == 3


@pytest.mark.slow
def test_invalid_json_oversized_programs_and_wrong_fields_are_recorded(server, tmp_path):
    good = {
        "diagnosis": ["slow"],
        "reasoning": "r",
        "strategy": "faster",
        "confidence": 0.4,
        "code": BLIND.replace('"speed": (0.5, 0.0, 1.0)', '"speed": (0.9, 0.0, 1.0)'),
    }
    server.script(
        Scripted(fault="bad_json"),  # proposal 1: a 200 that is not JSON -> dropped, nothing to repair
        Scripted(good | {"code": "#" * 250_000}),  # proposal 2: over the size limit -> repair
        Scripted(good | {"confidence": "high"}),  # wrong type -> repair
        Scripted(good),  # the second repair works
    )
    config = llm_config(tmp_path, budget=2, failure_episodes=0)
    summary = search(config, out=tmp_path / "run", quiet=True)
    run = load(tmp_path / "run")
    errors = list(run.calls["error"])
    assert "JSONDecodeError" in errors[0] or "json" in errors[0].lower()
    assert errors[1].startswith("SubmissionError") and "code" in errors[1]
    assert errors[2].startswith("SubmissionError") and "confidence" in errors[2]
    assert run.calls["error"].isna().tolist() == [False, False, False, True]
    assert summary.candidates == 2
    child = run.programs[run.programs["mutation_kind"] == "reflect"]
    assert len(child) == 1 and child.iloc[0]["confidence"] == 0.4
    assert json.loads(run.calls.iloc[1]["reply"])["tool_input"]["code"].startswith("###")
    assert "dropped" in set(run.events["kind"])
