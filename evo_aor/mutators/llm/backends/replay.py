"""Replies recorded in an earlier run, handed back in order, for exact reproduction and tests."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

from evo_aor.mutators.base import MutatorFatal
from evo_aor.mutators.llm.types import LLMReply, LLMRequest


class ReplayError(MutatorFatal):
    """The run being replayed has gone its own way: no replies left, or a different request."""


class ReplayExhausted(ReplayError):
    """More requests than recorded replies."""


class ReplayMismatch(ReplayError):
    """The request's kind differs from the kind recorded with the reply in its place."""


class ReplayBackend:
    """Returns the recorded reply dicts (`LLMReply.to_dict`, optionally with the request's `kind`) in order."""

    name = "replay"
    concurrent = False
    answer_instructions = "Call the `submit_program` tool exactly once."  # as the recorded run was asked

    def __init__(self, replies: Sequence[dict[str, Any]]) -> None:
        self._replies = [(record.get("kind"), LLMReply.from_dict(record)) for record in replies]
        self._next = 0
        self._lock = threading.Lock()

    @property
    def remaining(self) -> int:
        return len(self._replies) - self._next

    def worst_case_cost_usd(self, request: LLMRequest) -> float:
        return 0.0

    def complete(self, request: LLMRequest) -> LLMReply:
        with self._lock:
            if self._next >= len(self._replies):
                raise ReplayExhausted(
                    f"all {len(self._replies)} recorded replies are used; request {self._next + 1} has none"
                )
            kind, reply = self._replies[self._next]
            if kind is not None and kind != request.kind:
                raise ReplayMismatch(f"reply {self._next + 1} was recorded for a {kind} request, not {request.kind}")
            self._next += 1
        return reply
