"""Scores of programs over seeds, and the noise-aware rules built on them.

A score is a success rate over named seeds; ties are broken by mean best staged reward, then fewer
steps. Admission (island best, archive elite, migrant) compares Wilson lower bounds, so a lucky 3/3
never displaces a measured 14/16. Parent and child are always compared on the same seeds.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from evo_aor.evolution.stats import wilson_interval

SOLVED = "solved"


@dataclass(frozen=True)
class SeedResult:
    """What scores read of one episode."""

    success: bool
    steps: int
    staged: float
    failure_mode: str | None

    @classmethod
    def of(cls, record) -> SeedResult:
        """From anything that has an episode's `success`, `steps`, `best_staged_reward` and
        `failure_mode` (an outcome, a database row, a DataFrame row)."""
        mode = record.failure_mode
        return cls(
            bool(record.success),
            int(record.steps),
            float(record.best_staged_reward),
            mode if isinstance(mode, str) else None,
        )


@dataclass(frozen=True)
class Score:
    """Success over some seeds, with its tie-breaks and interval."""

    successes: int
    n: int
    mean_staged: float
    mean_steps: float

    @classmethod
    def of(cls, results: Iterable[SeedResult]) -> Score:
        results = list(results)
        n = len(results)
        if n == 0:
            return cls(0, 0, 0.0, 0.0)
        return cls(
            successes=sum(r.success for r in results),
            n=n,
            mean_staged=sum(r.staged for r in results) / n,
            mean_steps=sum(r.steps for r in results) / n,
        )

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    @property
    def lower(self) -> float:
        return self.interval[0]

    @property
    def key(self) -> tuple[float, float, float]:
        """Ordering for comparisons on the same seeds: rate, then progress, then speed."""
        return (self.rate, round(self.mean_staged, 6), -self.mean_steps)

    @property
    def admission_key(self) -> tuple[float, float, float]:
        """Ordering for admission across different evidence: the Wilson lower bound first."""
        return (round(self.lower, 9), round(self.mean_staged, 6), -self.mean_steps)

    def text(self) -> str:
        low, high = self.interval
        return f"{self.successes}/{self.n} ({low:.0%}-{high:.0%})"


def score_on(results: Mapping[int, SeedResult], seeds: Iterable[int]) -> Score:
    """The score over those of `seeds` that have results."""
    return Score.of(results[s] for s in seeds if s in results)


def can_still_reach(child: Mapping[int, SeedResult], seeds: list[int], target_successes: int) -> bool:
    """Cascade rule: with every remaining seed a success, could the child match the target?"""
    done = [s for s in seeds if s in child]
    successes = sum(child[s].success for s in done)
    return successes + (len(seeds) - len(done)) >= target_successes


def dominant_failure(results: Iterable[SeedResult]) -> str:
    """The most common failure mode (alphabetical on ties), or "solved" if nothing failed."""
    counts = Counter(r.failure_mode or "unknown" for r in results if not r.success)
    if not counts:
        return SOLVED
    return min(counts, key=lambda mode: (-counts[mode], mode))


def descriptor(family: str, search_results: Iterable[SeedResult]) -> str:
    """A program's behaviour descriptor (its archive cell): strategy family x dominant failure mode."""
    return f"{family}|{dominant_failure(search_results)}"
