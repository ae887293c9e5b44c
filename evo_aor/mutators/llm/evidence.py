"""The evidence a mutation prompt carries, built from episode outcomes: tables, histograms,
failure-episode summaries and contact sheets of key frames, as much of it as the run's evidence
preset shows.

Presets (`--evidence`):
- `paper`: what the AOR paper's agent had: success, steps, the phase log, the best staged reward,
  the minimum end-effector to object distance, the oscillation flag, exceptions and printed output,
  and key frames from the agentview camera at phase changes and regular intervals.
- `standard`: what a real robot could measure too: the gripper's opening over the episode, the
  program's own position estimates marked on the frames, and a side view from a second, fixed
  camera (assumed: a real cell would need one).
- `full`: everything the simulator knows: failure categories, initial object positions and yaws,
  the systematic-failure test on them, finger contacts, grasps, displacement of objects that must
  not move, perception error against the truth, true positions drawn on the frames, and frames at
  contacts and grasp changes.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from evo_aor.sim.camera import Camera
from evo_aor.sim.outcome import EpisodeOutcome

TILE = 224
MAX_SHEET_FRAMES = 5
TRUE_COLOUR = (60, 220, 60)  # RGB: where the object really is
ESTIMATE_COLOUR = (255, 0, 255)  # RGB: where the program thinks it is
EVENT_FRAMES = ("touch", "grasp", "drop")  # key frames the episode saves at simulator events


@dataclass(frozen=True)
class EvidencePreset:
    """What a prompt shows of an episode beyond what the program itself output."""

    name: str
    failure_modes: bool = False  # the simulator's failure category of each seed, and their histogram
    initial_state: bool = False  # initial object positions and yaws of each seed
    hint: bool = False  # the systematic-failure test on the initial state
    contacts: bool = False  # finger contacts, grasps, displacement of objects that must not move
    perception: bool = False  # the program's estimates against the true positions
    gripper: bool = False  # the gripper's opening over the episode (proprioception)
    estimates: bool = False  # the program's own estimates marked on the frames
    side_view: bool = False  # a second, fixed side camera in the contact sheets
    overlay: bool = False  # true object positions marked on the frames
    event_frames: bool = False  # frames at first touches of watched objects and grasp changes


PRESETS = {
    "paper": EvidencePreset("paper"),
    "standard": EvidencePreset("standard", gripper=True, estimates=True, side_view=True),
    "full": EvidencePreset(
        "full",
        failure_modes=True,
        initial_state=True,
        hint=True,
        contacts=True,
        perception=True,
        gripper=True,
        estimates=True,
        side_view=True,
        overlay=True,
        event_frames=True,
    ),
}


def seed_table(outcomes: Sequence[EpisodeOutcome], preset: EvidencePreset) -> str:
    """One markdown row per seed: success, (failure category,) final phase, steps, best staged reward,
    minimum end-effector distance, oscillation (and the initial state)."""
    head = ["seed", "ok", *(["failure"] if preset.failure_modes else []), "final phase", "steps"]
    head += ["best staged reward", "min eef-object (cm)", "oscillation"]
    head += ["initial x, y (m), yaw (deg)"] if preset.initial_state else []
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for o in sorted(outcomes, key=lambda o: o.seed):
        cells = [str(o.seed), "yes" if o.success else "no"]
        if preset.failure_modes:
            cells.append("" if o.success else (o.failure_mode or ""))
        distance = "-" if o.min_eef_target_dist is None else f"{100 * o.min_eef_target_dist:.1f}"
        cells += [o.final_phase, str(o.steps), f"{o.best_staged_reward:.2f}", distance, "yes" if o.oscillation else ""]
        if preset.initial_state:
            cells.append(
                "; ".join(
                    _initial_state(name, p, o.initial_object_yaws.get(name))
                    for name, p in o.initial_object_positions.items()
                )
            )
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def failure_histogram(outcomes: Sequence[EpisodeOutcome], preset: EvidencePreset) -> str:
    failed = [o for o in outcomes if not o.success]
    if not failed:
        return "none (every seed succeeded)"
    if not preset.failure_modes:
        return f"{len(failed)} of {len(outcomes)} seeds failed"
    counts = Counter(o.failure_mode or "unknown" for o in failed)
    return ", ".join(f"{mode} x{count}" for mode, count in counts.most_common())


def failure_seeds(outcomes: Sequence[EpisodeOutcome], count: int, preset: EvidencePreset) -> list[int]:
    """Up to `count` failed seeds: covering as many failure categories as possible where the preset
    knows them, else the first failures in seed order."""
    failed = sorted((o for o in outcomes if not o.success), key=lambda o: o.seed)
    chosen: list[int] = []
    if preset.failure_modes:
        for mode in dict.fromkeys(o.failure_mode for o in failed):
            chosen += [next(o.seed for o in failed if o.failure_mode == mode)]
    chosen += [o.seed for o in failed if o.seed not in chosen]
    return chosen[:count]


def episode_summary(outcome: EpisodeOutcome, preset: EvidencePreset, step_budget_ms: float) -> str:
    """What happened in one episode, in a few lines, as far as the preset shows."""
    d = outcome.diagnostics
    phases = " -> ".join(f"{phase}@{step}" for step, phase in outcome.phase_log)
    ending = outcome.failure if preset.failure_modes or outcome.failure_mode in _OWN_FAILURES else None
    lines = [
        f"### Seed {outcome.seed}: {ending or _plain_ending(outcome)}",
        f"- phases: {phases}",
        f"- steps {outcome.steps}, best staged reward {outcome.best_staged_reward:.2f}, "
        f"min end-effector to object {_cm(outcome.min_eef_target_dist)}, oscillation {outcome.oscillation}",
    ]
    if preset.gripper and outcome.trace:
        lines.append(f"- gripper opening (obs.gripper_qpos[0]) at phase changes: {_gripper_text(outcome)}")
    if preset.contacts and d:
        lines += _contact_lines(d)
    if preset.perception:
        lines += _perception_lines(outcome)
    if outcome.exceptions:
        lines.append(f"- {outcome.exceptions} step(s) raised; first: {outcome.first_exception}")
        if outcome.first_traceback:
            lines.append("```\n" + outcome.first_traceback.strip()[-1500:] + "\n```")
    if outcome.budget_overruns:
        lines.append(
            f"- {outcome.budget_overruns} step(s) over the {step_budget_ms:g} ms policy-time budget "
            f"(max {outcome.policy_ms.get('max', 0):.0f} ms)"
        )
    if outcome.printed:
        lines.append("- printed: " + " ".join(outcome.printed.split())[:300])
    return "\n".join(lines)


# Failures the program causes itself (it raised, hung, crashed, stopped): every preset names them.
_OWN_FAILURES = ("exceptions", "timeout", "crash", "rejected", "protocol", "no_steps")


def _plain_ending(outcome: EpisodeOutcome) -> str:
    if outcome.success:
        return "success"
    if outcome.final_phase == "done":
        return f"the controller reported 'done' at step {outcome.steps - 1} without success"
    return f"no success after {outcome.steps} steps; ended in phase {outcome.final_phase!r}"


def _gripper_text(outcome: EpisodeOutcome) -> str:
    openings, last_phase = [], None
    for entry in outcome.trace or []:
        if entry.get("gripper") is not None and entry["phase"] != last_phase:
            openings.append(f"{entry['phase']}@{entry['step']} {entry['gripper']:.2f}")
            last_phase = entry["phase"]
    final = (outcome.trace or [{}])[-1].get("gripper")
    return ", ".join(openings) + ("" if final is None else f"; at the end {final:.2f}")


def _contact_lines(d: dict) -> list[str]:
    contacts = ", ".join(
        f"{k}: {v} steps (first at {d['first_finger_contact'].get(k)})" for k, v in d["finger_contact_steps"].items()
    )
    by_object = d.get("grasp_steps_by_object", {})
    held = f" ({', '.join(f'{k} {v}' for k, v in by_object.items())})" if len(by_object) > 1 else ""
    lines = [
        f"- finger contacts: {contacts or 'none'}; grasped {d['grasp_steps']} steps{held} "
        f"(first at {d['first_grasp_step']}), grasp lost {d['grasp_losses']} times, "
        f"max lift {_cm(d['max_lift_m'])}"
    ]
    lines += [f"- {name} was displaced by up to {_cm(moved)}" for name, moved in _watched_displacements(d).items()]
    return lines + [_arm_line(arm, record) for arm, record in enumerate(d.get("arms", []))]


def _arm_line(arm: int, record: dict) -> str:
    """One arm's share of a two-arm episode."""
    touched = ", ".join(f"{k} {v}" for k, v in record["finger_contact_steps"].items() if v) or "nothing"
    held = ", ".join(f"{k} {v}" for k, v in record["grasp_steps_by_object"].items() if v) or "nothing"
    return (
        f"- arm {arm}: hand touched {touched} (steps); held {held} (steps); closest to where it must act "
        f"{_cm(record['min_reach_distance_m'])}; best progress {record['best_progress']:.2f}"
    )


def _perception_lines(outcome: EpisodeOutcome) -> list[str]:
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
        return [f"- perception error (estimate vs truth): {text}"]
    return ["- perception: the program reported no object positions"] if outcome.perception_error else []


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


def contact_sheet(outcome: EpisodeOutcome, out_path: Path, preset: EvidencePreset) -> Path | None:
    """One PNG: agentview (and, if the preset shows it, the side view below) at up to five key steps."""
    frames = _pick_frames(outcome.key_frames, preset)
    if not frames:
        return None
    cameras = ("agentview", "side") if preset.side_view else ("agentview",)
    columns = []
    for frame in frames:
        tiles = []
        for camera_name in cameras:
            path = frame["files"].get(camera_name)
            image = cv2.imread(path) if path else None
            if image is None:
                image = np.zeros((256, 256, 3), np.uint8)
            image = image[:, :, ::-1].copy()  # RGB
            if camera_name in outcome.cameras:
                _annotate(image, Camera.from_dict(outcome.cameras[camera_name]), frame, preset)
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


def sheet_note(preset: EvidencePreset) -> str:
    """How to read the contact sheets of this preset, for the prompt."""
    rows = (
        "agentview (what the policy sees) on top, a side view from a second camera below"
        if preset.side_view
        else "agentview frames (what the policy sees)"
    )
    when = (
        "at the start, phase changes, the first touch of an object that must not move, grasps and drops, "
        "regular intervals and the last step"
        if preset.event_frames
        else "at the start, phase changes, regular intervals and the last step"
    )
    marks = []
    if preset.overlay:
        marks.append("green circles mark where objects really are")
    if preset.estimates:
        marks.append("magenta crosses mark where the program's Vision put them")
    note = f"Each image is a contact sheet of one failure episode: {rows}, {when}, with the step and phase under each."
    return note + (f" {'; '.join(marks).capitalize()}." if marks else "")


def _pick_frames(key_frames: list[dict], preset: EvidencePreset) -> list[dict]:
    """The first and last frames and, between them, at most three more: simulator events first (where
    the preset shows them), then phase changes, then regular ones, each group spread in time."""
    frames = [f for f in key_frames if preset.event_frames or f["why"] not in EVENT_FRAMES]
    if len(frames) <= MAX_SHEET_FRAMES:
        return frames
    middle, chosen = frames[1:-1], []
    for group in (
        [f for f in middle if f["why"] in EVENT_FRAMES],
        [f for f in middle if f["why"] == "phase"],
        [f for f in middle if f["why"] not in (*EVENT_FRAMES, "phase")],
    ):
        room = MAX_SHEET_FRAMES - 2 - len(chosen)
        if room <= 0:
            break
        if len(group) > room:
            picks = np.linspace(0, len(group) - 1, room).round().astype(int)
            group = [group[i] for i in sorted(set(picks))]
        chosen += group
    return [frames[0], *sorted(chosen, key=lambda f: f["step"]), frames[-1]]


def _annotate(image: np.ndarray, camera: Camera, frame: dict, preset: EvidencePreset) -> None:
    scale = image.shape[0] / camera.height
    for name, true_pos in frame.get("true", {}).items():
        if preset.overlay:
            _mark(image, camera, true_pos, scale, TRUE_COLOUR, "circle")
        estimate = frame.get("estimated", {}).get(name)
        if preset.estimates and estimate is not None:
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


def _cm(metres: float | None) -> str:
    return "-" if metres is None else f"{100 * metres:.1f} cm"
