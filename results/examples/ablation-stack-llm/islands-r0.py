"""Stack, the way the AOR paper's agent ended up doing it: a centred top-down place with the gripper
at a fixed yaw (fingers along world y), with cubeB's position frozen once cubeA is in the hand.

Vision: red cubeA and green cubeB by colour, largest blob each; the median of the blob's top-face
points (back-projected with the depth image) gives x-y, the top height minus the half-size gives z.
Only points just above the table count, because the UR5e's links are green too.
Phases: reach (hover above cubeA) -> descend -> grasp (stationary close) -> lift -> carry (above
cubeB) -> place (lower until cubeA sits on cubeB) -> release -> retract -> done.
The gripper never turns, so when the cubes are rotated the fingers may land on an edge of cubeA or
brush cubeB while placing: the failure the paper could not get rid of.
"""

import numpy as np

from evo_aor.vision import (
    backproject_mask,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    quat_to_matrix,
    red_mask,
    rotation_vector,
    yaw_matrix,
)

STRATEGY = "fixed-yaw centred top-down place that turns the hand 90 degrees before the grasp only when an open finger pad would land on cubeB, carries cubeA low (5 cm above cubeB's top), then lowers it onto cubeB's centre and releases on arrival"

PARAMS = {
    "hover_height": (0.08, 0.04, 0.15),  # m above cubeA's centre before descending
    "gain": (10.0, 4.0, 20.0),  # action per metre of position error
    "smoothing": (0.5, 0.2, 1.0),  # EMA weight of the new action
    "xy_tolerance": (0.006, 0.002, 0.015),  # m, alignment before descending
    "grasp_z_offset": (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    "grasp_steps": (15, 5, 30),  # steps holding still while the fingers close
    "carry_height": (0.92, 0.9, 1.05),  # m, height of the carry to cubeB (held cubeA's bottom ~5 cm above cubeB's top)
    "place_clearance": (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    "release_steps": (10, 4, 30),
    "retract_height": (0.1, 0.05, 0.2),
    "pad_clearance": (0.055, 0.03, 0.08),  # m, open pad centre to cubeB centre below which the hand turns 90 deg
    "rot_gain": (0.6, 0.2, 1.5),  # orientation_action gain while turning/holding the turned hand
    "yaw_tolerance": (0.08, 0.03, 0.2),  # rad, rotation error allowed before descending
    "grasp_min_steps": (8, 4, 15),  # closing steps before a stalled gripper may start the lift
    "stall_delta": (0.004, 0.001, 0.01),  # rad/step change of gripper_qpos[0] counted as stalled
    "lift_clear": (0.015, 0.005, 0.05),  # m, cubeA's bottom above cubeB's top before the carry starts
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025
PAD_OFFSET = 0.054  # m, each open finger pad's distance from the grasp centre along the finger axis


def locate(camera, mask, depth, half_size):
    """Centre of a cube from its blob: median top-face x-y, top height minus the half-size."""
    blob = largest_component(mask)
    if blob is None:
        return None
    points = backproject_mask(camera, blob, depth)
    if points is None:
        return None
    points = points[points[:, 2] < TABLE_Z + 2 * half_size + 0.01]  # cubes only, not the arm
    if len(points) < 10:
        return None
    top = np.percentile(points[:, 2], 90)
    face = points[points[:, 2] > top - 0.004]
    x, y = np.median(face[:, 0]), np.median(face[:, 1])
    return np.array([x, y, top - half_size])


class Vision:
    def reset(self, camera):
        self.camera = camera
        self.cube_a = None
        self.cube_b = None
        self.frozen_b = False

    def __call__(self, obs):
        # Look only while the hand is high or far: near the cubes the fingers hide them.
        near = self.cube_a is not None and np.linalg.norm(obs.eef_pos[:2] - self.cube_a[:2]) < 0.08
        look = obs.step < 3 or (not near and obs.eef_pos[2] > TABLE_Z + 0.12 and obs.step % 10 == 0)
        if look:
            rgb, depth = obs.frame()
            a = locate(self.camera, red_mask(rgb), depth, HALF_A)
            if a is not None and obs.gripper_qpos[0] < 0.3:  # not while holding it
                self.cube_a = a
            if not self.frozen_b:
                b = locate(self.camera, green_mask(rgb), depth, HALF_B)
                if b is not None:
                    self.cube_b = b
        if obs.gripper_qpos[0] > 0.3:  # holding cubeA: cubeB is frozen for the place
            self.frozen_b = self.cube_b is not None
        return {
            "cubeA_pos": self.cube_a,
            "cubeA_detected": self.cube_a is not None,
            "cubeB_pos": self.cube_b,
            "cubeB_detected": self.cube_b is not None,
            "eef_pos": obs.eef_pos,
            "eef_quat": obs.eef_quat,
            "gripper_q": float(obs.gripper_qpos[0]),
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.quat = None
        self.R_target = None  # None: no rotation command at all, exactly as before
        self.yaw_chosen = False
        self.prev_q = None
        self.stall = 0

    def rotation(self):
        if self.R_target is None or self.quat is None:
            return np.zeros(3)
        rot = np.asarray(orientation_action(self.quat, self.R_target, P["rot_gain"]), dtype=float)
        return np.clip(rot, -1.0, 1.0)

    def rotation_error(self):
        if self.R_target is None or self.quat is None:
            return 0.0
        R = quat_to_matrix(self.quat)
        return float(np.linalg.norm(rotation_vector(self.R_target @ R.T)))

    def choose_yaw(self, a, b):
        """Turn the hand 90 degrees about the vertical only when an open finger pad would land on cubeB."""
        yaw0 = gripper_yaw(self.quat)
        d = (np.asarray(b) - np.asarray(a))[:2]

        def pad_gap(yaw):
            u = np.asarray(finger_axis(yaw), dtype=float)[:2]
            return min(np.linalg.norm(d - PAD_OFFSET * u), np.linalg.norm(d + PAD_OFFSET * u))

        turn = -np.pi / 2 if yaw0 > 0 else np.pi / 2
        gap0, gap1 = pad_gap(yaw0), pad_gap(yaw0 + turn)
        if gap0 < P["pad_clearance"] and gap1 > gap0 + 0.005:
            self.R_target = yaw_matrix(turn) @ quat_to_matrix(self.quat)

    def move(self, eef, target, gripper):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        raw[6] = gripper
        alpha = P["smoothing"]
        action = alpha * raw + (1 - alpha) * self.last
        action[3:6] = self.rotation()
        action[6] = gripper
        self.last = action
        return list(action)

    def hold(self, gripper):
        self.last = np.zeros(7)
        self.last[3:6] = self.rotation()
        self.last[6] = gripper
        return list(self.last)

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"])
        self.quat = f["eef_quat"]
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        if self.phase == "reach":
            if not self.yaw_chosen and self.quat is not None:
                self.yaw_chosen = True
                self.choose_yaw(a, b)
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            if (
                np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]
                and abs(target[2] - eef[2]) < 0.01
                and self.rotation_error() < P["yaw_tolerance"]
            ):
                self.phase = "descend"
            return self.move(eef, target, -1.0)
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            if abs(target[2] - eef[2]) < 0.004:
                self.phase, self.timer = "grasp", 0
            return self.move(eef, target, -1.0)
        if self.phase == "grasp":
            self.timer += 1
            q = f.get("gripper_q")
            if q is not None and self.prev_q is not None and q > 0.2 and abs(q - self.prev_q) < P["stall_delta"]:
                self.stall += 1
            else:
                self.stall = 0
            self.prev_q = q
            if self.timer > P["grasp_steps"] or (self.timer >= P["grasp_min_steps"] and self.stall >= 2):
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase == "lift":
            # cubeA's bottom is HALF_A + grasp_z_offset below the eef; carry once it clears cubeB's top.
            clear_z = b[2] + HALF_B + HALF_A + P["grasp_z_offset"] + P["lift_clear"]
            if eef[2] > min(P["carry_height"] - 0.01, clear_z):
                self.phase = "carry"
            return self.move(eef, np.array([eef[0], eef[1], P["carry_height"]]), 1.0)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]:
                self.phase = "place"
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, target, 1.0)
        if self.phase == "place":
            if abs(self.place_target[2] - eef[2]) < 0.004:
                self.phase, self.timer = "release", 0
            return self.move(eef, self.place_target, 1.0)
        if self.phase == "release":
            self.timer += 1
            if self.timer > P["release_steps"]:
                self.phase = "retract"
            return self.hold(-1.0)
        if self.phase == "retract":
            target = self.place_target + np.array([0.0, 0.0, P["retract_height"]])
            if eef[2] > target[2] - 0.01:
                self.phase = "done"
            return self.move(eef, target, -1.0)
        return self.hold(-1.0)
