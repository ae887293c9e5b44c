"""Do failures depend on how an episode starts? A calibrated test behind the prompt's hint.

Each episode's initial state becomes a few task-relevant numbers (object positions, yaws relative to
the gripper, offsets, distances and bearings between objects). For every such feature, one threshold
splits the seeds in two; its balanced accuracy says how well "failures lie on this side" holds. The
run's statistic is the best of them over every feature and threshold, and its null distribution
comes from shuffling which seeds failed (the number of failures kept): the p-value is the share of
shuffles that do as well. Taking the maximum over features inside the permutation (Westfall and
Young's max-T) keeps the false-positive rate at `alpha` however many features there are, which a
plain scan for the best threshold does not: with 16 seeds and 2 random failures such a scan finds a
"region" almost every time.

Too few failures, or none that the features separate, is not evidence that failures are random: the
hint then says that it cannot tell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from evo_aor.sim.outcome import EpisodeOutcome

ALPHA = 0.05
PERMUTATIONS = 999


@dataclass(frozen=True)
class Finding:
    """The best single-threshold region of failures, and how surprising it is under shuffling."""

    p_value: float
    feature: str
    threshold: float
    below: bool  # failures lie where feature <= threshold (else above it)
    caught: int  # failures inside the region
    failures: int
    also: int  # successes inside the region
    successes: int
    features: int  # how many features were tried
    alpha: float = ALPHA

    @property
    def systematic(self) -> bool:
        return self.p_value < self.alpha


def find_region(
    features: dict[str, np.ndarray],
    failed: np.ndarray,
    permutations: int = PERMUTATIONS,
    rng: np.random.Generator | None = None,
    alpha: float = ALPHA,
) -> Finding | None:
    """The test on one run's seeds; None when it cannot be made (fewer than 2 failures or successes)."""
    failed = np.asarray(failed, dtype=bool)
    names = [name for name, values in features.items() if np.ptp(np.asarray(values, dtype=float)) > 0]
    n_failed = int(failed.sum())
    if n_failed < 2 or len(failed) - n_failed < 2 or not names:
        return None
    rng = rng or np.random.default_rng(0)
    values = np.array([np.asarray(features[name], dtype=float) for name in names])  # (features, seeds)
    shuffled = np.array([rng.permutation(failed) for _ in range(permutations)])  # (permutations, seeds)
    observed, feature, cut, below = _best(values, failed[None, :])
    null = _best(values, shuffled)[0]
    p_value = (1 + int(np.sum(null >= observed[0] - 1e-12))) / (permutations + 1)
    j, k = int(feature[0]), int(cut[0])
    order = np.argsort(values[j], kind="stable")
    threshold = float(values[j][order][k])
    region = values[j] <= threshold if below[0] else values[j] > threshold
    return Finding(
        p_value=p_value,
        feature=names[j],
        threshold=threshold,
        below=bool(below[0]),
        caught=int(np.sum(region & failed)),
        failures=n_failed,
        also=int(np.sum(region & ~failed)),
        successes=int(np.sum(~failed)),
        features=len(names),
        alpha=alpha,
    )


def _best(values: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, ...]:
    """For each row of `labels` (True: failed): the best balanced accuracy of a one-threshold split
    over all features, with the feature, the cut (index in sorted order, region = first k+1) and
    its side (True: failures at or below the threshold)."""
    rows, n = labels.shape
    failures = labels.sum(axis=1, keepdims=True)
    successes = n - failures
    best = np.full(rows, -1.0)
    best_feature = np.zeros(rows, dtype=int)
    best_cut = np.zeros(rows, dtype=int)
    best_below = np.ones(rows, dtype=bool)
    sizes = np.arange(1, n + 1)
    for j, column in enumerate(values):
        order = np.argsort(column, kind="stable")
        ordered = column[order]
        valid = np.append(ordered[1:] > ordered[:-1], False)  # a cut only between distinct values
        caught = np.cumsum(labels[:, order], axis=1)
        accuracy = (caught / failures + (successes - (sizes - caught)) / successes) / 2
        below = accuracy >= 0.5
        accuracy = np.where(below, accuracy, 1.0 - accuracy)
        accuracy = np.where(valid, accuracy, -1.0)
        cut = accuracy.argmax(axis=1)
        score = accuracy[np.arange(rows), cut]
        better = score > best + 1e-12
        best = np.where(better, score, best)
        best_feature = np.where(better, j, best_feature)
        best_cut = np.where(better, cut, best_cut)
        best_below = np.where(better, below[np.arange(rows), cut], best_below)
    return best, best_feature, best_cut, best_below


def initial_state_features(outcomes: Sequence[EpisodeOutcome]) -> dict[str, np.ndarray]:
    """Task-relevant numbers of each episode's start, named in words, one array entry per outcome.

    Per object: x, y, and its yaw relative to the gripper's (wrapped to +-180 degrees, and folded
    to 0-90 and 0-45 degrees for objects that look the same turned by a half or a quarter turn).
    Per pair of objects: the offset in x and y, the distance, and the angle between the line joining
    them and the gripper's finger axis (0-90 degrees).
    """
    features: dict[str, list[float]] = {}

    def add(name: str, value: float) -> None:
        features.setdefault(name, []).append(value)

    for outcome in outcomes:
        positions = {k: np.asarray(v, dtype=float) for k, v in outcome.initial_object_positions.items()}
        yaws = getattr(outcome, "initial_object_yaws", None) or {}
        gripper = float(getattr(outcome, "initial_gripper_yaw", None) or 0.0)
        for name, p in positions.items():
            add(f"{name}'s x (m)", float(p[0]))
            add(f"{name}'s y (m)", float(p[1]))
            if name in yaws:
                relative = _wrap_degrees(math.degrees(float(yaws[name]) - gripper))
                add(f"{name}'s yaw relative to the gripper (deg)", relative)
                add(f"{name}'s yaw relative to the gripper, modulo a half turn (deg, 0-90)", _fold(relative, 180.0))
                add(f"{name}'s yaw relative to the gripper, modulo a quarter turn (deg, 0-45)", _fold(relative, 90.0))
        names = sorted(positions)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                offset = positions[b][:2] - positions[a][:2]
                add(f"{b}'s x minus {a}'s (m)", float(offset[0]))
                add(f"{b}'s y minus {a}'s (m)", float(offset[1]))
                add(f"the {a}-{b} distance (m)", float(np.linalg.norm(offset)))
                bearing = math.degrees(math.atan2(offset[1], offset[0])) - math.degrees(gripper) - FINGER_AXIS_DEG
                add(f"the angle between the {a}-{b} line and the finger axis (deg, 0-90)", _fold(bearing, 180.0))
    return {name: np.asarray(values) for name, values in features.items() if len(values) == len(outcomes)}


FINGER_AXIS_DEG = 90.0  # the fingers close along the gripper's y axis: 90 degrees from its yaw


def _wrap_degrees(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def _fold(angle: float, period: float) -> float:
    """Distance from the angle to the nearest multiple of `period` (0 to period / 2)."""
    rest = angle % period
    return min(rest, period - rest)


def initial_state_hint(outcomes: Sequence[EpisodeOutcome], rng: np.random.Generator | None = None) -> str:
    """The prompt's stochastic-vs-systematic sentence for a program's search-seed outcomes."""
    failed = np.array([not o.success for o in outcomes])
    finding = find_region(initial_state_features(outcomes), failed, rng=rng)
    return hint_text(finding, int(failed.sum()), len(outcomes))


def hint_text(finding: Finding | None, failures: int, seeds: int) -> str:
    """The sentence the prompt carries."""
    if failures == 0:
        return "Every seed succeeded."
    if failures == seeds:
        return (
            "Every seed failed, whatever the initial state: the cause does not depend on where things start "
            "(vision, logic or a constant)."
        )
    if finding is None or not finding.systematic:
        tested = (
            "" if finding is None else f" (best region p = {finding.p_value:.2f}, over {finding.features} features)"
        )
        return (
            f"Whether the failures depend on the initial state cannot be told from {failures} failure(s) on "
            f"{seeds} seeds{tested}: no region of the initial state holds them beyond what chance gives."
        )
    side = "at most" if finding.below else "above"
    return (
        f"Systematic: failures concentrate where {finding.feature} is {side} {finding.threshold:.3g} "
        f"({finding.caught} of {finding.failures} failures, {finding.also} of {finding.successes} successes; "
        f"permutation p = {finding.p_value:.3f} < {finding.alpha:g}, the best of {finding.features} "
        "initial-state features)."
    )
