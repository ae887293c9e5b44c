"""Island state and the decisions made on it: parent sampling, the diversity archive, migration
and restarts. Pure logic over program ids and their scores; the engine owns persistence.

- Parent sampling (FunSearch style): programs are clustered by their score signature; a cluster is
  drawn by softmax(score / T) with T annealed as the island grows, then a program inside it,
  favouring shorter code. `rank` sampling is the alternative. With some probability the parent is
  drawn from the island's archive instead, which holds the best program per behaviour descriptor
  (strategy family x dominant failure mode), so a different strategy at a slightly lower score
  keeps getting children.
- Migration: every M generations each island's confirmed best is copied to the next island on a
  ring; migrants never migrate again; skipped when the target already holds that code.
- Restart: an island without a new confirmed best for S generations is emptied and reseeded.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from evo_aor.evolution.scoring import Score


@dataclass
class Island:
    """One island's population, its confirmed best and its descriptor archive."""

    index: int
    members: list[int] = field(default_factory=list)
    best: int | None = None
    archive: dict[str, int] = field(default_factory=dict)  # descriptor -> program id
    generation: int = 0  # children decided on this island
    last_improvement: int = 0  # generation of the last new confirmed best
    restarts: int = 0
    last_mutation: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Island:
        return cls(**data)

    @property
    def stagnation(self) -> int:
        return self.generation - self.last_improvement

    def reset(self) -> None:
        self.members, self.best, self.archive = [], None, {}
        self.last_improvement = self.generation
        self.restarts += 1


@dataclass(frozen=True)
class SamplingConfig:
    method: str = "boltzmann"  # boltzmann | rank
    temperature: float = 0.1
    temperature_period: int = 50
    archive_probability: float = 0.3


def temperature(config: SamplingConfig, island_size: int) -> float:
    """Annealed from T to T/5 over `temperature_period` programs, then restarted (FunSearch's schedule)."""
    progress = (island_size % config.temperature_period) / config.temperature_period
    return config.temperature * max(0.2, 1.0 - progress)


def cluster_probabilities(scores: list[float], temp: float) -> np.ndarray:
    """Softmax of score / temperature, computed stably."""
    logits = np.asarray(scores, dtype=float) / temp
    logits -= logits.max()
    weights = np.exp(logits)
    return weights / weights.sum()


def rank_probabilities(n: int) -> np.ndarray:
    """P(rank r) proportional to 1 / (r + 1): the best is twice as likely as the second."""
    weights = 1.0 / (np.arange(n) + 1.0)
    return weights / weights.sum()


def sample_parent(
    island: Island,
    scores: Mapping[int, Score],
    lengths: Mapping[int, int],
    rng: np.random.Generator,
    config: SamplingConfig,
) -> int:
    """A parent for the next child on `island`."""
    candidates = [m for m in island.members if m in scores]
    if not candidates:
        raise ValueError(f"island {island.index} has no scored programs")
    archive = [p for p in island.archive.values() if p in scores]
    if archive and rng.random() < config.archive_probability:
        return int(archive[rng.integers(len(archive))])
    clusters: dict[tuple, list[int]] = {}
    for program_id in candidates:
        clusters.setdefault(signature(scores[program_id]), []).append(program_id)
    keys = sorted(clusters, reverse=True)
    if config.method == "rank":
        probabilities = rank_probabilities(len(keys))
    else:
        probabilities = cluster_probabilities([cluster_value(k) for k in keys], temperature(config, len(candidates)))
    chosen = clusters[keys[int(rng.choice(len(keys), p=probabilities))]]
    return _shortest_favoured(chosen, lengths, rng)


def signature(score: Score) -> tuple[float, float]:
    """Programs with the same success rate and (rounded) progress form one cluster."""
    return (round(score.rate, 4), round(score.mean_staged, 2))


def cluster_value(key: tuple[float, float]) -> float:
    """What the Boltzmann draw sees: the success rate, with progress as a small tie-break."""
    rate, staged = key
    return rate + 0.05 * staged


def _shortest_favoured(programs: list[int], lengths: Mapping[int, int], rng: np.random.Generator) -> int:
    if len(programs) == 1:
        return programs[0]
    size = np.array([lengths.get(p, 0) for p in programs], dtype=float)
    normalised = (size - size.min()) / (size.max() - size.min() + 1e-6)
    probabilities = cluster_probabilities(list(-normalised), 1.0)
    return int(programs[int(rng.choice(len(programs), p=probabilities))])


def archive_improves(island: Island, descriptor: str, candidate: Score, scores: Mapping[int, Score]) -> bool:
    """Would `candidate` take its descriptor cell (empty, or better on the admission key)?"""
    holder = island.archive.get(descriptor)
    return holder is None or holder not in scores or candidate.admission_key > scores[holder].admission_key


def is_new_best(island: Island, candidate: Score, scores: Mapping[int, Score]) -> bool:
    """A confirmed score that beats the island best's on the Wilson lower bound (then tie-breaks)."""
    if island.best is None or island.best not in scores:
        return True
    return candidate.admission_key > scores[island.best].admission_key


@dataclass(frozen=True)
class Migration:
    source_island: int
    program_id: int
    target_island: int


def plan_migrations(
    islands: list[Island],
    is_migrant: Callable[[int], bool],
    holds: Callable[[int, int], bool],
) -> tuple[list[Migration], list[Migration]]:
    """(moves, skipped): each island's best goes to the next island on the ring."""
    moves, skipped = [], []
    if len(islands) < 2:
        return moves, skipped
    for island in islands:
        if island.best is None or is_migrant(island.best):
            continue
        target = islands[(island.index + 1) % len(islands)]
        move = Migration(island.index, island.best, target.index)
        (skipped if holds(target.index, island.best) else moves).append(move)
    return moves, skipped


def stagnant(islands: list[Island], generations: int) -> list[Island]:
    return [island for island in islands if island.stagnation >= generations]


def worse_half(islands: list[Island], scores: Mapping[int, Score], rng: np.random.Generator) -> list[Island]:
    """FunSearch's periodic reset: the worse half by best lower bound (tiny noise breaks ties)."""

    def value(island: Island) -> float:
        best = scores.get(island.best) if island.best is not None else None
        return (best.lower if best else -1.0) + 1e-6 * rng.random()

    ranked = sorted(islands, key=value)
    return ranked[: len(islands) // 2]


def choose_reseed(
    island: Island,
    founders: Mapping[str, int],
    families_on_islands: list[set[str]],
    rng: np.random.Generator,
) -> int | None:
    """A founder of another strategy family: one this island does not hold, least held elsewhere."""
    own = families_on_islands[island.index]
    options = [family for family in founders if family not in own] or list(founders)
    if not options:
        return None
    held = {family: sum(family in fams for fams in families_on_islands) for family in options}
    fewest = min(held.values())
    pool = sorted(family for family in options if held[family] == fewest)
    return founders[pool[int(rng.integers(len(pool)))]]
