"""The engine's decisions so far, as one snapshot: islands, candidates in flight, counters. It is
written in the same transaction as the result that changed it, so a resume continues exactly where a
kill left off."""

from __future__ import annotations

from dataclasses import dataclass, field

from evo_aor.evolution.islands import Island
from evo_aor.evolution.pipeline import Candidate
from evo_aor.vocab import Role

STATE_KEY = "engine"
# proposals recorded, search episodes the cascade saved, evidence episodes run, migrations, restarts
COUNTERS = ("proposals", "saved_by_cascade", "extra_episodes", "migrations", "restarts")


@dataclass
class RunState:
    islands: list[Island]
    candidates: dict[int, Candidate] = field(default_factory=dict)
    counters: dict[str, int] = field(
        default_factory=lambda: {
            "proposals": 0,
            "saved_by_cascade": 0,
            "extra_episodes": 0,
            "migrations": 0,
            "restarts": 0,
        }
    )
    explore_next: set[int] = field(default_factory=set)  # islands whose next proposal explores
    pending_copies: list[tuple[int, int]] = field(default_factory=list)  # founder copies waiting for their original
    finals_started: bool = False

    def to_dict(self) -> dict:
        return {
            "islands": [island.to_dict() for island in self.islands],
            "counters": self.counters,
            "candidates": [c.to_dict() for c in self.candidates.values()],
            "explore_next": sorted(self.explore_next),
            "pending_copies": self.pending_copies,
            "finals_started": self.finals_started,
        }

    @classmethod
    def from_dict(cls, data: dict) -> RunState:
        """The snapshot's state; candidates come back without their queues (the engine refills them)."""
        state = cls([Island.from_dict(island) for island in data["islands"]])
        state.counters.update(data["counters"])
        state.candidates = {
            c["program_id"]: Candidate(c["program_id"], c["role"], c["stage"]) for c in data["candidates"]
        }
        state.explore_next = set(data.get("explore_next", []))
        state.pending_copies = [tuple(pair) for pair in data.get("pending_copies", [])]
        state.finals_started = data.get("finals_started", False)
        return state

    def children_in_flight(self) -> list[Candidate]:
        return [c for c in self.candidates.values() if c.role == Role.CHILD]
