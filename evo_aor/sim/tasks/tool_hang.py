"""ToolHang (robomimic's Tool Hang): insert the hook frame into the stand, then hang the wrench on it.

Success (robosuite's): the frame assembled (the stand's shaft within 10 degrees of vertical, the
frame's tip within 5 cm of the stand's base, the frame's post between the stand's walls) and the
wrench on the frame (its larger hole around the frame's horizontal arm, inserted at least 5% of the
arm's length, touching it, and not touched by the gripper).
Horizon 700: robomimic's rollout horizon for Tool Hang (proficient-human data).
Staged progress, a stand-in (the env has no shaped reward): before the frame is assembled, 0.1 for
reaching the frame's grip (1 - tanh(10 d)), 0.1 while it is grasped and 0.25 (1 - tanh(10 d)) for
the distance d of the frame's tip to the stand's base; once assembled, 0.5 plus the same three terms
for the wrench (its grip; grasped; its hole's distance to the frame's hang point); 1.0 at success.
Randomness: robosuite's placement samplers (frame and wrench x, y within 2 cm and their rotation
within 10 degrees; the stand fixed), the robot's joint noise (the env's generator).
"""

from __future__ import annotations

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class ToolHang(Task):
    name = "tool_hang"
    robosuite_env = "ToolHang"
    default_horizon = 700
    horizon_source = "robomimic (Tool Hang)"
    objects = ("stand", "frame", "tool")
    grasp_objects = ("frame", "tool")
    watched_objects = ("stand",)
    success_text = (
        "the hook frame stands in the stand's hole (the stand upright, the frame's tip within 5 cm of the stand's"
        " base) and the wrench hangs by its larger ring on the frame's arm (at least 5% of the arm's length in, "
        "touching it) with the gripper not touching the wrench"
    )
    prompt_notes = (
        "On a white table (top z = 0.80 m) the stand (light wood, RGB about (136, 100, 52)) is fixed: a 12 x 14 "
        "cm base plate centred at (-0.08, 0.00) and a thin square post (1.2 cm) 16 cm tall rising from (-0.080, "
        "0.045), with a small green mark on the hole at its top (z = 0.96 m). The hook frame (dark wood, RGB "
        "about (72, 58, 39)) lies flat on the table: an L of 0.75 cm square rods, a 17.6 cm post ending in a 4.5 "
        "cm metal tip, and at the post's other end a 9.1 cm arm at right angles ending in a small hook; a black "
        "grip block (2.5 x 2.5 x 6.4 cm) sits on the post near the corner. Over resets its tip is at x -0.04 to "
        "0.03, y -0.13 to -0.08, its corner at x -0.14 to -0.09, y -0.32 to -0.26, its grip at x -0.12 to -0.08, "
        "y -0.29 to -0.24 (all at z 0.81). The wrench (silver-grey metal with a black 3 x 3 x 8 cm grip in its "
        "middle, 21 cm long) lies flat beside it: its larger ring (3.5 cm outside, 2.1 cm hole) at x 0.04 to "
        "0.11, y -0.14 to -0.09, its smaller ring (3 cm, 2 cm hole) at x -0.02 to 0.04, y -0.31 to -0.27, its "
        "grip at x 0.02 to 0.06, y -0.22 to -0.18. Frame and wrench positions vary by up to 2 cm and their "
        "rotations by up to 10 degrees. `stand_pos` is the stand's centre, (-0.08, 0, 0.88); `frame_pos` and "
        "`tool_pos` are the centres of the frame's and the wrench's black grips. agentview is robosuite's "
        "ToolHang camera: at (0.48, 0.25, 1.26), looking towards -x and -y and about 20 degrees down, it sees the"
        " table from the front right, the stand in the image's lower right and the frame and wrench in its lower "
        "left. The UR5e base is at (-0.56, 0, 0.912)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return dict(env.obj_body_id)

    def object_positions(self, env) -> dict[str, np.ndarray]:
        # The frame's body origin lies off its rods; its black grip block is a point on it (the
        # wrench's body origin is the centre of its grip).
        positions = super().object_positions(env)
        positions["frame"] = env.sim.data.geom_xpos[env.sim.model.geom_name2id("frame_grip_frame")]
        return positions

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {obj.name: list(obj.contact_geoms) for obj in (env.stand, env.frame, env.tool)}

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        site = env.sim.data.site_xpos
        ids = env.obj_site_id
        if env._check_frame_assembled():
            goal = np.linalg.norm(site[ids["tool_hole1_center"]] - site[ids["frame_hang_site"]])
            return 0.5 + self._stage(env, "tool", goal)
        base = env.sim.data.geom_xpos[env.obj_geom_id["stand_base"]]
        return self._stage(env, "frame", np.linalg.norm(site[ids["frame_tip_site"]] - base))

    def _stage(self, env, name: str, goal_distance: float) -> float:
        eef = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]
        reach = 1 - np.tanh(10.0 * np.linalg.norm(eef - self.object_positions(env)[name]))
        obj = getattr(env, name)
        grasped = env._check_grasp(gripper=env.robots[0].gripper, object_geoms=obj.contact_geoms)
        return float(0.1 * reach + 0.1 * grasped + 0.25 * (1 - np.tanh(10.0 * goal_distance)))

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        stand = object_positions["stand"]
        return FreeView(
            SIDE_CAMERA, (float(stand[0]), float(stand[1]) - 0.1, 0.95), distance=0.9, azimuth=60.0, elevation=-15.0
        )
