"""The llm mutator end to end: the real engine and workers, the real anthropic SDK against the
loopback Messages API, repair rounds, faults, records, the inbox and the replay backends."""

from __future__ import annotations

import json
import shutil
import threading
import time

import pytest
from engine_support import BLIND, llm_config
from llm_server import MessagesServer, Scripted

from evo_aor import analysis
from evo_aor.runs.results import load
from evo_aor.search import run as search

KEY = "sk-ant-test-not-a-secret"


def answer(**fields):
    base = {
        "diagnosis": ["stops_too_early"],
        "reasoning": "It never reaches the cube; go further down.",
        "strategy": "move down longer",
        "confidence": 0.6,
    }
    return base | fields


def edits(old, new):
    return [{"search": old, "replace": new}]


GOOD_EDIT = edits('"down_steps": (8, 1, 50)', '"down_steps": (12, 1, 50)')
MISSING_EDIT = edits('"down_steps": (9, 1, 50)', '"down_steps": (12, 1, 50)')
GOOD_CODE = BLIND.replace('"speed": (0.5, 0.0, 1.0)', '"speed": (0.8, 0.0, 1.0)')
HOSTILE_CODE = "import os\n" + BLIND


@pytest.fixture(scope="module")
def anthropic_run(tmp_path_factory):
    """One search against the loopback API with a script full of faults; shared by the tests below."""
    tmp_path = tmp_path_factory.mktemp("llm")
    server = MessagesServer().start()
    server.script(
        Scripted(answer(edits=MISSING_EDIT)),  # 1: edits that do not apply -> repair
        Scripted(fault="rate_limit", retry_after=0.05),  # the SDK retries after retry-after
        Scripted(answer(edits=GOOD_EDIT)),  # 2: the repaired child
        Scripted(fault="server_error"),
        Scripted(fault="overloaded"),
        Scripted(answer(code=HOSTILE_CODE, diagnosis=["needs_os"])),  # 3: fails validation -> repair
        Scripted({"diagnosis": ["x"], "reasoning": "r", "confidence": 0.5, "code": GOOD_CODE}),  # 4: no strategy
        Scripted(answer(code=GOOD_CODE, confidence=0.9, diagnosis=["too_slow"])),  # 5: second repair works
    )
    patch = pytest.MonkeyPatch()
    patch.setenv("ANTHROPIC_BASE_URL", server.url)
    patch.setenv("ANTHROPIC_API_KEY", KEY)
    try:
        summary = search(llm_config(tmp_path), out=tmp_path / "run", quiet=True)
    finally:
        patch.undo()
        server.stop()
    return summary, load(tmp_path / "run"), server, tmp_path


def test_requests_carry_images_the_tool_cache_markers_and_no_key(anthropic_run):
    _, _, server, _ = anthropic_run
    first = server.requests[0]
    body = first.body
    assert KEY not in first.body_text
    images = [b for b in body["messages"][0]["content"] if b["type"] == "image"]
    assert len(images) == 2 and all(b["source"]["media_type"] == "image/png" for b in images)
    assert body["tools"][0]["name"] == "submit_program"
    assert any("cache_control" in block for block in body["system"])
    text = body["messages"][0]["content"][0]["text"]
    for section in (
        "## Per seed",
        "Failures:",
        "## Failure episodes",
        "## Lineage memory",
        "## Every strategy tried on this run",
        "Every seed failed",
        "```python",
    ):
        assert section in text
    assert "Green circles mark where objects really are" in text  # the full evidence preset is the default


def test_edits_that_do_not_apply_get_a_repair_round_with_the_exact_error(anthropic_run):
    _, run, server, _ = anthropic_run
    repair = server.requests[1].body["messages"][0]["content"][0]["text"]
    assert "round 1 of 2" in repair and "EditError" in repair and '"down_steps": (9, 1, 50)' in repair
    calls = run.calls
    assert list(calls["kind"]) == ["reflect", "repair", "reflect", "repair", "repair"]
    assert list(calls["round"]) == [0, 1, 0, 1, 2]
    assert calls.iloc[0]["error"].startswith("EditError")
    assert calls.iloc[2]["error"].startswith("ValidationError") and "import of 'os'" in calls.iloc[2]["error"]
    assert calls.iloc[3]["error"].startswith("SubmissionError") and "strategy" in calls.iloc[3]["error"]
    assert calls["error"].isna().tolist() == [False, True, False, False, True]


def test_faults_were_retried_and_every_call_is_recorded_with_tokens_and_cost(anthropic_run):
    _, run, server, _ = anthropic_run
    assert server.unused == 0 and len(server.requests) == 8  # 5 calls + 3 retried faults
    recorded = json.loads(run.calls.iloc[1]["reply"])
    assert recorded["attempts"] == 2  # the 429, then the answer
    assert json.loads(run.calls.iloc[2]["reply"])["attempts"] == 3  # 500, 529, then the answer
    assert (run.calls["input_tokens"] > 0).all() and (run.calls["cost_usd"] > 0).all()
    # The system prompt is written to the prompt cache by the first call and read by the others.
    assert run.calls.iloc[0]["cache_write_tokens"] > 512 and run.calls.iloc[0]["cache_read_tokens"] == 0
    assert (run.calls.iloc[1:]["cache_read_tokens"] == run.calls.iloc[0]["cache_write_tokens"]).all()
    prompt = json.loads(run.calls.iloc[0]["prompt"])
    assert len(prompt["images"]) == 2 and "## Per seed" in prompt["text"]


def test_the_report_header_and_summary_show_the_model_tokens_and_cost_of_an_anthropic_run(anthropic_run):
    _, run, _, _ = anthropic_run
    settings = dict(zip(analysis.settings(run).iloc[:, 0], analysis.settings(run)["value"], strict=True))
    spent = dict(zip(analysis.results_summary(run).iloc[:, 0], analysis.results_summary(run)["value"], strict=True))
    assert settings["mutator"] == "llm (anthropic)" and settings["model"] == run.config["model"]
    assert settings["arm"].startswith("single lineage")
    assert spent["LLM calls"] == "5 (anthropic)" and analysis.token_reason(run) is None
    calls = run.calls
    assert spent["tokens in / out"] == f"{calls['input_tokens'].sum():,} / {calls['output_tokens'].sum():,}"
    assert spent["cost"] == f"${calls['cost_usd'].sum():.2f}"


def test_children_are_evaluated_with_their_diagnosis_confidence_and_lineage(anthropic_run):
    summary, run, server, _ = anthropic_run
    children = run.programs[run.programs["mutation_kind"] == "reflect"].sort_values("id")
    assert len(children) == 2 and summary.candidates == 2
    assert list(children["confidence"]) == [0.6, 0.9]
    assert children.iloc[1]["diagnosis"] == ["too_slow"]
    assert set(run.evaluations[run.evaluations["program_id"].isin(children["id"])]["split"]) >= {"search"}
    calls_per_child = run.calls.groupby("program_id").size().to_dict()
    assert calls_per_child == {int(children.iloc[0]["id"]): 2, int(children.iloc[1]["id"]): 3}
    second_reflect = server.requests[3].body["messages"][0]["content"][0]["text"]
    # The first child was no better (0/3, more steps), so the founder is mutated again, and the
    # earlier attempt is in the lineage memory with its diagnosis, confidence and result.
    first_child = int(children.iloc[0]["id"])
    assert f"program {first_child} from 1 (reflect): diagnosis [stops_too_early]" in second_reflect
    assert "confidence 0.60, success +0% vs its parent on the same 3 search seeds" in second_reflect


def test_replay_reproduces_the_run(anthropic_run, tmp_path):
    summary, run, _, source_tmp = anthropic_run
    config = llm_config(tmp_path, llm=f"replay:{source_tmp / 'run'}")
    replayed = search(config, out=tmp_path / "replay", quiet=True)
    again = load(tmp_path / "replay")
    original = run.programs.sort_values("id")[["mutation_kind", "code_hash", "status"]].values.tolist()
    assert again.programs.sort_values("id")[["mutation_kind", "code_hash", "status"]].values.tolist() == original
    assert replayed.best_program == summary.best_program
    # Its report names the recorded model and spends no tokens (the recorded counts are the original's).
    assert analysis.model_text(again) == f"{run.config['model']}, replayed from {source_tmp / 'run'}"
    assert analysis.token_reason(again) == "a replay spends no tokens (its replies were recorded in an earlier run)"


def test_inbox_backend_waits_for_reply_json_and_goes_on(tmp_path):
    config = llm_config(tmp_path, llm="inbox", budget=1, repair_rounds=0)
    inbox = tmp_path / "run" / "inbox" / "1"

    seen = {}

    def responder():
        """Play the agent: note what the request folder holds (the test thread checks it), answer."""
        deadline = time.monotonic() + 300
        while not (inbox / "prompt.md").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        seen["schema"] = (inbox / "reply.schema.json").is_file()
        seen["parent"] = (inbox / "parent.py").read_text() if (inbox / "parent.py").is_file() else None
        seen["images"] = len(list(inbox.glob("*.png")))
        inbox.mkdir(parents=True, exist_ok=True)  # an answer even when the request never came: no hang
        (inbox / "reply.json.tmp").write_text(json.dumps(answer(edits=GOOD_EDIT)))
        shutil.move(inbox / "reply.json.tmp", inbox / "reply.json")

    thread = threading.Thread(target=responder, daemon=True)
    thread.start()
    summary = search(config, out=tmp_path / "run", quiet=True)
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert seen == {"schema": True, "parent": BLIND, "images": 2}
    run = load(tmp_path / "run")
    child = run.programs[run.programs["mutation_kind"] == "reflect"].iloc[0]
    assert child["status"] in ("evaluated", "stopped") and summary.candidates == 1
    assert '"down_steps": (12, 1, 50)' in (tmp_path / "run" / "programs" / f"{int(child['id']):05d}.py").read_text()
    assert "## Per seed" in (inbox / "prompt.md").read_text()
