"""The seed sets of a run, derived from its seed: disjoint, the same on every machine."""

from __future__ import annotations

from dataclasses import dataclass

from evo_aor.config import SearchConfig
from evo_aor.vocab import Split


@dataclass(frozen=True)
class SeedSplits:
    """Search seeds (every candidate), selection seeds (re-evaluation before admission) and held-out
    seeds (final programs only). Run seed s takes seeds from 10,000 + 1,000,000 s on, so the runs of
    different seeds never share one."""

    search: tuple[int, ...]
    selection: tuple[int, ...]
    held_out: tuple[int, ...]

    @classmethod
    def for_config(cls, config: SearchConfig) -> SeedSplits:
        base = 10_000 + 1_000_000 * config.seed
        return cls(
            search=tuple(range(base, base + config.search_seeds)),
            selection=tuple(range(base + 100_000, base + 100_000 + config.selection_seeds)),
            held_out=tuple(range(base + 500_000, base + 500_000 + config.held_out_seeds)),
        )

    def of(self, split: str) -> tuple[int, ...]:
        return {Split.SEARCH: self.search, Split.SELECTION: self.selection, Split.HELD_OUT: self.held_out}[split]
