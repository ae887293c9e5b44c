"""The LLM ablation as it is run: three arms at once on one pool of two workers, every request
answered through the inbox while the others wait, best of N asked alike, held-out seeds kept out of
every request folder, and the summaries a results folder keeps."""

from __future__ import annotations

import json
import re
import threading
import time

from engine_support import blind_islands

from evo_aor import analysis
from evo_aor.ablate import main as ablate
from evo_aor.cli import run_cli
from evo_aor.evolution.splits import SeedSplits
from evo_aor.inbox import requests
from evo_aor.runs.results import load

PARAM = re.compile(r'"(\w+)": \(([-0-9.]+), ([-0-9.]+), ([-0-9.]+)\)')


def answer_every_request(root, stop: threading.Event, seen: list[int]) -> None:
    """Play the answering model: each waiting request gets an edit of its parent's first PARAMS value.
    Until two requests have been open at once it holds its answers back (up to 30 s), so that runs
    that did not go on at the same time show up as `max(seen) == 1`, not as a hang."""
    count, since = 0, time.monotonic()
    while not stop.is_set():
        waiting = [r for r in requests(root) if r.waiting]
        seen.append(len(waiting))
        if max(seen) < 2 and time.monotonic() - since < 30:
            time.sleep(0.2)
            continue
        for request in waiting:
            count += 1
            source = (request.folder / "parent.py").read_text()
            name, value, low, high = PARAM.search(source).groups()
            new = float(low) + (float(high) - float(low)) * ((0.37 * count) % 1.0)
            reply = {
                "diagnosis": ["too_short"],
                "reasoning": "(1) it stops early (2) parameters (3) change the constant",
                "strategy": f"retune {name}",
                "confidence": 0.4,
                "edits": [{"search": f'"{name}": ({value},', "replace": f'"{name}": ({new:.3f},'}],
            }
            (request.folder / "reply.json.tmp").write_text(json.dumps(reply))
            (request.folder / "reply.json.tmp").rename(request.folder / "reply.json")
        time.sleep(0.2)


def test_three_arms_at_once_through_the_inbox_then_exported(tmp_path):
    out = tmp_path / "ablation"
    argv = ["lift", "--arms", "single,islands,independent", "--repeats", "1", "--mutator", "llm", "--llm", "inbox"]
    argv += ["--budget", "6", "--max-llm-calls", "3", "--evidence", "paper", "--islands", "2", "--search-seeds", "2"]
    argv += ["--cascade-seeds", "1", "--selection-seeds", "1", "--held-out-seeds", "3", "--horizon", "90"]
    argv += ["--islands-dir", blind_islands(tmp_path), "--answered-by", "a scripted stand-in", "--out", str(out)]
    stop, seen = threading.Event(), []
    responder = threading.Thread(target=answer_every_request, args=(out, stop, seen), daemon=True)
    responder.start()
    try:
        assert run_cli(ablate, argv) == 0
    finally:
        stop.set()
        responder.join(timeout=30)
    assert max(seen) >= 2  # requests of different runs were open at the same time

    runs = {arm: load(out / f"{arm}-r0") for arm in ("single", "islands", "independent")}
    for arm, run in runs.items():
        assert len(run.calls) == 3, arm  # the same LLM-call budget for every arm
        assert (run.calls["backend"] == "inbox").all()
    independent = runs["independent"]
    founder = int(independent.programs[independent.programs["mutation_kind"] == "founder"]["id"].iloc[0])
    assert (independent.calls["parent_id"] == founder).all()  # every child from the founder
    prompts = [json.loads(p)["text"] for p in independent.calls["prompt"]]
    assert all("(no earlier attempts on this lineage)" in p and "(none yet)" in p for p in prompts)

    held_out = SeedSplits.for_config(_config(out / "single-r0")).held_out
    for folder in out.rglob("inbox/*"):
        for file in folder.iterdir():
            text = file.read_text(errors="replace") if file.suffix in (".md", ".py", ".json") else ""
            assert not [s for s in held_out if str(s) in text], file

    exported = tmp_path / "export"
    assert run_cli(ablate, ["--export", str(out), str(exported)]) == 0
    for arm in runs:
        summary = json.loads((exported / f"{arm}-r0.json").read_text())
        assert (
            summary["task"] == "lift" and summary["llm_calls"] == 3 and summary["answered_by"] == "a scripted stand-in"
        )
        assert 0.0 <= summary["held_out_success"] <= 1.0 and summary["held_out"]["n"] == 3
        assert (exported / f"{arm}-r0.py").read_text().startswith('"""')
    table = (exported / "table.txt").read_text()
    assert "independent" in table and "calls to 95% sel." in table
    assert (exported / "curves.png").stat().st_size > 1000
    # The LLM calls, not the candidate budget of 6, ended every run: the curves stop at 3 candidates.
    assert analysis.ablation_curves(analysis.load_ablation(out))["candidates"].max() == 3


def _config(run_dir):
    from evo_aor.config import load_config_file, make_config

    return make_config(**load_config_file(run_dir / "config.toml"))
