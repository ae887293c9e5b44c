"""Lift: pick the red cube up off the table (success: cube centre 4 cm above the table top).

Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark, every task at 500 steps, 20 Hz).
"""

from __future__ import annotations

import numpy as np

from evo_aor.sim.tasks.base import Task


class Lift(Task):
    name = "lift"
    robosuite_env = "Lift"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    objects = ("cube",)
    grasp_objects = ("cube",)
    release_required = False
    prompt_notes = (
        "The cube is red (half-size 2.0-2.2 cm) on a white table whose top is at z = 0.80 m; it starts within "
        "3 cm of (0, 0) with a random yaw. The UR5e base is at (-0.56, 0, 0.912)."
    )
    success_text = "the red cube's centre is more than 4 cm above the table top (z > 0.84 m)"

    def object_bodies(self, env) -> dict[str, int]:
        return {"cube": env.cube_body_id}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"cube": list(env.cube.contact_geoms)}

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        cube = env.sim.data.body_xpos[env.cube_body_id]
        eef = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]
        reward = 0.25 * (1 - np.tanh(10.0 * np.linalg.norm(eef - cube)))
        if env._check_grasp(gripper=env.robots[0].gripper, object_geoms=env.cube):
            table_z = env.model.mujoco_arena.table_offset[2]
            lifted = np.clip((cube[2] - table_z - 0.02) / 0.02, 0.0, 1.0)
            reward = 0.5 + 0.45 * lifted
        return float(reward)
