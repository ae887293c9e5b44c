"""Calibration of the systematic-failure test on synthetic outcome sets with Stack-like starts.

Random failures (16-40 seeds, 2-8 failures, unrelated to the start) must be called systematic at
most 10% of the time; failures set by a hidden rule on a relative yaw or on a distance must be
found at least 70% of the time at 40 seeds with 6 or more failures.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evo_aor.mutators.llm.systematic import find_region, hint_text, initial_state_features, initial_state_hint
from evo_aor.sim.outcome import EpisodeOutcome


def starts(rng: np.random.Generator, seeds: int) -> list[EpisodeOutcome]:
    """Stack-like initial states: two cubes within 8 cm of the centre, at least 6 cm apart, any yaw."""
    outcomes = []
    for seed in range(seeds):
        while True:
            a, b = rng.uniform(-0.08, 0.08, 2), rng.uniform(-0.08, 0.08, 2)
            if np.linalg.norm(a - b) > 0.06:
                break
        outcome = EpisodeOutcome(task="stack", seed=seed, program_hash="", success=True)
        outcome.initial_object_positions = {"cubeA": [*a, 0.82], "cubeB": [*b, 0.83]}
        outcome.initial_object_yaws = {"cubeA": float(rng.uniform(-math.pi, math.pi)), "cubeB": 0.3}
        outcome.initial_gripper_yaw = float(rng.normal(0.0, 0.02))
        outcomes.append(outcome)
    return outcomes


def fail(outcomes: list[EpisodeOutcome], failed) -> list[EpisodeOutcome]:
    for outcome, f in zip(outcomes, failed, strict=True):
        outcome.success = not f
    return outcomes


def quarter_yaw(outcome: EpisodeOutcome) -> float:
    """cubeA's yaw relative to the gripper, folded to 0-45 degrees (a cube looks the same every quarter turn)."""
    angle = math.degrees(outcome.initial_object_yaws["cubeA"] - outcome.initial_gripper_yaw) % 90.0
    return min(angle, 90.0 - angle)


def distance(outcome: EpisodeOutcome) -> float:
    a, b = (np.asarray(outcome.initial_object_positions[k][:2]) for k in ("cubeA", "cubeB"))
    return float(np.linalg.norm(a - b))


def detected(outcomes: list[EpisodeOutcome], rng) -> bool:
    failed = np.array([not o.success for o in outcomes])
    finding = find_region(initial_state_features(outcomes), failed, rng=rng, permutations=499)
    return finding is not None and finding.systematic


def test_random_failures_are_called_systematic_at_most_one_time_in_ten():
    rng = np.random.default_rng(11)
    calls = []
    for trial in range(240):
        seeds = (16, 24, 32, 40)[trial % 4]
        failures = 2 + trial % 7  # 2 to 8
        outcomes = starts(rng, seeds)
        failed = np.zeros(seeds, dtype=bool)
        failed[rng.choice(seeds, failures, replace=False)] = True
        calls.append(detected(fail(outcomes, failed), rng))
    rate = float(np.mean(calls))
    print(f"random failures called systematic: {rate:.1%} of {len(calls)} outcome sets")
    assert rate <= 0.10


@pytest.mark.parametrize(
    ("rule", "name"),
    [
        (lambda o: quarter_yaw(o) < 12.0, "yaw"),  # the grasp fails when cubeA sits square to the fingers
        (lambda o: distance(o) < 0.085, "distance"),  # ... or when the cubes start close together
    ],
)
def test_failures_set_by_a_hidden_rule_are_found_seven_times_in_ten(rule, name):
    rng = np.random.default_rng(5)
    found, named, trials = [], [], 0
    while trials < 60:
        outcomes = starts(rng, 40)
        failed = np.array([rule(o) for o in outcomes])
        flip = rng.random(40) < 0.05  # a little noise: not every episode in the region fails, nor only those
        failed = failed ^ flip
        if failed.sum() < 6 or failed.sum() > 34:
            continue
        trials += 1
        fail(outcomes, failed)
        finding = find_region(initial_state_features(outcomes), failed, rng=rng, permutations=499)
        found.append(finding is not None and finding.systematic)
        named.append(finding is not None and name in finding.feature)
    print(f"{name} rule found: {np.mean(found):.0%} of {trials}, named right {np.mean(named):.0%}")
    assert np.mean(found) >= 0.70
    assert np.mean(named) >= 0.70


def test_the_hint_names_the_feature_and_region_or_says_it_cannot_tell():
    rng = np.random.default_rng(3)
    outcomes = starts(rng, 40)
    fail(outcomes, [distance(o) < 0.085 for o in outcomes])
    text = initial_state_hint(outcomes, rng=rng)
    assert text.startswith("Systematic: failures concentrate where the cubeA-cubeB distance (m) is at most")
    assert "permutation p = 0.00" in text
    few = fail(starts(rng, 16), [True, True] + [False] * 14)
    text = initial_state_hint(few, rng=rng)
    assert text.startswith("Whether the failures depend on the initial state cannot be told from 2 failure(s)")
    assert "stochastic" not in text
    assert hint_text(None, 0, 16) == "Every seed succeeded."
    assert hint_text(None, 16, 16).startswith("Every seed failed")
