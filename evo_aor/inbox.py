"""Inbox requests waiting for an answer, and a check of a reply before it is dropped in.

    python -m evo_aor.inbox PATH                       # every request under PATH still waiting
    python -m evo_aor.inbox PATH --all                 # answered ones too, with how long they took
    python -m evo_aor.inbox --check REPLY.json [--request FOLDER]

PATH is a run directory, an ablation directory or any folder above them: every `inbox/<n>/` folder
found below it is a request (complete once its `prompt.md` exists); one without `reply.json` waits.
`--check` parses a reply the way the search will (the fields of `reply.schema.json`) and, given the
request folder, also applies its edits to that folder's `parent.py` and runs the sandbox's static
check on the result; it says what is wrong in one line (exit 1) or `ok` (exit 0). It reads and
writes nothing else.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.mutators.llm.backends.inbox import REPLY_FILE
from evo_aor.mutators.llm.edits import EditError, apply_edits
from evo_aor.mutators.llm.schema import SubmissionError, parse_submission
from evo_aor.sandbox.validate import ValidationError, validate_source

PROMPT_FILE = "prompt.md"


@dataclass(frozen=True)
class Request:
    """One request folder of an inbox."""

    folder: Path
    kind: str  # reflect, crossover, explore, repair
    asked: float  # when prompt.md was written (epoch seconds)
    answered: float | None  # when reply.json was written, if it was

    @property
    def waiting(self) -> bool:
        return self.answered is None


def requests(root: Path) -> list[Request]:
    """Every complete request folder under `root`, oldest first."""
    found = []
    for prompt in root.rglob(f"inbox/*/{PROMPT_FILE}"):
        folder = prompt.parent
        if not folder.name.isdigit():
            continue
        reply = folder / REPLY_FILE
        first = prompt.read_text(encoding="utf-8", errors="replace").split("\n# ", 1)
        kind = first[1].split(" ", 1)[0] if len(first) > 1 else "?"
        found.append(Request(folder, kind, prompt.stat().st_mtime, reply.stat().st_mtime if reply.exists() else None))
    return sorted(found, key=lambda r: r.asked)


def check_reply(reply: Path, request: Path | None = None) -> str | None:
    """What is wrong with a reply file, in one line; None if the search would take it."""
    try:
        data = json.loads(reply.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as error:
        return f"cannot read {reply}: {error}"
    except json.JSONDecodeError as error:
        return f"{reply} is not JSON: {error}"
    if not isinstance(data, dict):
        return f"{reply} must hold a JSON object, not {type(data).__name__}"
    try:
        submission = parse_submission(data)
    except SubmissionError as error:
        return f"the reply does not follow reply.schema.json: {error}"
    if request is None:
        return None
    parent = request / "parent.py"
    try:
        source = submission.code if submission.code is not None else apply_edits(parent.read_text(), submission.edits)
        validate_source(source)
    except FileNotFoundError:
        return f"{request} has no parent.py to apply the edits to"
    except (EditError, ValidationError) as error:
        return f"{type(error).__name__}: {error}"
    return None


def _age(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m evo_aor.inbox", description=__doc__.splitlines()[0])
    parser.add_argument("path", nargs="?", help="a run or ablation directory, or a folder above them")
    parser.add_argument("--all", action="store_true", help="list answered requests too")
    parser.add_argument("--check", metavar="REPLY", help="check a reply file instead of listing")
    parser.add_argument("--request", metavar="FOLDER", help="with --check: the request folder it answers")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.check:
        problem = check_reply(Path(args.check), Path(args.request) if args.request else None)
        print(problem or "ok")
        return 1 if problem else 0
    if not args.path:
        raise UsageError("give a run or ablation directory, or --check REPLY.json")
    root = Path(args.path)
    if not root.is_dir():
        raise UsageError(f"no such directory: {root}")
    now = time.time()
    shown = [r for r in requests(root) if args.all or r.waiting]
    for request in shown:
        if request.waiting:
            print(f"waiting {_age(now - request.asked):>8}  {request.kind:<9}  {request.folder}")
        else:
            print(f"answered in {_age(request.answered - request.asked):>8}  {request.kind:<9}  {request.folder}")
    waiting = sum(r.waiting for r in shown)
    print(f"{waiting} request(s) waiting", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
