"""First attempt, written from the system prompt alone (no parent program, no episode feedback).
Arm 0 lifts the lid off the start bin by its handle bar and sets it down on its own table, then
estimates the hammer handle's line from wood-coloured pixels (nominal pose as fallback), grasps
the handle a little towards -y, turns it to lie along y and holds it at a mid-air handover point
between the tables. Arm 1 meanwhile picks the red cube (red-blob box pose) out of the target bin
and drops it in the trash bin, then grasps the hammer handle just +y of arm 0's fingers; arm 0
lets go and backs off, and arm 1 turns the hammer diagonal and lowers it into the target bin.
"""
import math
import numpy as np
from evo_aor.vision import (blob_points, box_pose, red_mask, hsv_mask, position_action,
                            orientation_action, down_orientation, finger_axis, gripper_yaw)

STRATEGY = "arm0 removes lid and hands the hammer over mid-air; arm1 bins the cube, then places the hammer"
PARAMS = {
    "pos_gain": (12.0, 5.0, 20.0),
    "rot_gain": (1.0, 0.3, 2.0),
    "travel_z": (1.05, 1.00, 1.15),
    "lid_grasp_dz": (-0.001, -0.012, 0.012),
    "lid_place_x": (-0.15, -0.25, -0.08),
    "lid_release_z": (0.90, 0.84, 1.00),
    "hammer_grasp_z": (0.835, 0.822, 0.855),
    "hammer_off0": (-0.035, -0.07, 0.0),
    "hand_y0": (-0.05, -0.14, 0.0),
    "hand_z": (1.00, 0.92, 1.12),
    "hand_sep": (0.085, 0.06, 0.12),
    "hand_dz1": (0.0, -0.01, 0.015),
    "trash_grasp_z": (0.836, 0.826, 0.852),
    "trash_release_z": (0.93, 0.86, 1.02),
    "place_yaw": (0.785, 0.0, 1.571),
    "place_z": (0.89, 0.85, 0.96),
    "close_steps": (16.0, 10.0, 25.0),
    "open_steps": (12.0, 6.0, 20.0),
    "grip_fail": (0.495, 0.47, 0.515),
    "reach_tol": (0.012, 0.006, 0.025),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

LID = np.array([0.20, -0.45, 0.976])
PAY = np.array([0.20, -0.45, 0.826])
TRASH = np.array([-0.20, 0.45, 0.831])
TGT = np.array([-0.20, 0.45, 0.806])
TBIN = np.array([0.20, 0.45, 0.806])
_FA = finger_axis(0.0)
FA_OFF = math.atan2(float(_FA[1]), float(_FA[0]))


def near(a, ref, sym=math.pi):
    return ref + (a - ref + sym / 2) % sym - sym / 2


def grip_yaw(axis_angle, ref, sym=math.pi):
    """Gripper yaw whose fingers close along world angle axis_angle, nearest to ref."""
    return near(axis_angle - FA_OFF, ref, sym)


def _at(p, tgt, tol):
    return float(np.linalg.norm(np.asarray(p) - np.asarray(tgt))) < tol


class Vision:
    def reset(self, camera):
        self.cam = camera
        self.trash = None
        self.tyaw = 0.0
        self.hist = []

    def _trash(self, cam, rgb, depth):
        pts = blob_points(cam, red_mask(rgb), depth, low=(-0.36, 0.29, 0.815),
                          high=(-0.04, 0.61, 0.90), min_points=8)
        if pts is None:
            return
        try:
            c, yaw = box_pose(pts, 0.02)
        except Exception:
            return
        if c is not None and np.linalg.norm(np.asarray(c)[:2] - TRASH[:2]) < 0.06:
            self.trash = np.asarray(c, dtype=float)
            self.tyaw = float(yaw)

    def _hammer(self, cam, rgb, depth):
        mask = hsv_mask(rgb, np.array([8, 45, 60]), np.array([28, 200, 255]))
        pts = blob_points(cam, mask, depth, low=(0.06, -0.59, 0.812),
                          high=(0.34, -0.31, 0.87), min_points=25)
        if pts is None or len(pts) < 25:
            return
        xy = np.asarray(pts)[:, :2]
        m = xy.mean(axis=0)
        w, v = np.linalg.eigh(np.cov((xy - m).T))
        if w[1] < 4.0 * max(w[0], 1e-9):
            return
        d = v[:, 1]
        if d[1] < 0:
            d = -d
        phi = float(np.clip(math.atan2(d[1], d[0]), math.pi / 2 - 0.6, math.pi / 2 + 0.6))
        d = np.array([math.cos(phi), math.sin(phi)])
        c = m + d * float(np.dot(PAY[:2] - m, d))
        if np.linalg.norm(c - PAY[:2]) < 0.03:
            self.hist = (self.hist + [(c, phi)])[-5:]

    def __call__(self, obs):
        cam = obs.camera if obs.camera is not None else self.cam
        if obs.step % 2 == 0:
            rgb, depth = obs.rgb, obs.depth
            self._trash(cam, rgb, depth)
            self._hammer(cam, rgb, depth)
        f = {}
        if self.hist:
            c = np.median(np.array([h[0] for h in self.hist]), axis=0)
            phi = float(np.median([h[1] for h in self.hist]))
            f["payload_pos"] = np.array([c[0], c[1], PAY[2]])
            f["payload_yaw"], f["payload_detected"] = phi, True
        else:
            f["payload_pos"], f["payload_yaw"], f["payload_detected"] = PAY.copy(), math.pi / 2, False
        f["trash_pos"] = self.trash if self.trash is not None else TRASH.copy()
        f["trash_yaw"], f["trash_detected"] = self.tyaw, self.trash is not None
        f["lid_pos"], f["lid_detected"] = LID.copy(), False
        f["target_bin_pos"], f["target_bin_detected"] = TGT.copy(), False
        f["trash_bin_pos"], f["trash_bin_detected"] = TBIN.copy(), False
        for i, arm in enumerate(obs.arms):
            f[f"arm{i}_pos"] = np.asarray(arm.eef_pos, dtype=float)
            f[f"arm{i}_quat"] = np.asarray(arm.eef_quat, dtype=float)
            f[f"arm{i}_grip"] = float(np.asarray(arm.gripper_qpos)[0])
        f["eef_pos"] = obs.eef_pos
        return f


class Controller:
    phase = "start"

    def reset(self):
        self.ph = ["lid_above", "t_look"]
        self.t = [0, 0]
        self.yaw = [None, None]
        self.ready = self.grasped1 = False
        self.G = self.hold = self.gpt = self.start1 = self.tr = None
        self.yg1 = 0.0
        self.idle = 0
        self.phase = "start"

    def _go(self, i, ph):
        self.ph[i], self.t[i] = ph, 0

    def _arm0(self, f, p, q):
        ph, t, T, tol = self.ph[0], self.t[0], P["travel_z"], P["reach_tol"]
        no, nc, g = int(P["open_steps"]), int(P["close_steps"]), -1.0
        lx = P["lid_place_x"]
        if ph == "lid_above":
            self.yaw[0] = grip_yaw(0.0, self.yaw[0])
            tgt = np.array([LID[0], LID[1], T])
            if (_at(p, tgt, tol) and t > no) or t > 150:
                self._go(0, "lid_down")
        elif ph in ("lid_down", "lid_close"):
            tgt = np.array([LID[0], LID[1], LID[2] + P["lid_grasp_dz"]])
            if ph == "lid_down":
                if _at(p, tgt, 0.006) or t > 60:
                    self._go(0, "lid_close")
            else:
                g = 1.0
                if t >= nc:
                    self._go(0, "lid_lift")
        elif ph == "lid_lift":
            g, tgt = 1.0, np.array([LID[0], LID[1], T])
            if _at(p, tgt, tol) or t > 100:
                self._go(0, "lid_above" if q > P["grip_fail"] else "lid_move")
        elif ph == "lid_move":
            g, tgt = 1.0, np.array([lx, LID[1], T])
            if _at(p, tgt, tol) or t > 150:
                self._go(0, "lid_lower")
        elif ph == "lid_lower":
            g, tgt = 1.0, np.array([lx, LID[1], P["lid_release_z"]])
            if _at(p, tgt, tol) or t > 80:
                self._go(0, "lid_open")
        elif ph == "lid_open":
            tgt = np.array([lx, LID[1], P["lid_release_z"]])
            if t >= no:
                self._go(0, "h_look")
        elif ph == "h_look":
            tgt = np.array([lx, LID[1], T])
            if (t >= 8 and f["payload_detected"]) or t > 24:
                c, phi = np.asarray(f["payload_pos"]), float(f["payload_yaw"])
                d = np.array([math.cos(phi), math.sin(phi)])
                self.G = c[:2] + d * P["hammer_off0"]
                self.yaw[0] = grip_yaw(phi + math.pi / 2, self.yaw[0])
                self._go(0, "h_above")
        elif ph == "h_above":
            tgt = np.array([self.G[0], self.G[1], T])
            if (_at(p, tgt, tol) and t > no) or t > 150:
                self._go(0, "h_down")
        elif ph in ("h_down", "h_close"):
            tgt = np.array([self.G[0], self.G[1], P["hammer_grasp_z"]])
            if ph == "h_down":
                if _at(p, tgt, 0.006) or t > 60:
                    self._go(0, "h_close")
            else:
                g = 1.0
                if t >= nc:
                    self._go(0, "h_lift")
        elif ph == "h_lift":
            g, tgt = 1.0, np.array([self.G[0], self.G[1], T])
            if _at(p, tgt, tol) or t > 100:
                self._go(0, "h_look" if q > P["grip_fail"] else "h_carry")
        elif ph == "h_carry":
            g = 1.0
            self.yaw[0] = grip_yaw(0.0, self.yaw[0])
            tgt = np.array([0.0, P["hand_y0"], P["hand_z"]])
            if _at(p, tgt, tol * 0.8) or t > 150:
                self.ready = True
                self._go(0, "h_hold")
        elif ph == "h_hold":
            g, tgt = 1.0, np.array([0.0, P["hand_y0"], P["hand_z"]])
            if self.grasped1:
                self.hold = np.array(p, dtype=float)
                self._go(0, "h_release")
        elif ph == "h_release":
            tgt = self.hold
            if t >= no:
                self._go(0, "h_up")
        elif ph == "h_up":
            tgt = self.hold + np.array([0.0, 0.0, 0.10])
            if _at(p, tgt, tol) or t > 60:
                self._go(0, "h_back")
        else:
            if ph == "h_back" and t > 40:
                self._go(0, "idle")
            tgt = np.array([0.0, -0.35, P["hand_z"] + 0.10])
        return tgt, g

    def _arm1(self, f, p, q, p0):
        ph, t, T, tol = self.ph[1], self.t[1], P["travel_z"], P["reach_tol"]
        no, nc, g = int(P["open_steps"]), int(P["close_steps"]), -1.0
        s1 = P["hand_sep"] + P["hammer_off0"]
        dl = P["place_yaw"]
        pxy = TGT[:2] + s1 * np.array([-math.sin(dl), math.cos(dl)])
        if ph == "t_look":
            tgt = self.start1
            if (t >= 4 and f["trash_detected"]) or t > 16:
                self.tr = np.asarray(f["trash_pos"], dtype=float)
                self.yaw[1] = grip_yaw(float(f["trash_yaw"]), self.yaw[1], math.pi / 2)
                self._go(1, "t_above")
        elif ph == "t_above":
            tgt = np.array([self.tr[0], self.tr[1], T])
            if (_at(p, tgt, tol) and t > no) or t > 150:
                self._go(1, "t_down")
        elif ph in ("t_down", "t_close"):
            tgt = np.array([self.tr[0], self.tr[1], P["trash_grasp_z"]])
            if ph == "t_down":
                if _at(p, tgt, 0.006) or t > 60:
                    self._go(1, "t_close")
            else:
                g = 1.0
                if t >= nc:
                    self._go(1, "t_lift")
        elif ph == "t_lift":
            g, tgt = 1.0, np.array([self.tr[0], self.tr[1], T])
            if _at(p, tgt, tol) or t > 100:
                self._go(1, "t_look" if q > P["grip_fail"] else "t_move")
        elif ph == "t_move":
            g, tgt = 1.0, np.array([TBIN[0], TBIN[1], T])
            if _at(p, tgt, tol) or t > 150:
                self._go(1, "t_lower")
        elif ph in ("t_lower", "t_open"):
            tgt = np.array([TBIN[0], TBIN[1], P["trash_release_z"]])
            if ph == "t_lower":
                g = 1.0
                if _at(p, tgt, tol) or t > 60:
                    self._go(1, "t_open")
            elif t >= no:
                self._go(1, "w_wait")
        elif ph == "w_wait":
            self.yaw[1] = grip_yaw(0.0, self.yaw[1])
            tgt = np.array([0.0, 0.30, P["hand_z"] + 0.12])
            if self.ready and t > 5:
                self._go(1, "g_above")
        elif ph == "g_above":
            tgt = p0 + np.array([0.0, P["hand_sep"], 0.10])
            if (_at(p, tgt, tol) and t > no) or t > 150:
                self.gpt = p0 + np.array([0.0, P["hand_sep"], P["hand_dz1"]])
                self._go(1, "g_down")
        elif ph in ("g_down", "g_close"):
            tgt = self.gpt
            if ph == "g_down":
                if _at(p, tgt, 0.005) or t > 60:
                    self._go(1, "g_close")
            else:
                g = 1.0
                if t >= nc:
                    if q > P["grip_fail"]:
                        self._go(1, "g_above")
                    else:
                        self.grasped1 = True
                        self.yg1 = self.yaw[1]
                        self._go(1, "g_wait")
        elif ph == "g_wait":
            g, tgt = 1.0, self.gpt
            if self.ph[0] in ("h_back", "idle"):
                self._go(1, "g_lift")
        elif ph == "g_lift":
            g, tgt = 1.0, np.array([self.gpt[0], self.gpt[1], T + 0.03])
            if _at(p, tgt, tol) or t > 80:
                self._go(1, "g_move")
        elif ph == "g_move":
            g = 1.0
            self.yaw[1] = self.yg1 + dl
            tgt = np.array([pxy[0], pxy[1], T + 0.03])
            if _at(p, tgt, tol) or t > 150:
                self._go(1, "g_lower")
        elif ph in ("g_lower", "g_open"):
            tgt = np.array([pxy[0], pxy[1], P["place_z"]])
            if ph == "g_lower":
                g = 1.0
                if _at(p, tgt, tol) or t > 80:
                    self._go(1, "g_open")
            elif t >= no + 5:
                self._go(1, "g_up")
        else:
            tgt = np.array([pxy[0], pxy[1], T + 0.05])
            if ph == "g_up" and t > 30:
                self._go(1, "idle")
        return tgt, g

    def get_action(self, features):
        f = features
        pos = [np.asarray(f["arm0_pos"]), np.asarray(f["arm1_pos"])]
        quat = [f["arm0_quat"], f["arm1_quat"]]
        if self.yaw[0] is None:
            self.yaw = [gripper_yaw(quat[0]), gripper_yaw(quat[1])]
            self.start1 = pos[1].copy()
        self.t = [self.t[0] + 1, self.t[1] + 1]
        t0, g0 = self._arm0(f, pos[0], f["arm0_grip"])
        t1, g1 = self._arm1(f, pos[1], f["arm1_grip"], pos[0])
        act = []
        for i, (tgt, g) in enumerate(((t0, g0), (t1, g1))):
            dp = position_action(pos[i], tgt, P["pos_gain"])
            dr = orientation_action(quat[i], down_orientation(self.yaw[i]), P["rot_gain"])
            act += [float(x) for x in dp] + [float(x) for x in dr] + [g]
        self.idle = self.idle + 1 if (self.ph[0] == "idle" and self.ph[1] == "idle") else 0
        self.phase = "done" if self.idle > 30 else f"{self.ph[0]}/{self.ph[1]}"
        return act
