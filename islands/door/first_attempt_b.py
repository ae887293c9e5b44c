"""First attempt, written from the system prompt alone (no parent program, no episode feedback).
Approach: in the first frames, find the brass lever by colour (HSV) plus depth inside a world box
near the door; its free end is the lowest-x visible point and the door yaw comes from the
lever's principal axis. The hand points down with the fingers closing across the lever (along
the door normal), descends over it a few cm in from the free end and grasps it. It then turns
the lever down about 80 degrees, following an arc about the hub and tilting the hand with it.
Still holding the lever down, it pulls the door open along an arc about the hinge. If the door
stalls it turns the lever further; if the grasp misses it opens and tries again slightly lower.
"""
import math
import numpy as np
from evo_aor.vision import (blob_points, down_orientation, finger_axis, gripper_yaw, hsv_mask,
                            orientation_action, position_action, quat_to_matrix,
                            rotation_vector, wrap_angle)

STRATEGY = "grasp lever from above across its width, turn it down along the hub arc, then pull the door open along the hinge arc"

PARAMS = {
    # vision
    "h_lo": (8.0, 0.0, 15.0),
    "h_hi": (24.0, 18.0, 30.0),
    "s_min": (90.0, 40.0, 160.0),
    "v_min": (70.0, 30.0, 120.0),
    "y_back": (-0.295, -0.31, -0.28),
    "min_points": (15.0, 8.0, 40.0),
    "vision_frames": (3.0, 1.0, 8.0),
    "prior_x": (-0.14, -0.16, -0.12),
    "prior_y": (-0.25, -0.26, -0.24),
    "handle_z": (1.075, 1.06, 1.09),
    "end_dx": (0.0, -0.02, 0.02),
    "y_bias": (0.005, -0.01, 0.02),
    "yaw_trust": (0.7, 0.0, 1.0),
    "yaw_max": (0.13, 0.0, 0.2),
    # geometry
    "lever_len": (0.15, 0.12, 0.17),
    "grasp_inset": (0.03, 0.01, 0.07),
    "grasp_dn": (0.005, -0.01, 0.02),
    "grasp_dz": (-0.005, -0.025, 0.015),
    "retry_dz": (0.01, 0.0, 0.02),
    "hinge_du": (0.43, 0.38, 0.48),
    "hinge_dn": (0.08, 0.04, 0.12),
    # motion
    "approach_h": (0.10, 0.06, 0.18),
    "clear_h": (0.04, 0.02, 0.08),
    "gain": (12.0, 5.0, 25.0),
    "grip_gain": (20.0, 8.0, 30.0),
    "rot_gain": (0.8, 0.3, 1.5),
    "rot_limit": (0.6, 0.2, 1.0),
    "align_tol": (0.015, 0.005, 0.03),
    "align_timeout": (120.0, 60.0, 200.0),
    "descend_limit": (0.5, 0.2, 1.0),
    "descend_tol": (0.008, 0.003, 0.02),
    "descend_timeout": (50.0, 25.0, 100.0),
    "grasp_steps": (16.0, 12.0, 25.0),
    "grasp_empty": (0.45, 0.35, 0.50),
    # turning the handle
    "turn_angle": (1.40, 1.22, 1.57),
    "turn_max": (1.57, 1.40, 1.70),
    "turn_rate": (0.03, 0.01, 0.06),
    "turn_hold": (6.0, 0.0, 20.0),
    "turn_timeout": (90.0, 40.0, 160.0),
    "tilt_follow": (0.8, 0.0, 1.0),
    # pulling the door
    "open_angle": (0.38, 0.32, 0.45),
    "pull_rate": (0.008, 0.003, 0.02),
    "lag_max": (0.06, 0.02, 0.12),
    "stall_steps": (25.0, 10.0, 60.0),
}
P = {name: spec[0] for name, spec in PARAMS.items()}


def _axis_rot(k, a):
    k = np.asarray(k, float)
    k = k / (np.linalg.norm(k) + 1e-12)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class Vision:
    def reset(self, camera):
        self._cam = camera
        self._pos_list = []
        self._yaw_list = []
        self._pos = np.array([P["prior_x"], P["prior_y"], P["handle_z"]])
        self._yaw = 0.0
        self._det = False
        self._calls = 0

    def _measure(self, obs):
        lo = np.array([P["h_lo"], P["s_min"], P["v_min"]])
        hi = np.array([P["h_hi"], 255.0, 255.0])
        mask = hsv_mask(obs.rgb, lo, hi)
        low = np.array([-0.35, P["y_back"], 1.02])
        high = np.array([0.10, -0.17, 1.13])
        pts = blob_points(self._cam, mask, obs.depth, low=low, high=high,
                          min_points=int(P["min_points"]))
        if pts is None or len(pts) < int(P["min_points"]):
            return None
        pts = np.asarray(pts, float)
        x_end = float(np.percentile(pts[:, 0], 2.0))
        near = pts[pts[:, 0] < x_end + 0.06]
        y = float(np.median(near[:, 1])) - P["y_bias"]
        pos = np.array([x_end + P["end_dx"], y, P["handle_z"]])
        if not (-0.20 < pos[0] < -0.08 and -0.29 < pos[1] < -0.21):
            return None
        yaw = 0.0
        lever = pts[pts[:, 0] < x_end + 0.11][:, :2]
        if len(lever) >= 10:
            c = lever - lever.mean(axis=0)
            w, v = np.linalg.eigh(c.T @ c)
            if w[1] > 6.0 * max(w[0], 1e-12):
                e = v[:, 1]
                if e[0] < 0:
                    e = -e
                yaw = math.atan2(e[1], e[0]) * P["yaw_trust"]
                yaw = float(np.clip(yaw, -P["yaw_max"], P["yaw_max"]))
        return pos, yaw

    def __call__(self, obs):
        if len(self._pos_list) < int(P["vision_frames"]) and self._calls < 10:
            self._calls += 1
            m = self._measure(obs)
            if m is not None:
                self._pos_list.append(m[0])
                self._yaw_list.append(m[1])
                self._pos = np.median(np.array(self._pos_list), axis=0)
                self._yaw = float(np.median(np.array(self._yaw_list)))
                self._det = True
        return {
            "handle_pos": self._pos.copy(),
            "handle_detected": bool(self._det),
            "door_yaw": self._yaw,
            "eef_pos": np.asarray(obs.eef_pos, float),
            "eef_quat": np.asarray(obs.eef_quat, float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, float),
            "step": obs.step,
        }


class Controller:
    phase = "align"

    def reset(self):
        self.phase = "align"
        self._t = 0
        self._theta = 0.0
        self._phi = 0.0
        self._goal = P["turn_angle"]
        self._hold = 0
        self._stall = 0
        self._tries = 0
        self._zextra = 0.0
        self._yaw_g = None

    def _next(self, phase):
        self.phase = phase
        self._t = 0

    def _geometry(self, f, quat):
        h = np.asarray(f["handle_pos"], float)
        psi = float(f.get("door_yaw", 0.0))
        u = np.array([math.cos(psi), math.sin(psi), 0.0])
        n = np.array([-math.sin(psi), math.cos(psi), 0.0])
        hub = h + P["lever_len"] * u
        d0 = finger_axis(0.0)
        base = math.atan2(n[1], n[0]) - math.atan2(d0[1], d0[0])
        ref = gripper_yaw(quat) if self._yaw_g is None else self._yaw_g
        self._yaw_g = wrap_angle(base + math.pi * round(wrap_angle(ref - base) / math.pi))
        hinge = hub - P["hinge_du"] * u - P["hinge_dn"] * n
        return {"u": u, "n": n, "hub": hub, "hinge": hinge}

    def _arc(self, g, theta):
        a = -(P["lever_len"] - P["grasp_inset"])
        c = P["grasp_dz"] + self._zextra
        z = np.array([0.0, 0.0, 1.0])
        return (g["hub"] + (a * math.cos(theta) - c * math.sin(theta)) * g["u"]
                + (a * math.sin(theta) + c * math.cos(theta)) * z + P["grasp_dn"] * g["n"])

    def _target(self, g):
        p = self._arc(g, self._theta)
        hinge = np.array([g["hinge"][0], g["hinge"][1], p[2]])
        return hinge + _rz(self._phi) @ (p - hinge)

    def _R(self, g):
        return (_rz(self._phi) @ _axis_rot(g["n"], -P["tilt_follow"] * self._theta)
                @ down_orientation(self._yaw_g))

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"], float)
        quat = np.asarray(f["eef_quat"], float)
        qpos = np.asarray(f["gripper_qpos"], float)
        g = self._geometry(f, quat)
        self._t += 1
        grip, gain, limit = -1.0, P["gain"], 1.0
        R = self._R(g)

        if self.phase == "align":
            tgt = self._arc(g, 0.0) + np.array([0.0, 0.0, P["approach_h"]])
            if eef[2] < g["hub"][2] + P["clear_h"]:
                tgt = np.array([eef[0], eef[1], tgt[2]])
            rerr = float(np.linalg.norm(rotation_vector(R @ quat_to_matrix(quat).T)))
            if ((np.linalg.norm(tgt - eef) < P["align_tol"] and rerr < 0.1)
                    or self._t > P["align_timeout"]):
                self._next("descend")
        elif self.phase == "descend":
            tgt = self._arc(g, 0.0)
            limit = P["descend_limit"]
            if np.linalg.norm(tgt - eef) < P["descend_tol"] or self._t > P["descend_timeout"]:
                self._next("grasp")
        elif self.phase == "grasp":
            tgt = self._arc(g, 0.0)
            grip = 1.0
            if self._t >= P["grasp_steps"]:
                if qpos[0] > P["grasp_empty"] and self._tries < 2:
                    self._tries += 1
                    self._zextra -= P["retry_dz"]
                    self._next("align")
                else:
                    self._hold = 0
                    self._next("turn")
        else:  # turn / pull
            grip, gain = 1.0, P["grip_gain"]
            if (self.phase == "turn" and self._phi == 0.0 and qpos[0] > P["grasp_empty"]
                    and self._tries < 2):
                self._tries += 1
                self._theta = 0.0
                self._next("align")
                tgt = self._arc(g, 0.0) + np.array([0.0, 0.0, P["approach_h"]])
                grip = -1.0
            else:
                lag = float(np.linalg.norm(self._target(g) - eef))
                if lag < P["lag_max"]:
                    self._stall = 0
                    if self._theta < self._goal:
                        self._theta = min(self._goal, self._theta + P["turn_rate"])
                    elif self.phase == "turn":
                        self._hold += 1
                        if self._hold >= P["turn_hold"]:
                            self._next("pull")
                    else:
                        self._phi = min(P["open_angle"], self._phi + P["pull_rate"])
                elif self.phase == "pull":
                    self._stall += 1
                    if self._stall > P["stall_steps"]:
                        self._goal = min(P["turn_max"], self._goal + 0.1)
                        self._stall = 0
                if self.phase == "turn" and self._t > P["turn_timeout"]:
                    self._next("pull")
                tgt = self._target(g)
                R = self._R(g)

        pos = position_action(eef, tgt, gain, limit=limit)
        rot = orientation_action(quat, R, P["rot_gain"], limit=P["rot_limit"])
        return [float(v) for v in pos] + [float(v) for v in rot] + [float(grip)]
