"""What a policy sees at one control step: proprioception, the camera model and lazy RGB-D.

Reading `obs.rgb`, `obs.depth` or calling `obs.frame()` renders the agentview camera once for this
step (RGB and depth together); a policy that never reads them costs no render at all. Images are
top-down (OpenCV convention): rgb is uint8 HxWx3, depth is float32 HxW metric z-depth in metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from evo_aor.sim.camera import Camera

Frame = tuple[np.ndarray, np.ndarray]
ARM_FIELDS = ("eef_pos", "eef_quat", "gripper_qpos")  # an arm's proprioception, as `Arm` holds it


@dataclass(frozen=True)
class Arm:
    """One arm's proprioception: its end effector (world metres, orientation x, y, z, w in the world
    frame) and its gripper's joint positions (empty where a tool is fixed to the arm)."""

    eef_pos: np.ndarray
    eef_quat: np.ndarray
    gripper_qpos: np.ndarray


class Observation:
    """Proprioception and the agentview camera at control step `step` (period `dt` seconds).

    `eef_pos`, `eef_quat` and `gripper_qpos` are arm 0's; `arms` holds every arm (one for single-arm
    tasks, two for two-arm tasks), arm 0 first."""

    def __init__(
        self,
        step: int,
        dt: float,
        eef_pos: np.ndarray,
        eef_quat: np.ndarray,
        gripper_qpos: np.ndarray,
        camera: Camera,
        fetch_frame: Callable[[], Frame],
        arms: tuple[Arm, ...] = (),
    ):
        self.step = step
        self.dt = dt
        self.eef_pos = eef_pos  # world metres
        self.eef_quat = eef_quat  # (x, y, z, w)
        # Robotiq 85 joint positions (6 values); qpos[0] is about -0.03 open, 0.45 holding a 4 cm
        # cube and 0.52 closed on nothing.
        self.gripper_qpos = gripper_qpos
        self.arms = arms or (Arm(eef_pos, eef_quat, gripper_qpos),)
        self.camera = camera
        self._fetch_frame = fetch_frame
        self._frame: Frame | None = None

    def frame(self) -> Frame:
        """(rgb, depth) of agentview at this step, rendered on first use."""
        if self._frame is None:
            self._frame = self._fetch_frame()
        return self._frame

    @property
    def rgb(self) -> np.ndarray:
        return self.frame()[0]

    @property
    def depth(self) -> np.ndarray:
        return self.frame()[1]
