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

import math

import numpy as np

from evo_aor.vision import (
    backproject_mask,
    down_orientation,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    red_mask,
    wrap_angle,
)

STRATEGY = "centred top-down place that keeps the start yaw unless an open finger would land on cubeB (then turns the fingers across the cubeA-cubeB line), aims descend and place a couple of cm past their goal heights and hands over on crossing, lifts as soon as the gripper has settled on cubeA, and carries sideways as soon as cubeA clears cubeB's top"

PARAMS = {
    "hover_height": (0.08, 0.04, 0.15),  # m above cubeA's centre before descending
    "gain": (10.0, 4.0, 20.0),  # action per metre of position error
    "smoothing": (0.5, 0.2, 1.0),  # EMA weight of the new action
    "xy_tolerance": (0.006, 0.002, 0.015),  # m, alignment before descending
    "grasp_z_offset": (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    "grasp_steps": (15, 5, 30),  # steps holding still while the fingers close
    "carry_height": (0.95, 0.9, 1.05),  # m, height of the carry to cubeB
    "place_clearance": (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    "release_steps": (10, 4, 30),
    "retract_height": (0.1, 0.05, 0.2),
    "finger_clearance": (0.05, 0.0, 0.08),  # m, turn if an open pad would come this close to cubeB's centre
    "rot_gain": (0.5, 0.2, 1.5),  # orientation_action gain while turning
    "yaw_tolerance": (0.05, 0.02, 0.15),  # rad, yaw error allowed before descending
    "lift_clearance": (0.02, 0.008, 0.05),  # m, cubeA's bottom above cubeB's top before the carry turns sideways
    "place_timeout": (60, 35, 150),  # steps of place before releasing anyway (stalled descent)
    "descend_overshoot": (0.02, 0.0, 0.04),  # m, descend aims this far below the grasp height, handing over on crossing
    "place_overshoot": (0.02, 0.0, 0.04),  # m, place aims this far below the release height, handing over on crossing
    "carry_handoff": (0.012, 0.004, 0.03),  # m, xy error at which the carry hands over to the place
    "grasp_min_steps": (8, 4, 15),  # steps of closing before a settled gripper may start the lift
    "grasp_settle": (0.004, 0.001, 0.01),  # rad per step, gripper motion below which it counts as settled
}
FINGER_HALF_SPAN = 0.054  # m, open pad distance from the grip centre
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025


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
            "gripper": float(obs.gripper_qpos[0]),
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.quat = None
        self.yaw0 = None
        self.rotate = False
        self.target_yaw = 0.0
        self.prev_g = None
        self.settled = 0
        self.prev_z = None
        self.stall = 0
        self.aligned = False
        self.aligned_steps = 0

    def choose_yaw(self, a, b):
        """Keep the start yaw unless an open finger pad would land on cubeB; then close across the A-B line."""
        d = np.asarray(b[:2] - a[:2], dtype=float)
        if np.linalg.norm(d) < 1e-6:
            return False, self.yaw0
        fa = np.asarray(finger_axis(self.yaw0), dtype=float)[:2]
        along = abs(float(d[0] * fa[0] + d[1] * fa[1]))
        across = abs(float(d[0] * fa[1] - d[1] * fa[0]))
        if math.hypot(along - FINGER_HALF_SPAN, across) > P["finger_clearance"]:
            return False, self.yaw0
        f0 = np.asarray(finger_axis(0.0), dtype=float)
        offset = math.atan2(f0[1], f0[0])
        desired = math.atan2(d[1], d[0]) + math.pi / 2 - offset
        delta = float(wrap_angle(2.0 * (desired - self.yaw0))) / 2.0  # the gripper is symmetric under a half turn
        return True, self.yaw0 + delta

    def move(self, eef, target, gripper):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        if self.rotate and self.quat is not None:
            rot = orientation_action(self.quat, down_orientation(self.target_yaw), P["rot_gain"])
            raw[3:6] = np.asarray(rot, dtype=float)[:3]
        raw[6] = gripper
        alpha = P["smoothing"]
        action = alpha * raw + (1 - alpha) * self.last
        action[6] = gripper
        self.last = action
        return list(action)

    def hold(self, gripper):
        self.last = np.zeros(7)
        self.last[6] = gripper
        return list(self.last)

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"])
        self.quat = np.asarray(f["eef_quat"], dtype=float)
        if self.yaw0 is None:
            self.yaw0 = float(gripper_yaw(self.quat))
            self.target_yaw = self.yaw0
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        if self.phase == "reach":
            self.rotate, self.target_yaw = self.choose_yaw(a, b)
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            yaw_ok = (not self.rotate) or abs(float(wrap_angle(gripper_yaw(self.quat) - self.target_yaw))) < P["yaw_tolerance"]
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"] and abs(target[2] - eef[2]) < 0.01 and yaw_ok:
                self.phase = "descend"
            return self.move(eef, target, -1.0)
        if self.phase == "descend":
            goal_z = a[2] + P["grasp_z_offset"]
            # Aim below the grasp height and hand over on crossing it: no slow proportional tail.
            target = np.array([a[0], a[1], goal_z - P["descend_overshoot"]])
            if eef[2] < goal_z + 0.004:
                self.phase, self.timer = "grasp", 0
                self.prev_g, self.settled = None, 0
            return self.move(eef, target, -1.0)
        if self.phase == "grasp":
            self.timer += 1
            g = float(f.get("gripper", 0.0))
            if self.prev_g is not None and g > 0.2 and abs(g - self.prev_g) < P["grasp_settle"]:
                self.settled += 1
            else:
                self.settled = 0
            self.prev_g = g
            if self.timer > P["grasp_steps"] or (self.timer >= P["grasp_min_steps"] and self.settled >= 2):
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase == "lift":
            # Turn sideways as soon as cubeA's bottom clears cubeB's top: the rise and the carry overlap.
            safe_z = b[2] + HALF_B + HALF_A + P["grasp_z_offset"] + P["lift_clearance"]
            if eef[2] > min(safe_z, P["carry_height"] - 0.01):
                self.phase = "carry"
            return self.move(eef, np.array([eef[0], eef[1], P["carry_height"]]), 1.0)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["carry_handoff"]:
                self.phase, self.timer = "place", 0
                self.aligned, self.aligned_steps, self.stall, self.prev_z = False, 0, 0, None
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, target, 1.0)
        if self.phase == "place":
            self.timer += 1
            goal = self.place_target
            if np.linalg.norm((goal - eef)[:2]) < P["xy_tolerance"]:
                self.aligned = True
            if self.aligned:
                self.aligned_steps += 1
                # Aim below the release height and hand over on crossing it: no slow proportional tail.
                target = goal - np.array([0.0, 0.0, P["place_overshoot"]])
            else:
                target = goal + np.array([0.0, 0.0, 0.005])  # finish centring just above the release height
            dz = 1.0 if self.prev_z is None else float(self.prev_z - eef[2])
            self.prev_z = float(eef[2])
            if self.aligned_steps > 4 and dz < 0.0005 and eef[2] - target[2] > 0.005:
                self.stall += 1  # commanded down but not moving: cubeA already rests on cubeB
            else:
                self.stall = 0
            if eef[2] < goal[2] + 0.001 or self.stall >= 3 or self.timer > P["place_timeout"]:
                self.phase, self.timer = "release", 0
            return self.move(eef, target, 1.0)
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
