"""LLM backends: the real anthropic SDK against a loopback Messages API, the inbox, and replays.

No part of the SDK is mocked: it builds, sends, retries and parses real HTTP requests, and the
server records exactly what it carried.
"""

from __future__ import annotations

import base64
import json
import os
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from llm_server import MessagesServer, Scripted

from evo_aor.mutators.llm.backends.anthropic import AnthropicBackend, cost_usd, price_for
from evo_aor.mutators.llm.backends.inbox import InboxBackend
from evo_aor.mutators.llm.backends.replay import ReplayBackend, ReplayExhausted, ReplayMismatch
from evo_aor.mutators.llm.schema import SUBMIT_PROGRAM_TOOL, reply_schema_text
from evo_aor.mutators.llm.types import ImagePart, LLMReply, LLMRequest, TextPart
from evo_aor.secrets import forget_secrets

KEY = "sk-test-not-a-secret"
GOOD = {
    "diagnosis": ["grasp_missed", "vision_depth_offset"],
    "reasoning": "The gripper closes 2 cm above the cube: the depth estimate is biased.",
    "strategy": "Correct the depth bias and wait for finger contact before lifting.",
    "confidence": 0.55,
    "edits": [{"search": "z_offset = 0.02", "replace": "z_offset = 0.0"}],
}
OTHER = {**GOOD, "strategy": "A second, different answer.", "confidence": 0.3}


def backend(**options) -> AnthropicBackend:
    settings = {"model": "claude-sonnet-5", "api_key": KEY, "max_retries": 2, "timeout_s": 5.0} | options
    return AnthropicBackend(**settings)


def write_png(path: Path, width: int, height: int) -> str:
    image = np.zeros((height, width, 3), np.uint8)
    image[:, : width // 2] = (0, 0, 255)
    cv2.imwrite(str(path), image)
    return str(path)


def decode_image(block: dict) -> np.ndarray:
    assert block["type"] == "image"
    assert block["source"]["type"] == "base64"
    assert block["source"]["media_type"] == "image/png"
    data = base64.b64decode(block["source"]["data"])
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def simple_request(kind: str = "reflect") -> LLMRequest:
    return LLMRequest(kind, (TextPart("You rewrite robot controllers."),), (TextPart("Here is the parent."),))


# --- what a request carries -------------------------------------------------------------------------


def test_request_carries_images_tool_schema_cache_markers_and_no_key(messages_server: MessagesServer, tmp_path):
    big = write_png(tmp_path / "agentview.png", 1024, 768)
    small = write_png(tmp_path / "side.png", 64, 48)
    request = LLMRequest(
        "reflect",
        system=(TextPart("You rewrite robot controllers."), TextPart("PROGRAM FORMAT ...", cache=True)),
        content=(
            TextPart("Parent program:\nSTRATEGY = 'x'", cache=True),
            ImagePart(big, "agentview, seed 3, step 120"),
            TextPart("Per-seed table ..."),
            ImagePart(small),
        ),
        max_tokens=4000,
        metadata={"parent_source": "STRATEGY = 'x'", "island": 2},
    )
    usage = {
        "input_tokens": 1000,
        "output_tokens": 200,
        "cache_creation_input_tokens": 3000,
        "cache_read_input_tokens": 5000,
    }
    messages_server.script(Scripted(GOOD, text="Looking at the frames...", usage=usage))

    reply = backend().complete(request)

    (sent,) = messages_server.requests
    body = sent.body
    assert sent.path == "/v1/messages"
    assert body["model"] == "claude-sonnet-5"
    assert body["max_tokens"] == 4000
    assert body["tools"] == [json.loads(json.dumps(SUBMIT_PROGRAM_TOOL))]
    assert body["tool_choice"] == {"type": "tool", "name": "submit_program"}
    assert [block.get("cache_control") for block in body["system"]] == [None, {"type": "ephemeral"}]
    (message,) = body["messages"]
    assert message["role"] == "user"
    blocks = message["content"]
    assert [block["type"] for block in blocks] == ["text", "text", "image", "text", "image"]
    assert blocks[0]["cache_control"] == {"type": "ephemeral"}
    assert blocks[1]["text"] == "agentview, seed 3, step 120"
    assert all("cache_control" not in block for block in blocks[1:])
    assert decode_image(blocks[2]).shape == (384, 512, 3)  # downscaled to 512 px on the long side
    assert decode_image(blocks[4]).shape == (48, 64, 3)  # small images go as they are
    assert "island" not in sent.body_text  # metadata stays local

    assert KEY not in sent.body_text
    assert KEY in sent.headers.get("authorization", "") + sent.headers.get("x-api-key", "")
    others = {name: value for name, value in sent.headers.items() if name not in ("authorization", "x-api-key")}
    assert KEY not in json.dumps(others)

    assert reply.ok
    assert reply.tool_input == GOOD
    assert reply.text == "Looking at the frames..."
    assert reply.stop_reason == "tool_use"
    assert reply.attempts == 1
    assert (reply.input_tokens, reply.output_tokens, reply.cache_write_tokens, reply.cache_read_tokens) == (
        1000,
        200,
        3000,
        5000,
    )
    # Sonnet 5: $2 in, $10 out, $2.50 cache write, $0.20 cache read per million tokens
    assert reply.cost_usd == pytest.approx((1000 * 2 + 200 * 10 + 3000 * 2.5 + 5000 * 0.2) / 1e6)
    assert reply.latency_s > 0
    assert KEY not in json.dumps(reply.to_dict())


def test_images_are_capped_per_call(messages_server: MessagesServer, tmp_path):
    paths = [write_png(tmp_path / f"frame{i}.png", 32, 32) for i in range(10)]
    content = tuple(ImagePart(path, f"frame {i}") for i, path in enumerate(paths))
    messages_server.script(Scripted(GOOD))
    backend().complete(LLMRequest("reflect", (TextPart("sys"),), content))
    blocks = messages_server.requests[0].body["messages"][0]["content"]
    assert sum(block["type"] == "image" for block in blocks) == 8
    left_out = [block["text"] for block in blocks if block["type"] == "text" and "left out" in block["text"]]
    assert left_out == ["[image left out, 8 per request: frame 8]", "[image left out, 8 per request: frame 9]"]


def test_cache_markers_are_capped_at_four_keeping_the_latest(messages_server: MessagesServer):
    content = tuple(TextPart(f"stable block {i}", cache=True) for i in range(6))
    messages_server.script(Scripted(GOOD))
    backend().complete(LLMRequest("crossover", (TextPart("sys"),), content))
    body = messages_server.requests[0].body
    marked = [block["text"] for block in body["system"] + body["messages"][0]["content"] if "cache_control" in block]
    assert marked == ["stable block 2", "stable block 3", "stable block 4", "stable block 5"]


def test_default_model_is_a_current_sonnet_which_gets_auto_tool_choice(messages_server: MessagesServer):
    # Sonnet 5.5 answers a forced tool_choice with a 400, so it is asked with "auto"; its reply carries
    # an adaptive-thinking block before the tool call, and the prompt cache is written, then read.
    messages_server.script(Scripted(GOOD), Scripted(GOOD), Scripted(GOOD))
    system = (TextPart("You rewrite robot controllers. " * 200, cache=True),)
    request = LLMRequest("reflect", system, (TextPart("Here is the parent."),))
    first_reply = AnthropicBackend(api_key=KEY).complete(request)
    second_reply = AnthropicBackend(api_key=KEY).complete(request)
    forced = AnthropicBackend(api_key=KEY, force_tool=True).complete(request)
    first, _, third = (sent.body for sent in messages_server.requests)
    assert first["model"] == "claude-sonnet-5-5"
    assert first["tool_choice"] == {"type": "auto"}
    assert first_reply.ok and first_reply.tool_input == GOOD
    assert first_reply.cache_write_tokens > 500 and first_reply.cache_read_tokens == 0
    assert second_reply.cache_read_tokens == first_reply.cache_write_tokens and second_reply.cache_write_tokens == 0
    assert second_reply.cost_usd < first_reply.cost_usd  # cache reads cost a tenth of input
    assert third["tool_choice"] == {"type": "tool", "name": "submit_program"}
    assert forced.error.startswith("BadRequestError: ") and "400" in forced.error and "forces tool use" in forced.error
    assert forced.attempts == 1  # a 400 is not retried


def test_worst_case_cost_covers_the_call(messages_server: MessagesServer, tmp_path):
    image = write_png(tmp_path / "sheet.png", 1120, 470)
    request = LLMRequest(
        "reflect", (TextPart("system " * 3000, cache=True),), (TextPart("prompt " * 2000), ImagePart(image, "x"))
    )
    messages_server.script(Scripted(GOOD))
    llm = backend(model="claude-sonnet-5-5")
    worst = llm.worst_case_cost_usd(request)
    reply = llm.complete(request)
    assert reply.ok and 0 < reply.cost_usd < worst
    assert worst >= request.max_tokens * 10.0 / 1e6  # max_tokens of output at $10 per million


def test_key_is_taken_from_the_environment_and_removed(messages_server: MessagesServer, monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    llm = AnthropicBackend(model="claude-sonnet-5")
    assert "ANTHROPIC_API_KEY" not in os.environ  # worker processes started later cannot inherit it
    assert KEY not in repr(llm)
    messages_server.script(Scripted(GOOD))
    assert llm.complete(simple_request()).ok
    headers = messages_server.requests[0].headers
    assert KEY in headers.get("authorization", "") + headers.get("x-api-key", "")  # SDK versions differ
    again = AnthropicBackend(model="claude-sonnet-5")  # held in memory: a second run in this process
    messages_server.script(Scripted(GOOD))
    assert again.complete(simple_request()).ok and "ANTHROPIC_API_KEY" not in os.environ
    forget_secrets()
    with pytest.raises(ValueError, match="ANTHROPIC_API_KEY"):
        AnthropicBackend()


# --- faults -----------------------------------------------------------------------------------------


def test_rate_limit_is_retried_after_the_servers_delay(messages_server: MessagesServer):
    messages_server.script(Scripted(fault="rate_limit", retry_after=0.3), Scripted(GOOD))
    reply = backend().complete(simple_request())
    assert reply.ok
    assert reply.attempts == 2
    first, second = messages_server.requests
    assert second.arrived - first.arrived >= 0.3  # the SDK waited as retry-after asked
    assert [sent.headers["x-stainless-retry-count"] for sent in (first, second)] == ["0", "1"]


@pytest.mark.parametrize("fault", ["server_error", "overloaded", "drop"])
def test_server_errors_overloads_and_dropped_connections_are_retried(messages_server: MessagesServer, fault):
    messages_server.script(Scripted(fault=fault, retry_after=0.01), Scripted(GOOD))
    reply = backend().complete(simple_request())
    assert reply.ok, reply.error
    assert reply.attempts == 2
    assert len(messages_server.requests) == 2


def test_a_reply_slower_than_the_timeout_is_abandoned_and_retried(messages_server: MessagesServer):
    messages_server.script(Scripted(GOOD, delay_s=2.0), Scripted(OTHER))
    reply = backend(timeout_s=0.3).complete(simple_request())
    assert reply.ok
    assert reply.tool_input == OTHER  # the slow answer was never used
    assert reply.attempts == 2
    assert 0.3 <= reply.latency_s < 2.0


def test_endless_server_errors_end_in_a_reply_with_the_error(messages_server: MessagesServer):
    messages_server.fallback = Scripted(fault="server_error", retry_after=0.01)
    reply = backend(max_retries=3).complete(simple_request())
    assert not reply.ok
    assert reply.error.startswith("InternalServerError: ") and "500" in reply.error
    assert reply.attempts == 4
    assert len(messages_server.requests) == 4
    assert reply.tool_input is None
    assert reply.cost_usd == 0.0
    assert KEY not in reply.error


def test_every_attempt_timing_out_ends_in_a_reply_with_the_error(messages_server: MessagesServer):
    messages_server.fallback = Scripted(GOOD, delay_s=2.0)
    reply = backend(max_retries=1, timeout_s=0.2).complete(simple_request())
    assert reply.error.startswith("APITimeoutError")
    assert reply.attempts == 2


def test_a_client_error_is_not_retried(messages_server: MessagesServer):
    reply = backend().complete(simple_request())  # nothing scripted: the server answers 400
    assert reply.error.startswith("BadRequestError: ") and "400" in reply.error
    assert reply.attempts == 1
    assert len(messages_server.requests) == 1


def test_a_body_that_is_not_json_ends_in_a_reply_with_the_error(messages_server: MessagesServer):
    messages_server.script(Scripted(fault="bad_json"))
    reply = backend().complete(simple_request())
    assert reply.error.startswith("the response body is not JSON")
    assert reply.attempts == 1  # the SDK does not retry a 200; the caller decides
    assert reply.tool_input is None


@pytest.mark.parametrize(
    ("tool_input", "reason"),
    [
        ({k: v for k, v in GOOD.items() if k != "diagnosis"}, "missing field 'diagnosis'"),
        ({**GOOD, "confidence": "very"}, "'confidence' must be a number"),
        ({**GOOD, "code": "STRATEGY = 'x'"}, "not both"),
        ({**{k: v for k, v in GOOD.items() if k != "edits"}, "code": "x" * 200_001}, "'code' has 200001 characters"),
    ],
)
def test_malformed_tool_input_gives_a_reply_with_the_error(messages_server: MessagesServer, tool_input, reason):
    messages_server.script(Scripted(tool_input))
    reply = backend().complete(simple_request())
    assert not reply.ok
    assert reply.error.startswith("invalid submit_program input: ")
    assert reason in reply.error
    assert reply.tool_input == tool_input  # kept, so the repair round can quote it
    assert reply.attempts == 1


def test_a_reply_without_the_tool_call_gives_a_reply_with_the_error(messages_server: MessagesServer):
    messages_server.script(Scripted(None, text="Here is my analysis...", stop_reason="end_turn"))
    reply = backend().complete(simple_request())
    assert reply.error == "the reply has no submit_program call (stop_reason end_turn)"
    assert reply.text == "Here is my analysis..."
    assert reply.cost_usd > 0  # the tokens were still paid for


def test_a_truncated_tool_input_says_so(messages_server: MessagesServer):
    messages_server.script(Scripted({"diagnosis": ["x"]}, stop_reason="max_tokens"))
    reply = backend().complete(simple_request())
    assert reply.error.endswith("; the reply stopped at max_tokens")


def test_calls_in_flight_are_bounded(messages_server: MessagesServer):
    messages_server.fallback = Scripted(GOOD, delay_s=0.2)
    llm = backend(max_concurrency=2)
    replies: list[LLMReply] = []
    threads = [threading.Thread(target=lambda: replies.append(llm.complete(simple_request()))) for _ in range(5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert len(replies) == 5
    assert all(reply.ok and reply.attempts == 1 for reply in replies)
    assert messages_server.max_in_flight == 2


def test_prices_follow_the_longest_model_prefix():
    assert price_for("claude-sonnet-5-5-20260928") == price_for("claude-sonnet-5-5")
    assert price_for("claude-sonnet-5-5") != price_for("claude-sonnet-5")
    assert cost_usd("claude-sonnet-4-5", 1_000_000, 1_000_000, 0, 0) == pytest.approx(18.0)
    assert cost_usd("some-other-model", 1000, 1000, 0, 0) == 0.0


# --- inbox ------------------------------------------------------------------------------------------


def answer_when_asked(folder: Path, text: str, first: str | None = None) -> threading.Thread:
    """Play the agent: wait for prompt.md, then write reply.json (optionally a broken version first)."""

    def run() -> None:
        deadline = time.monotonic() + 10
        while not (folder / "prompt.md").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        if first is not None:
            (folder / "reply.json").write_text(first, encoding="utf-8")
            time.sleep(0.15)
        (folder / "reply.json").write_text(text, encoding="utf-8")

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def test_inbox_writes_the_request_folder_and_reads_the_reply(tmp_path, capsys):
    image = write_png(tmp_path / "agentview.png", 40, 30)
    request = LLMRequest(
        "reflect",
        (TextPart("You rewrite robot controllers."),),
        (TextPart("Why did seed 3 fail?"), ImagePart(image, "agentview, seed 3")),
        metadata={"parent_source": "STRATEGY = 'parent'\n"},
    )
    inbox = tmp_path / "inbox"
    text = json.dumps(GOOD)
    agent = answer_when_asked(inbox / "1", text, first=text[: len(text) // 2])  # half-written first
    reply = InboxBackend(inbox, poll_s=0.02, timeout_s=30).complete(request)
    agent.join(timeout=30)

    folder = inbox / "1"
    assert reply.ok
    assert reply.tool_input == GOOD
    assert (reply.cost_usd, reply.input_tokens, reply.output_tokens) == (0.0, 0, 0)
    assert reply.latency_s >= 0.15
    prompt = (folder / "prompt.md").read_text()
    assert "You rewrite robot controllers." in prompt
    assert "Why did seed 3 fail?" in prompt
    assert "![agentview, seed 3](image_01_agentview.png)" in prompt
    assert (folder / "image_01_agentview.png").read_bytes() == Path(image).read_bytes()
    assert (folder / "parent.py").read_text() == "STRATEGY = 'parent'\n"
    assert (folder / "reply.schema.json").read_text() == reply_schema_text()
    err = capsys.readouterr().err
    assert f"waiting for {folder / 'reply.json'}" in err
    assert "is not valid JSON yet" in err


def test_inbox_numbering_continues_after_existing_folders(tmp_path):
    inbox = tmp_path / "inbox"
    for number in (1, 2, 7):
        (inbox / str(number)).mkdir(parents=True)
        (inbox / str(number) / "prompt.md").write_text("an older request")
    agent = answer_when_asked(inbox / "8", json.dumps(GOOD))
    reply = InboxBackend(inbox, poll_s=0.02, timeout_s=30).complete(simple_request())
    agent.join(timeout=30)
    assert reply.tool_input == GOOD
    assert not (inbox / "8" / "parent.py").exists()


def test_inbox_resume_picks_up_an_answer_written_while_the_search_was_down(tmp_path):
    inbox = tmp_path / "inbox"
    first = InboxBackend(inbox, poll_s=0.02, timeout_s=0.1)
    assert first.complete(simple_request()).error == "no valid reply.json after 0.1 s"  # the run stops here
    (inbox / "1" / "reply.json").write_text(json.dumps(GOOD))  # the agent answers meanwhile

    resumed = InboxBackend(inbox, poll_s=0.02, timeout_s=1.0)
    assert resumed.complete(simple_request()).tool_input == GOOD  # same prompt: folder 1 is taken over
    agent = answer_when_asked(inbox / "2", json.dumps(OTHER))
    assert resumed.complete(simple_request()).tool_input == OTHER  # later requests get new folders
    agent.join(timeout=30)


def test_inbox_reply_that_fails_the_schema_is_returned_with_the_error(tmp_path):
    inbox = tmp_path / "inbox"
    bad = {**GOOD, "confidence": 2}
    agent = answer_when_asked(inbox / "1", json.dumps(bad))
    reply = InboxBackend(inbox, poll_s=0.02, timeout_s=30).complete(simple_request())
    agent.join(timeout=30)
    assert reply.tool_input == bad
    assert reply.error == "invalid reply.json: 'confidence' is 2; it must lie in [0, 1]"


def test_inbox_reply_that_is_not_an_object_is_an_error(tmp_path):
    inbox = tmp_path / "inbox"
    agent = answer_when_asked(inbox / "1", "[1, 2]")
    reply = InboxBackend(inbox, poll_s=0.02, timeout_s=30).complete(simple_request())
    agent.join(timeout=30)
    assert reply.error == "reply.json must hold a JSON object, not list"


# --- replay and records -----------------------------------------------------------------------------


def recorded(kind: str | None, tool_input: dict) -> dict:
    reply = LLMReply(tool_input, "", "claude-sonnet-5", 10, 5, 0, 0, 0.001, 1.5, 1, None, "tool_use")
    return reply.to_dict() | ({"kind": kind} if kind else {})


def test_replay_returns_recorded_replies_in_order_then_stops():
    replay = ReplayBackend([recorded("reflect", GOOD), recorded(None, OTHER)])
    assert replay.complete(simple_request("reflect")).tool_input == GOOD
    assert replay.complete(simple_request("repair")).tool_input == OTHER  # no kind recorded: not checked
    assert replay.remaining == 0
    with pytest.raises(ReplayExhausted, match="all 2 recorded replies are used"):
        replay.complete(simple_request())


def test_replay_refuses_a_request_of_another_kind():
    replay = ReplayBackend([recorded("crossover", GOOD)])
    with pytest.raises(ReplayMismatch, match="recorded for a crossover request, not reflect"):
        replay.complete(simple_request("reflect"))
    assert replay.remaining == 1


def test_reply_round_trips_through_its_dict():
    reply = LLMReply(GOOD, "t", "m", 1, 2, 3, 4, 0.5, 1.25, 2, "boom", "end_turn")
    assert LLMReply.from_dict(json.loads(json.dumps(reply.to_dict()))) == reply
    with pytest.raises(ValueError, match="lacks cost_usd"):
        LLMReply.from_dict({k: v for k, v in reply.to_dict().items() if k != "cost_usd"})


def test_request_renders_as_markdown_with_image_paths(tmp_path):
    request = LLMRequest(
        "explore",
        (TextPart("System text."),),
        (TextPart("Try something new."), ImagePart("/runs/a/frame.png", "best so far"), ImagePart("/runs/b/x.png")),
    )
    markdown, paths = request.render()
    assert paths == ["/runs/a/frame.png", "/runs/b/x.png"]
    assert markdown.index("System text.") < markdown.index("Try something new.")
    assert "![best so far](/runs/a/frame.png)" in markdown
    assert "![x.png](/runs/b/x.png)" in markdown
    assert "![best so far](1.png)" in request.render(["1.png", "2.png"])[0]
    with pytest.raises(ValueError, match="unknown request kind"):
        LLMRequest("mutate", (), ())
