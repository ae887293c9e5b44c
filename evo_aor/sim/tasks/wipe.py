"""Wipe: wipe every dirt marker off the table with the pad fixed to the arm (no gripper: 6-number action).

robosuite's Wipe with its default task config (100 markers along one random path, early
terminations on). A marker counts as wiped once the pad's face passes over it within 2 cm while
nothing else touches the table. Success (robosuite's): all 100 markers wiped. robosuite ends the
episode early, as a failure, when the arm (not the pad) touches anything or a joint reaches its limit.
Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs Wipe at 500 steps, 20 Hz).
Staged progress, a stand-in from robosuite's own terms: 0.1 (1 - tanh(5 d)) for the end effector's
distance d to the centroid of the markers left (robosuite's reach term), plus 0.9 times the fraction
wiped; 1.0 at success.
Randomness: the arena's generator (the path's start, direction and turns, redrawn at every reset)
and the robot's joint noise (the env's generator).
"""

from __future__ import annotations

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class Wipe(Task):
    name = "wipe"
    robosuite_env = "Wipe"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    objects = ("dirt",)
    has_gripper = False
    hand = "a flat wiping pad fixed to the wrist (robosuite's WipingGripper; no gripper)"
    success_text = (
        "all 100 dirt markers are wiped: each has passed under the pad's face while the pad touched the table"
    )
    prompt_notes = (
        "The dirt is a path of 100 overlapping dark brown discs (RGB about (77, 61, 39); each 4 cm across, 5 mm "
        "apart, so about 50 cm long and 4 cm wide) on a white table whose top is at z = 0.90 m (the table spans x"
        " -0.10 to 0.40, y -0.40 to 0.40). The path starts at a random point and turns at random, staying within "
        "x 0.02 to 0.28, y -0.22 to 0.22; over 100 resets it spans a median 15 x 19 cm (x by y), at most 26 x 37 "
        "cm. A wiped disc is no longer drawn. `dirt_pos` is the centroid of the discs not yet wiped. The pad is a"
        " flat rectangle about 12 x 5 cm (its long side along world y at the start) whose face, pointing down, is"
        " at the end effector's position (`obs.eef_pos`); it starts near (-0.07, -0.03, 1.10), 20 cm above the "
        "table's near edge. There is no gripper: `obs.gripper_qpos` is empty. robosuite ends the episode, as a "
        "failure, when the arm (any part but the pad) touches the table, anything else or itself, or when an arm "
        "joint reaches its limit. agentview (camera at "
        "(0.50, 0, 1.35), looking down 45 degrees towards -x) sees the table and the dirt; image right is +y, "
        "image top is -x. The UR5e base is at (-0.41, 0, 0.912)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {}  # the dirt is a path of markers, not one body

    def object_positions(self, env) -> dict[str, np.ndarray]:
        markers = _unwiped_markers(env)
        if not len(markers):
            markers = _marker_positions(env, env.model.mujoco_arena.markers)
        return {"dirt": markers.mean(axis=0)}

    def reach_points(self, env) -> dict[str, np.ndarray]:
        markers = _unwiped_markers(env)
        if not len(markers):
            return {}
        eef = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]
        return {"dirt": markers[np.argmin(np.linalg.norm(markers - eef, axis=1))]}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"table": ["table_collision"]}

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        _, _, to_centroid = env._get_wipe_information()
        reach = 0.1 * (1 - np.tanh(env.distance_th_multiplier * np.linalg.norm(to_centroid)))
        return float(reach + 0.9 * len(env.wiped_markers) / env.num_markers)

    def termination(self, env) -> tuple[str, str] | None:
        if env.check_contact(env.robots[0].robot_model):
            return (
                "arm_collision",
                "the arm (not the pad) touched something or itself; robosuite ends a Wipe episode there",
            )
        if env.robots[0].check_q_limits():
            return "joint_limit", "an arm joint reached its limit; robosuite ends a Wipe episode there"
        return None

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        # The whole table from in front of the robot, the pad and the dirt path both in view.
        return FreeView(SIDE_CAMERA, (0.15, 0.0, 0.9), distance=1.1, azimuth=180.0, elevation=-45.0)


def _marker_positions(env, markers) -> np.ndarray:
    body = env.sim.model.body_name2id
    return np.array([env.sim.data.body_xpos[body(marker.root_body)] for marker in markers]).reshape(-1, 3)


def _unwiped_markers(env) -> np.ndarray:
    wiped = {marker.root_body for marker in env.wiped_markers}
    return _marker_positions(env, [m for m in env.model.mujoco_arena.markers if m.root_body not in wiped])
