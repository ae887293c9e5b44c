"""Stack: a centred top-down place. The gripper keeps its starting yaw unless cubeB lies in the path of
a finger. Then it turns so the fingers close across the cubeA->cubeB direction (face-aligned with
cubeA when possible). cubeB's position is frozen once cubeA is in the hand.

Vision: red cubeA and green cubeB by colour, largest blob each; the median of the blob's top-face
points (back-projected with the depth image) gives x-y, the top height minus the half-size gives z,
and square_fit of the top face gives cubeA's yaw (mod 90 degrees).
Phases: reach (hover above cubeA, turning if needed) -> descend -> grasp -> lift -> carry (above
cubeB) -> place (lower until cubeA sits on cubeB) -> release -> retract -> done.
Stall fallbacks: grasp when the descent is blocked near the grasp height, release when the place is
blocked near the place height (cubeA already resting on cubeB).
"""

import math

import numpy as np

from evo_aor.vision import backproject_mask, down_orientation, finger_axis, green_mask, gripper_yaw
from evo_aor.vision import largest_component, orientation_action, param_values, red_mask, square_fit
from evo_aor.vision import wrap_angle

STRATEGY = "centred top-down place that turns the gripper, only when cubeB is in a finger's path, so the fingers close across the cubeA->cubeB direction, carries across as soon as cubeA clears cubeB while still climbing, lowers at a minimum vertical speed in descend and place, with stall-triggered grasp and release fallbacks"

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
    "rot_gain": (0.8, 0.2, 1.5),  # orientation_action gain
    "yaw_tolerance": (0.05, 0.02, 0.15),  # rad, yaw alignment before descending
    "clear_dist": (0.10, 0.07, 0.15),  # m, A-B distance beyond which a finger cannot hit cubeB
    "max_cos": (0.4, 0.2, 0.7),  # |cos| of finger axis vs A->B above which a finger may hit cubeB
    "stall_steps": (15, 6, 40),  # steps with under 0.5 mm of descent that count as blocked
    "carry_clearance": (0.04, 0.02, 0.08),  # m, cubeA's centre above cubeB's top before carrying across
    "min_descent": (0.3, 0.0, 0.6),  # floor on the downward z action while lowering in descend and place
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025


def locate(camera, mask, depth, half_size):
    """(centre, yaw) of a cube from its blob: median top-face x-y, top height minus the half-size."""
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
    yaw = None
    if len(face) >= 8:
        try:
            yaw = float(square_fit(face)[1])
        except Exception:
            yaw = None
    return np.array([x, y, top - half_size]), yaw


class Vision:
    def reset(self, camera):
        self.camera = camera
        self.cube_a = None
        self.yaw_a = None
        self.cube_b = None
        self.frozen_b = False

    def __call__(self, obs):
        # Look only while the hand is high or far: near the cubes the fingers hide them.
        near = self.cube_a is not None and np.linalg.norm(obs.eef_pos[:2] - self.cube_a[:2]) < 0.08
        look = obs.step < 3 or (not near and obs.eef_pos[2] > TABLE_Z + 0.12 and obs.step % 10 == 0)
        if look:
            rgb, depth = obs.frame()
            res_a = locate(self.camera, red_mask(rgb), depth, HALF_A)
            if res_a is not None and obs.gripper_qpos[0] < 0.3:  # not while holding it
                self.cube_a = res_a[0]
                if res_a[1] is not None:
                    self.yaw_a = res_a[1]
            if not self.frozen_b:
                res_b = locate(self.camera, green_mask(rgb), depth, HALF_B)
                if res_b is not None:
                    self.cube_b = res_b[0]
        if obs.gripper_qpos[0] > 0.3:  # holding cubeA: cubeB is frozen for the place
            self.frozen_b = self.cube_b is not None
        return {
            "cubeA_pos": self.cube_a,
            "cubeA_detected": self.cube_a is not None,
            "cubeA_yaw": self.yaw_a,
            "cubeB_pos": self.cube_b,
            "cubeB_detected": self.cube_b is not None,
            "eef_pos": obs.eef_pos,
            "eef_quat": obs.eef_quat,
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.yaw0 = None
        self.yaw_target = None
        self.R = None
        self.prev_z = None
        self.stall = 0

    def move(self, eef, quat, target, gripper, min_down=0.0):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        if min_down > 0.0 and float(target[2]) - float(eef[2]) < -0.002:
            raw[2] = min(float(raw[2]), -float(min_down))  # do not creep the last centimetres
        if self.R is not None:
            raw[3:6] = np.asarray(orientation_action(quat, self.R, P["rot_gain"]), dtype=float)[:3]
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

    def reset_stall(self, eef):
        self.prev_z = float(eef[2])
        self.stall = 0

    def stalled(self, eef):
        z = float(eef[2])
        if self.prev_z is not None and self.prev_z - z < 0.0005:
            self.stall += 1
        else:
            self.stall = 0
        self.prev_z = z
        return self.stall >= P["stall_steps"]

    def update_yaw(self, a, b, yaw_a):
        """Turn only if a finger at the starting yaw would come down on cubeB."""
        d = (b - a)[:2]
        dist = float(np.linalg.norm(d))
        u = d / dist if dist > 1e-6 else np.array([1.0, 0.0])
        if self.R is None:
            fa = np.asarray(finger_axis(self.yaw0), dtype=float)[:2]
            if dist > P["clear_dist"] or abs(float(np.dot(fa, u))) <= P["max_cos"]:
                return  # the default yaw is clear of cubeB: keep the parent's behaviour
        best = None
        if yaw_a is not None:
            for c in (yaw_a, yaw_a + math.pi / 2):
                s = abs(float(np.dot(np.asarray(finger_axis(c), dtype=float)[:2], u)))
                if best is None or s < best[0]:
                    best = (s, c)
        if best is not None and best[0] <= P["max_cos"]:
            yaw = best[1]  # face-aligned with cubeA and across the A->B direction
        else:
            fa0 = np.asarray(finger_axis(0.0), dtype=float)[:2]
            yaw = math.atan2(u[1], u[0]) + math.pi / 2 - math.atan2(fa0[1], fa0[0])
        ref = self.yaw0 if self.yaw_target is None else self.yaw_target
        yaw = ref + float(wrap_angle(yaw - ref))
        # the fingers are symmetric: yaw and yaw + pi grip alike, take the nearer
        if yaw - ref > math.pi / 2:
            yaw -= math.pi
        elif yaw - ref < -math.pi / 2:
            yaw += math.pi
        self.yaw_target = float(wrap_angle(yaw))
        self.R = down_orientation(self.yaw_target)

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"], dtype=float)
        quat = np.asarray(f["eef_quat"], dtype=float)
        if self.yaw0 is None:
            self.yaw0 = float(gripper_yaw(quat))
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"], dtype=float), np.asarray(f["cubeB_pos"], dtype=float)
        if self.phase == "reach":
            self.update_yaw(a, b, f.get("cubeA_yaw"))
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            yaw_ok = True
            if self.R is not None:
                yaw_ok = abs(float(wrap_angle(float(gripper_yaw(quat)) - self.yaw_target))) < P["yaw_tolerance"]
            if (np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"] and abs(target[2] - eef[2]) < 0.01
                    and yaw_ok):
                self.phase = "descend"
                self.reset_stall(eef)
            return self.move(eef, quat, target, -1.0)
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            stuck = self.stalled(eef)
            if abs(target[2] - eef[2]) < 0.004 or (stuck and eef[2] < target[2] + 0.025):
                self.phase, self.timer = "grasp", 0
            return self.move(eef, quat, target, -1.0, P["min_descent"])
        if self.phase == "grasp":
            self.timer += 1
            if self.timer > P["grasp_steps"]:
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase == "lift":
            # carry across as soon as cubeA clears cubeB; the carry keeps climbing to carry_height
            clear_z = b[2] + HALF_B + HALF_A + P["carry_clearance"]
            if eef[2] > P["carry_height"] - 0.01 or eef[2] > clear_z:
                self.phase = "carry"
            return self.move(eef, quat, np.array([eef[0], eef[1], P["carry_height"]]), 1.0)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]:
                self.phase = "place"
                self.reset_stall(eef)
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, quat, target, 1.0)
        if self.phase == "place":
            stuck = self.stalled(eef)
            if abs(self.place_target[2] - eef[2]) < 0.004 or (stuck and eef[2] < self.place_target[2] + 0.02):
                self.phase, self.timer = "release", 0
            return self.move(eef, quat, self.place_target, 1.0, P["min_descent"])
        if self.phase == "release":
            self.timer += 1
            if self.timer > P["release_steps"]:
                self.phase = "retract"
            return self.hold(-1.0)
        if self.phase == "retract":
            target = self.place_target + np.array([0.0, 0.0, P["retract_height"]])
            if eef[2] > target[2] - 0.01:
                self.phase = "done"
            return self.move(eef, quat, target, -1.0)
        return self.hold(-1.0)
