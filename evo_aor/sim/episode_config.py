"""What an episode is asked to do (`EpisodeConfig`, and the one a search's settings give) and what a
per-step callback sees (`StepView`). Plain data: importing it does not load the simulator."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from evo_aor.config import SearchConfig
from evo_aor.sandbox.client import PolicyLimits

if TYPE_CHECKING:
    from evo_aor.sim.tasks import Task


@dataclass(frozen=True)
class EpisodeConfig:
    """How an episode is run; the same config and seed give the same trajectory."""

    horizon: int | None = None  # None: the task's default (its `default_horizon`)
    success_hold_steps: int = 5  # success must hold this many consecutive steps to end early
    image_size: int = 256
    limits: PolicyLimits = field(default_factory=PolicyLimits)
    wall_limit_s: float = 1800.0
    frame_every: int = 100  # key-frame interval in steps (when frames are saved)
    record_trace: bool = True  # keep phase, action, features and eef of every step
    physics: str = "lean"  # lean: the lean control step; robosuite: robosuite's env.step (the reference)

    def horizon_for(self, task: Task) -> int:
        return self.horizon if self.horizon is not None else task.default_horizon


def episode_config_for(config: SearchConfig) -> EpisodeConfig:
    """The episodes of a search: its horizon and time limits, no per-step trace."""
    return EpisodeConfig(
        horizon=config.horizon,
        record_trace=False,
        physics=config.physics,
        wall_limit_s=config.episode_wall_limit_s,
        limits=PolicyLimits(
            step_budget_ms=config.step_budget_ms,
            step_hard_limit_s=config.step_hard_limit_s,
            load_limit_s=config.policy_load_limit_s,
            weaker_sandbox=config.weaker_sandbox,
        ),
    )


@dataclass(frozen=True)
class StepView:
    """One control step as an `on_step` callback sees it: what the policy reported, the action
    applied, whether the task's success holds after it, and `render(camera)` for the RGB frame of
    any camera (agentview or the side view) at the state after the step."""

    step: int
    phase: str
    features: dict | None
    action: np.ndarray
    success: bool
    render: Callable[[str], np.ndarray]
