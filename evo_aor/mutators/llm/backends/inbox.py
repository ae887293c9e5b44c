"""Any agent or person as the mutator: requests written to folders, replies read back from files."""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path

from evo_aor.mutators.llm.schema import SubmissionError, parse_submission, reply_schema_text
from evo_aor.mutators.llm.types import LLMReply, LLMRequest

REPLY_FILE = "reply.json"


class InboxBackend:
    """Writes request n to `inbox_dir/<n>/` and waits for the `reply.json` that someone writes there.

    The folder holds `prompt.md` (the rendered request, images referenced by file name), the images,
    `parent.py` when the request's metadata has `parent_source`, and `reply.schema.json`. The reply
    has the fields of the `submit_program` tool. Numbering continues after the folders already there,
    except that the first request of a resumed run takes over the last folder when its prompt is
    the same, so an answer written while the search was down is not lost.
    """

    name = "inbox"
    concurrent = False
    answer_instructions = (
        "Answer by writing `reply.json` in this request's folder: one JSON object with the fields of "
        "`reply.schema.json` (diagnosis, reasoning, strategy, confidence, and exactly one of edits or code). "
        "Write it under another name first, then rename it to `reply.json`."
    )

    def __init__(self, inbox_dir: Path, poll_s: float = 1.0, timeout_s: float | None = None) -> None:
        self.inbox_dir = Path(inbox_dir)
        self.poll_s = poll_s
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._resumed = False

    def worst_case_cost_usd(self, request: LLMRequest) -> float:
        return 0.0

    def complete(self, request: LLMRequest) -> LLMReply:
        start = time.monotonic()
        folder = self._post(request)
        tool_input, error = self._wait(folder / REPLY_FILE, start)
        if error is None:
            try:
                parse_submission(tool_input)
            except SubmissionError as fault:
                error = f"invalid reply.json: {fault}"
        return LLMReply(
            tool_input=tool_input,
            text="",
            model="inbox",
            input_tokens=0,
            output_tokens=0,
            cache_read_tokens=0,
            cache_write_tokens=0,
            cost_usd=0.0,
            latency_s=time.monotonic() - start,
            attempts=1,
            error=error,
            stop_reason=None,
        )

    def _post(self, request: LLMRequest) -> Path:
        """Write the request folder and return it."""
        names = [f"image_{i:02d}_{Path(part.path).name}" for i, part in enumerate(request.images, start=1)]
        prompt = _prompt_text(request, names)
        with self._lock:
            self.inbox_dir.mkdir(parents=True, exist_ok=True)
            numbers = sorted(int(p.name) for p in self.inbox_dir.iterdir() if p.is_dir() and p.name.isdigit())
            last = self.inbox_dir / str(numbers[-1]) if numbers else None
            resume = not self._resumed and last is not None and _read(last / "prompt.md") == prompt
            self._resumed = True
            if resume:
                return last
            folder = self.inbox_dir / str(numbers[-1] + 1 if numbers else 1)
            folder.mkdir()
        for part, name in zip(request.images, names, strict=True):
            shutil.copyfile(part.path, folder / name)
        if "parent_source" in request.metadata:
            (folder / "parent.py").write_text(request.metadata["parent_source"], encoding="utf-8")
        (folder / "reply.schema.json").write_text(reply_schema_text(), encoding="utf-8")
        # prompt.md last: its presence says the folder is complete
        (folder / "prompt.md").write_text(prompt, encoding="utf-8")
        return folder

    def _wait(self, path: Path, start: float) -> tuple[dict | None, str | None]:
        """The parsed reply, or an error once `timeout_s` has passed; JSON still being written is waited out."""
        print(f"waiting for {path}", file=sys.stderr, flush=True)
        reported = None
        while True:
            text = _read(path)
            if text is not None:
                try:
                    value = json.loads(text)
                except json.JSONDecodeError as error:
                    if text != reported:  # say so once per version of the file, then keep waiting
                        print(f"{path} is not valid JSON yet ({error}); waiting", file=sys.stderr, flush=True)
                        reported = text
                else:
                    if isinstance(value, dict):
                        return value, None
                    return None, f"reply.json must hold a JSON object, not {type(value).__name__}"
            if self.timeout_s is not None and time.monotonic() - start > self.timeout_s:
                return None, f"no valid {path.name} after {self.timeout_s:g} s"
            time.sleep(self.poll_s)


def _prompt_text(request: LLMRequest, image_names: list[str]) -> str:
    markdown, _ = request.render(image_names)
    parent = " The parent program is in parent.py." if "parent_source" in request.metadata else ""
    return (
        f"<!-- Answer by writing reply.json in this folder, a JSON object following reply.schema.json: "
        f"diagnosis, reasoning, strategy, confidence, and exactly one of edits or code.{parent} -->\n\n{markdown}"
    )


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (FileNotFoundError, UnicodeDecodeError):
        return None
