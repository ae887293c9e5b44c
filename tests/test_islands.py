"""Parent sampling distributions, archive and migration planning (pure island logic)."""

from __future__ import annotations

import numpy as np
import pytest

from evo_aor.evolution.islands import (
    Island,
    SamplingConfig,
    archive_improves,
    cluster_probabilities,
    plan_migrations,
    rank_probabilities,
    sample_parent,
    temperature,
)
from evo_aor.evolution.scoring import Score


def score(successes, n=16, staged=0.5):
    return Score(successes, n, staged, 500.0)


def frequencies(island, scores, config, draws=6000, lengths=None):
    rng = np.random.default_rng(0)
    lengths = lengths or dict.fromkeys(scores, 100)
    picks = [sample_parent(island, scores, lengths, rng, config) for _ in range(draws)]
    return {p: picks.count(p) / draws for p in scores}


def test_boltzmann_sampling_follows_softmax_of_cluster_scores():
    scores = {1: score(14), 2: score(12), 3: score(8), 4: score(8)}
    island = Island(0, members=[1, 2, 3, 4])
    config = SamplingConfig(temperature=0.1, temperature_period=10**6, archive_probability=0.0)
    observed = frequencies(island, scores, config)
    cluster = cluster_probabilities([14 / 16 + 0.025, 12 / 16 + 0.025, 8 / 16 + 0.025], 0.1)
    expected = {1: cluster[0], 2: cluster[1], 3: cluster[2] / 2, 4: cluster[2] / 2}
    for program, p in expected.items():
        sigma = np.sqrt(p * (1 - p) / 6000)
        assert abs(observed[program] - p) < 4 * sigma + 1e-3, (program, observed[program], p)
    assert observed[1] > observed[2] > observed[3]


def test_inside_a_cluster_shorter_programs_are_favoured():
    scores = {1: score(10), 2: score(10)}
    island = Island(0, members=[1, 2])
    config = SamplingConfig(archive_probability=0.0)
    observed = frequencies(island, scores, config, lengths={1: 200, 2: 2000})
    assert observed[1] == pytest.approx(1 / (1 + np.exp(-1.0)), abs=0.03)


def test_rank_sampling_and_archive_draws():
    scores = {1: score(15), 2: score(3), 3: score(1)}
    island = Island(0, members=[1, 2, 3])
    observed = frequencies(island, scores, SamplingConfig(method="rank", archive_probability=0.0))
    for program, p in zip([1, 2, 3], rank_probabilities(3), strict=True):
        assert observed[program] == pytest.approx(p, abs=0.03)
    # With the archive holding program 3 (another strategy), it is drawn at least that often.
    island.archive = {"other|grasp_miss": 3}
    observed = frequencies(island, scores, SamplingConfig(temperature=0.01, archive_probability=0.3))
    assert observed[3] == pytest.approx(0.3, abs=0.03)


def test_temperature_anneals_and_restarts():
    config = SamplingConfig(temperature=0.1, temperature_period=50)
    assert temperature(config, 0) == pytest.approx(0.1)
    assert temperature(config, 25) == pytest.approx(0.05)
    assert temperature(config, 49) == pytest.approx(0.02)
    assert temperature(config, 50) == pytest.approx(0.1)


def test_archive_keeps_a_different_cell_and_needs_a_better_lower_bound_to_replace():
    island = Island(0, members=[1], best=1, archive={"topdown|pushed_target": 1})
    scores = {1: score(14), 2: score(3, n=3)}
    assert archive_improves(island, "yaw|grasp_miss", scores[2], scores)  # a new cell: kept
    assert not archive_improves(island, "topdown|pushed_target", scores[2], scores)  # lucky 3/3 < 14/16


def test_migration_plan_skips_migrants_and_targets_that_hold_the_code():
    islands = [Island(0, best=10), Island(1, best=11), Island(2, best=12)]
    moves, skipped = plan_migrations(islands, is_migrant=lambda p: p == 11, holds=lambda target, p: p == 12)
    assert [(m.source_island, m.program_id, m.target_island) for m in moves] == [(0, 10, 1)]
    assert [(m.source_island, m.target_island) for m in skipped] == [(2, 0)]
