"""The evidence a mutation prompt carries, built from episode outcomes: tables, histograms, hints,
failure-episode summaries and contact sheets of key frames (optionally annotated with the
program's estimated object positions against the true ones).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from evo_aor.camera import Camera
from evo_aor.outcome import EpisodeOutcome

TILE = 224
MAX_SHEET_FRAMES = 5
TRUE_COLOUR = (60, 220, 60)  # RGB: where the object really is
ESTIMATE_COLOUR = (255, 0, 255)  # RGB: where the program thinks it is


def seed_table(outcomes: Sequence[EpisodeOutcome]) -> str:
    """One markdown row per seed: success, failure reason, final phase, steps, min distance, start."""
    rows = [
        "| seed | ok | failure | final phase | steps | min eef-object (cm) | initial x, y (m), yaw (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for o in sorted(outcomes, key=lambda o: o.seed):
        start = "; ".join(
            _initial_state(name, p, o.initial_object_yaws.get(name)) for name, p in o.initial_object_positions.items()
        )
        distance = "-" if o.min_eef_target_dist is None else f"{100 * o.min_eef_target_dist:.1f}"
        failure = (o.failure_mode or "") if o.success is False else ""
        rows.append(
            f"| {o.seed} | {'yes' if o.success else 'no'} | {failure} | {o.final_phase} | {o.steps} | "
            f"{distance} | {start} |"
        )
    return "\n".join(rows)


def failure_histogram(outcomes: Sequence[EpisodeOutcome]) -> str:
    counts = Counter(o.failure_mode or "unknown" for o in outcomes if not o.success)
    if not counts:
        return "none (every seed succeeded)"
    return ", ".join(f"{mode} x{count}" for mode, count in counts.most_common())


def failure_seeds(outcomes: Sequence[EpisodeOutcome], count: int) -> list[int]:
    """Up to `count` failed seeds, covering as many different failure modes as possible."""
    failed = sorted((o for o in outcomes if not o.success), key=lambda o: o.seed)
    chosen: list[int] = []
    for mode in dict.fromkeys(o.failure_mode for o in failed):
        chosen += [next(o.seed for o in failed if o.failure_mode == mode)]
    chosen += [o.seed for o in failed if o.seed not in chosen]
    return chosen[:count]


def episode_summary(outcome: EpisodeOutcome) -> str:
    """What happened in one episode, in a few lines."""
    d = outcome.diagnostics
    phases = " -> ".join(f"{phase}@{step}" for step, phase in outcome.phase_log)
    lines = [
        f"### Seed {outcome.seed}: {outcome.failure or 'success'}",
        f"- phases: {phases}",
        f"- steps {outcome.steps}, best staged reward {outcome.best_staged_reward:.2f}, "
        f"min end-effector to object {_cm(outcome.min_eef_target_dist)}, oscillation {outcome.oscillation}",
    ]
    if d:
        contacts = ", ".join(
            f"{k}: {v} steps (first at {d['first_finger_contact'].get(k)})"
            for k, v in d["finger_contact_steps"].items()
        )
        by_object = d.get("grasp_steps_by_object", {})
        held = f" ({', '.join(f'{k} {v}' for k, v in by_object.items())})" if len(by_object) > 1 else ""
        lines.append(
            f"- finger contacts: {contacts or 'none'}; grasped {d['grasp_steps']} steps{held} "
            f"(first at {d['first_grasp_step']}), grasp lost {d['grasp_losses']} times, "
            f"max lift {_cm(d['max_lift_m'])}"
        )
        for name, moved in _watched_displacements(d).items():
            lines.append(f"- {name} was displaced by up to {_cm(moved)}")
    errors = [e for e in outcome.perception_error if any(v is not None for v in e["error_m"].values())]
    if errors:
        text = "; ".join(
            f"{e['phase']}@{e['step']}: "
            + ", ".join(
                f"{k} {_cm(v)}" + ("" if e["detected"].get(k, True) else " (not detected)")
                for k, v in e["error_m"].items()
            )
            for e in errors[:6]
        )
        lines.append(f"- perception error (estimate vs truth): {text}")
    elif outcome.perception_error:
        lines.append("- perception: the program reported no object positions")
    if outcome.exceptions:
        lines.append(f"- {outcome.exceptions} step(s) raised; first: {outcome.first_exception}")
        if outcome.first_traceback:
            lines.append("```\n" + outcome.first_traceback.strip()[-1500:] + "\n```")
    if outcome.budget_overruns:
        lines.append(
            f"- {outcome.budget_overruns} step(s) over the 100 ms policy-time budget "
            f"(max {outcome.policy_ms.get('max', 0):.0f} ms)"
        )
    if outcome.printed:
        lines.append("- printed: " + " ".join(outcome.printed.split())[:300])
    return "\n".join(lines)


def initial_state_hint(outcomes: Sequence[EpisodeOutcome]) -> str:
    """Stochastic or systematic: do failures concentrate in some region of the initial state?"""
    failed = [o for o in outcomes if not o.success]
    passed = [o for o in outcomes if o.success]
    if not failed:
        return "Every seed succeeded."
    if not passed:
        return (
            "Every seed failed, whatever the initial state: the cause is systematic (vision, logic or a "
            "constant), not bad luck."
        )
    best = None
    for name, values in _initial_features(outcomes).items():
        for threshold in sorted(set(values.values())):
            for below in (True, False):
                in_region = {seed: (v <= threshold) == below for seed, v in values.items()}
                caught = sum(in_region[o.seed] for o in failed)
                spared = sum(not in_region[o.seed] for o in passed)
                accuracy = (caught / len(failed) + spared / len(passed)) / 2
                if best is None or accuracy > best[0]:
                    best = (accuracy, name, threshold, below, caught, len(passed) - spared)
    accuracy, name, threshold, below, caught, also = best
    if accuracy >= 0.8 and caught >= 2:
        side = "at most" if below else "above"
        return (
            f"Failures concentrate where {name} is {side} {threshold:.3f} ({caught} of {len(failed)} failures, "
            f"{also} of {len(passed)} successes): a systematic weakness in that region."
        )
    return (
        "Failures show no clear relation to the initial object positions or yaws: they look stochastic, so small "
        "threshold or gain changes may not help; look for what differs inside the failing episodes."
    )


def regression_note(child: Sequence[EpisodeOutcome], parent: Sequence[EpisodeOutcome]) -> str:
    """Seeds the parent solved that this program fails."""
    solved = {o.seed for o in parent if o.success}
    lost = sorted(o.seed for o in child if not o.success and o.seed in solved)
    if not lost:
        return ""
    return (
        f"Regression: seeds {', '.join(map(str, lost))} were solved by this program's parent and fail now; "
        "the last change broke something there."
    )


def contact_sheet(outcome: EpisodeOutcome, out_path: Path, annotate: bool = True) -> Path | None:
    """One PNG: agentview (top) and the side view (bottom) at up to five key steps of an episode."""
    frames = _pick_frames(outcome.key_frames)
    if not frames:
        return None
    columns = []
    for frame in frames:
        tiles = []
        for camera_name in ("agentview", "side"):
            path = frame["files"].get(camera_name)
            image = cv2.imread(path) if path else None
            if image is None:
                image = np.zeros((256, 256, 3), np.uint8)
            image = image[:, :, ::-1].copy()  # RGB
            if annotate and camera_name in outcome.cameras:
                _annotate(image, Camera.from_dict(outcome.cameras[camera_name]), frame)
            tiles.append(cv2.resize(image, (TILE, TILE), interpolation=cv2.INTER_AREA))
        label = np.full((22, TILE, 3), 255, np.uint8)
        cv2.putText(
            label,
            f"step {frame['step']} {frame['phase']}"[:28],
            (4, 16),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        columns.append(np.vstack([*tiles, label]))
    sheet = np.hstack(columns)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_path), sheet[:, :, ::-1])
    return out_path


def _pick_frames(key_frames: list[dict]) -> list[dict]:
    """The first and last frames and the phase changes between them, at most five."""
    if len(key_frames) <= MAX_SHEET_FRAMES:
        return key_frames
    middle = [f for f in key_frames[1:-1] if f["why"] == "phase"] or key_frames[1:-1]
    picks = np.linspace(0, len(middle) - 1, MAX_SHEET_FRAMES - 2).round().astype(int)
    return [key_frames[0], *[middle[i] for i in sorted(set(picks))], key_frames[-1]]


def _annotate(image: np.ndarray, camera: Camera, frame: dict) -> None:
    scale = image.shape[0] / camera.height
    for name, true_pos in frame.get("true", {}).items():
        _mark(image, camera, true_pos, scale, TRUE_COLOUR, "circle")
        estimate = frame.get("estimated", {}).get(name)
        if estimate is not None:
            _mark(image, camera, estimate, scale, ESTIMATE_COLOUR, "cross")


def _mark(image, camera: Camera, position, scale: float, colour, shape: str) -> None:
    rows, cols, depth = camera.project(np.asarray(position, dtype=float))
    if depth[0] <= 0:
        return
    point = (int(round(cols[0] * scale)), int(round(rows[0] * scale)))
    if shape == "circle":
        cv2.circle(image, point, 6, colour, 1, cv2.LINE_AA)
    else:
        cv2.drawMarker(image, point, colour, cv2.MARKER_CROSS, 10, 1, cv2.LINE_AA)


def _initial_state(name: str, position, yaw: float | None) -> str:
    turned = "" if yaw is None else f", {math.degrees(yaw):+.0f}"
    return f"{name} ({position[0]:+.3f}, {position[1]:+.3f}{turned})"


def _watched_displacements(diagnostics: dict) -> dict[str, float]:
    moved = diagnostics.get("watched_displacement_m", {})
    if isinstance(moved, dict):
        return moved
    # Outcomes recorded before tasks could watch several objects kept one name and one number.
    return {diagnostics["watched_object"]: moved} if diagnostics.get("watched_object") else {}


def _initial_features(outcomes: Sequence[EpisodeOutcome]) -> dict[str, dict[int, float]]:
    features: dict[str, dict[int, float]] = {}
    for o in outcomes:
        positions = {k: np.asarray(v) for k, v in o.initial_object_positions.items()}
        for name, p in positions.items():
            features.setdefault(f"{name} x", {})[o.seed] = float(p[0])
            features.setdefault(f"{name} y", {})[o.seed] = float(p[1])
        for name, yaw in o.initial_object_yaws.items():
            features.setdefault(f"{name} yaw (rad)", {})[o.seed] = float(yaw)
        names = sorted(positions)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                distance = float(np.linalg.norm(positions[a][:2] - positions[b][:2]))
                features.setdefault(f"the {a}-{b} distance", {})[o.seed] = distance
    return features


def _cm(metres: float | None) -> str:
    return "-" if metres is None else f"{100 * metres:.1f} cm"
