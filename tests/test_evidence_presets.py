"""What a prompt shows under each evidence preset, the key frames that make a failure visible, and
the size of a realistic reflect prompt."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest
from engine_support import llm_config
from llm_server import MessagesServer, Scripted
from support import ISLANDS, TESTS

from evo_aor.evolution.scoring import Score
from evo_aor.mutators.base import LineageEntry, MutationContext, ProgramView, TabuEntry
from evo_aor.mutators.llm.backends.replay import ReplayBackend
from evo_aor.mutators.llm.evidence import PRESETS, TILE
from evo_aor.mutators.llm.mutator import LLMMutator
from evo_aor.mutators.llm.prompting import Prompts, RunFacts
from evo_aor.program import Program
from evo_aor.search import run as search
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import get_task
from evo_aor.sim.tasks.facts import measure

TRUTH = ("finger contacts", "displaced", "perception error", "Green circles", "initial x, y", "Systematic")
CATEGORIES = ("never_reached", "grasp_miss", "lift_failed", "misplaced")
ANSWER = {
    "diagnosis": ["stops_early"],
    "reasoning": "r",
    "strategy": "go lower",
    "confidence": 0.5,
    "edits": [{"search": '"down_steps": (8, 1, 50)', "replace": '"down_steps": (20, 1, 50)'}],
}


def first_request(tmp_path, preset: str) -> dict:
    """The first request a one-child search with this preset sends to the API."""
    server = MessagesServer().start()
    server.fallback = Scripted(ANSWER)
    patch = pytest.MonkeyPatch()
    patch.setenv("ANTHROPIC_BASE_URL", server.url)
    patch.setenv("ANTHROPIC_API_KEY", "sk-ant-presets")
    try:
        search(llm_config(tmp_path / preset, evidence=preset, budget=1), out=tmp_path / preset / "run", quiet=True)
    finally:
        patch.undo()
        server.stop()
    return server.requests[0].body


def sheets(body: dict) -> list[np.ndarray]:
    blocks = [b for b in body["messages"][0]["content"] if b["type"] == "image"]
    data = [base64.b64decode(b["source"]["data"]) for b in blocks]
    return [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR) for d in data]


@pytest.mark.slow
def test_the_paper_preset_shows_what_the_papers_agent_had_and_full_shows_the_truth(tmp_path):
    paper = first_request(tmp_path, "paper")
    text = paper["messages"][0]["content"][0]["text"]
    assert not [t for t in TRUTH + CATEGORIES if t in text], [t for t in TRUTH + CATEGORIES if t in text]
    for shown in ("phases:", "best staged reward", "min end-effector to object", "oscillation", "## Per seed"):
        assert shown in text
    assert "3 of 3 seeds failed" in text and "agentview frames (what the policy sees)" in text
    paper_sheets = sheets(paper)
    assert len(paper_sheets) == 2 and all(s.shape[0] == TILE + 22 for s in paper_sheets)  # agentview only

    full = first_request(tmp_path, "full")
    text = full["messages"][0]["content"][0]["text"]
    assert all(t in text for t in ("finger contacts", "- perception", "Green circles", "initial x, y"))
    assert "never_reached" in text or "grasp_miss" in text
    assert all(s.shape[0] == 2 * TILE + 22 for s in sheets(full))  # agentview above the side view
    system = full["system"][0]["text"]
    assert "The fingertips reach" in system and "The agentview camera is at" in system
    assert "# How programs are compared" in system and "fewer steps" in system


def test_a_grasp_and_a_drop_get_key_frames_of_their_own(tmp_path):
    grasp = (ISLANDS / "lift" / "grasp.py").read_text()
    outcome = run_episode(grasp, "lift", 10, EpisodeConfig(horizon=90), frames_dir=tmp_path)
    events = [f for f in outcome.key_frames if f["why"] == "grasp"]
    assert events and outcome.diagnostics["first_grasp_step"] is not None
    assert events[0]["step"] == outcome.diagnostics["first_grasp_step"] + 1  # the state after that step
    assert all(cv2.imread(path) is not None for path in events[0]["files"].values())
    trace = run_episode(grasp, "lift", 10, EpisodeConfig(horizon=90, record_trace=True)).trace
    assert trace[0]["gripper"] < trace[-1]["gripper"]  # the opening is in the trace: open, then closed


def test_a_reflect_request_with_three_contact_sheets_stays_under_15k_input_tokens(tmp_path):
    """A Stack parent on 40 search seeds, three failure episodes with key frames, lineage memory and a
    tabu list, in the full preset: the estimate (generous by design) must stay under 15,000 tokens."""
    stack = get_task("stack")
    parent = Program.from_file(TESTS.parent / "islands" / "stack" / "fixed_yaw_centred.py")
    episodes = [
        run_episode(parent, stack, seed, EpisodeConfig(horizon=80, record_trace=True), frames_dir=tmp_path / "f")
        for seed in (1, 2, 3)
    ]
    table = []
    for seed in range(40):
        row = EpisodeOutcome(task="stack", seed=seed, program_hash="", success=seed % 8 != 0, steps=131)
        row.initial_object_positions = {"cubeA": [0.01, -0.02, 0.82], "cubeB": [0.05, 0.04, 0.83]}
        row.initial_object_yaws = {"cubeA": 0.4, "cubeB": -1.1}
        row.failure_mode = None if row.success else "grasp_miss"
        table.append(row)
    score = Score(35, 40, 0.9, 131.0)
    view = ProgramView(1, parent.source, parent.strategy, "fixed_yaw_centred", 0, score, tuple(table))
    lineage = tuple(
        LineageEntry(
            n, 1, "reflect", "a changed grasp yaw", ("fingers_on_cube",), 0.5, 0.025, "evaluated", False, 40, 40
        )
        for n in range(2, 8)
    )
    tabu = tuple(TabuEntry(i, "fixed_yaw_centred", "fixed yaw, centred place", score, True) for i in range(4))
    context = MutationContext(
        "stack", "reflect", 0, 6, view, lineage=lineage, tabu=tabu, stagnation=3, run_dir=tmp_path,
        evidence=tuple(episodes),
    )  # fmt: skip
    facts = RunFacts(1000, 5, 100.0, 2.0, measure(stack).text(), "Call the `submit_program` tool exactly once.")
    answer = {k: v for k, v in ANSWER.items() if k != "edits"} | {"code": parent.source}
    mutator = LLMMutator(ReplayBackend([_recorded(answer)]), Prompts(), "stack", facts, PRESETS["full"])
    call = mutator.propose(context).calls[0]
    tokens = call["text_tokens_estimate"] + call["image_tokens_estimate"]
    print(f"reflect request: {call['text_tokens_estimate']} text + {call['image_tokens_estimate']} image tokens")
    assert len(call["prompt"]["images"]) == 3 and call["image_tokens_estimate"] > 1000
    assert tokens < 15_000


def _recorded(answer: dict) -> dict:
    return {
        "kind": "reflect",
        "tool_input": json.loads(json.dumps(answer)),
        "text": "",
        "model": "replay",
        "input_tokens": 0,
        "output_tokens": 0,
        "cache_read_tokens": 0,
        "cache_write_tokens": 0,
        "cost_usd": 0.0,
        "latency_s": 0.0,
        "attempts": 1,
        "error": None,
        "stop_reason": None,
    }
