"""`python -m evo_aor.inbox`: the requests waiting under a run, and a reply checked before it goes in."""

from __future__ import annotations

import json
import threading
import time

from engine_support import BLIND

from evo_aor.inbox import main
from evo_aor.mutators.llm.backends.inbox import InboxBackend
from evo_aor.mutators.llm.types import LLMRequest, TextPart

PARENT = BLIND  # PARAMS = {"down_steps": (8, 1, 50), "speed": (0.5, 0.0, 1.0)}
REPLY = {"diagnosis": ["slow"], "reasoning": "r", "strategy": "faster", "confidence": 0.5}


def post(inbox, replies: list):
    backend = InboxBackend(inbox, poll_s=0.05, timeout_s=60)
    request = LLMRequest("reflect", (TextPart("system"),), (TextPart("prompt"),), metadata={"parent_source": PARENT})
    thread = threading.Thread(target=lambda: replies.append(backend.complete(request)), daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not (inbox / "1" / "prompt.md").exists():
        assert time.monotonic() < deadline, "the request was never written"
        time.sleep(0.05)
    return thread


def test_lists_waiting_requests_and_checks_replies(tmp_path, capsys):
    run = tmp_path / "ablation" / "single-r0"
    replies: list = []
    thread = post(run / "inbox", replies)
    assert main([str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "waiting" in out.out and "reflect" in out.out and str(run / "inbox" / "1") in out.out
    assert "1 request(s) waiting" in out.err

    folder = run / "inbox" / "1"
    candidate = tmp_path / "reply.json"
    checks = {
        "{not json": "is not JSON",
        json.dumps(REPLY): "does not follow reply.schema.json",  # neither edits nor code
        json.dumps(REPLY | {"edits": [{"search": 'gain": (3.0', "replace": "x"}]}): "EditError",
        json.dumps(REPLY | {"code": "import os\n" + PARENT}): "ValidationError",
    }
    for text, problem in checks.items():
        candidate.write_text(text)
        assert main(["--check", str(candidate), "--request", str(folder)]) == 1
        assert problem in capsys.readouterr().out
    good = REPLY | {"edits": [{"search": '"speed": (0.5,', "replace": '"speed": (0.7,'}]}
    candidate.write_text(json.dumps(good))
    assert main(["--check", str(candidate), "--request", str(folder)]) == 0
    assert capsys.readouterr().out.strip() == "ok"
    assert not (folder / "reply.json").exists()  # checking wrote nothing into the request

    candidate.rename(folder / "reply.json")
    thread.join(timeout=30)
    assert replies and replies[0].ok
    assert main([str(tmp_path)]) == 0
    assert "0 request(s) waiting" in capsys.readouterr().err
    assert main([str(tmp_path), "--all"]) == 0
    assert "answered in" in capsys.readouterr().out
