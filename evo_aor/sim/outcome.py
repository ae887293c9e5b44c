"""The structured record of one episode: what the evaluator, the database and the mutators read."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields


@dataclass
class EpisodeOutcome:
    """Everything observed in one episode of one program on one seed. JSON-serialisable."""

    task: str
    seed: int
    program_hash: str
    success: bool = False
    steps: int = 0
    failure: str | None = None  # one line an LLM can act on; None on success
    failure_mode: str | None = None  # a category: grasp_miss, pushed_target, timeout, arm_collision, ...
    reward: float = 0.0  # the env's return (sparse task reward summed over steps)
    best_staged_reward: float = 0.0  # best progress in [0, 1] (reach, grasp, lift, place)
    final_staged_reward: float = 0.0
    final_phase: str = "?"
    phase_log: list[list] = field(default_factory=list)  # [step, phase] at every change
    min_eef_target_dist: float | None = None  # metres, end effector to the nearest of the task's reach points
    oscillation: bool = False
    exceptions: int = 0
    first_exception: str | None = None
    first_traceback: str | None = None
    nonfinite_actions: int = 0
    clamped_actions: int = 0
    policy_ms: dict = field(default_factory=dict)  # mean, p95, max of policy time per step
    budget_overruns: int = 0  # steps over the per-step policy-time budget
    perception_error: list[dict] = field(default_factory=list)  # at the start and each phase change
    diagnostics: dict = field(default_factory=dict)  # finger contacts, watched-object displacement, ...
    initial_object_positions: dict = field(default_factory=dict)
    initial_object_yaws: dict = field(default_factory=dict)  # radians about world z, from each body's quaternion
    initial_gripper_yaw: float | None = None  # radians, evo_aor.vision.gripper_yaw of the first eef_quat
    initial_state_digest: str = ""  # hash of the state after reset: a seed gives the same one in any worker
    cameras: dict = field(default_factory=dict)  # camera models, to project positions onto frames
    key_frames: list[dict] = field(default_factory=list)
    renders: int = 0
    timing: dict = field(default_factory=dict)  # physics ms per step, render ms per render, start-up s
    wall_s: float = 0.0
    printed: str = ""
    jail: dict = field(default_factory=dict)  # which sandbox layers were on in the policy process
    weaker_sandbox: dict = field(default_factory=dict)  # layers missing by the user's choice: {layer: status}
    worker_pid: int = 0  # the process that ran the simulator
    trace: list[dict] | None = None  # per step: phase, action, features, eef (only if recorded)
    # Key frames as PNG bytes by path relative to the frames folder, until `rundir.save_key_frames`
    # writes them on the machine that asked for them (a worker's disk may be another machine's).
    frame_png: dict[str, bytes] = field(default_factory=dict)

    def to_dict(self, include_trace: bool = False) -> dict:
        data = asdict(self)
        data.pop("frame_png")
        if not include_trace:
            data.pop("trace")
        return data

    def to_json(self, include_trace: bool = False) -> str:
        return json.dumps(self.to_dict(include_trace), default=_json_default)

    @classmethod
    def from_dict(cls, data: dict) -> EpisodeOutcome:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


def _json_default(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, float):
        return None
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
