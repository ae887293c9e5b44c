"""First attempt, written from the system prompt alone (no parent program, no feedback).

Approach: at step 0 (and again whenever the open gripper is held high) back-project the
agentview depth and take the largest blob of grey points standing above the table (pegs masked
out) as the nut. Rasterise its top face on a 2 mm world x-y grid: the enclosed hole's centroid is
the ring centre, and the points outside the ring give the handle direction (nut yaw); PCA is the
fallback. Grasp the handle top-down with the fingers closing across it, lift, carry so that the
ring centre (inferred from the gripper's own yaw and the measured grasp distance) sits over the
round peg, lower slowly (small spiral retries if it jams), release low, retreat and verify by vision.
"""
import math
from collections import deque

import numpy as np
import cv2
from evo_aor.vision import (down_orientation, finger_axis, gripper_yaw, largest_component,
                            orientation_action, position_action, quat_to_matrix,
                            rotation_vector, top_face, wrap_angle)

STRATEGY = "vision hole-centre + handle-yaw nut pose, top-down handle grasp, carry ring over round peg, lower and release low"

PARAMS = {
    "grasp_r": (0.070, 0.060, 0.078),       # grasp point distance from ring centre along the handle
    "grasp_depth": (0.008, 0.0, 0.011),     # eef below nut top when grasping
    "hover_h": (0.08, 0.05, 0.15),          # hover height above the grasp height
    "lift_z": (1.05, 1.0, 1.12),            # carry height of the eef
    "release_z": (0.875, 0.85, 0.93),       # eef height at which the nut is released
    "pos_gain": (15.0, 6.0, 25.0),
    "rot_gain": (1.0, 0.4, 2.0),
    "descend_limit": (0.5, 0.2, 1.0),
    "lower_limit": (0.45, 0.2, 1.0),
    "close_steps": (16, 10, 25),
    "open_steps": (12, 6, 20),
    "align_tol": (0.004, 0.002, 0.010),
    "place_tol": (0.003, 0.0015, 0.008),
    "yaw_tol": (0.05, 0.02, 0.15),
    "spiral_r": (0.006, 0.003, 0.012),
    "grey_sat": (70, 30, 120),
    "verify_count": (60, 20, 200),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

PEG_XY = np.array([0.23, -0.10])
SQUARE_XY = np.array([0.23, 0.10])
TABLE_Z = 0.82
RETREAT = np.array([0.0, -0.10, 1.05])


def hole_centre(xy, cell=0.002):
    """Centroid of the enclosed hole of the ring's top-face points (x-y), or None."""
    lo = xy.min(0) - 0.02
    ij = np.floor((xy - lo) / cell).astype(int)
    n = ij.max(0) + 12
    img = np.zeros((int(n[0]), int(n[1])), np.uint8)
    img[ij[:, 0], ij[:, 1]] = 1
    img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    ff = img.copy()
    cv2.floodFill(ff, np.zeros((img.shape[0] + 2, img.shape[1] + 2), np.uint8), (0, 0), 2)
    hole = (ff == 0).astype(np.uint8)
    num, lab, stats, cents = cv2.connectedComponentsWithStats(hole, connectivity=4)
    best = None
    for k in range(1, num):
        a = stats[k, cv2.CC_STAT_AREA]
        if 200 <= a <= 1300 and (best is None or a > stats[best, cv2.CC_STAT_AREA]):
            best = k
    if best is None:
        return None
    cj, ci = cents[best]
    return lo + (np.array([ci, cj]) + 0.5) * cell


def pca_centre(xy):
    """Fallback ring centre: the long axis end with the wider cross-section is the ring."""
    c = xy.mean(0)
    U = xy - c
    w, V = np.linalg.eigh(U.T @ U)
    ax = V[:, 1]
    pp = np.array([-ax[1], ax[0]])
    s, t = U @ ax, U @ pp

    def spread(m):
        return np.percentile(t[m], 90) - np.percentile(t[m], 10) if m.sum() > 3 else 1.0

    if spread(s > s.max() - 0.02) > spread(s < s.min() + 0.02):
        ax, s = -ax, -s
    return c + ax * (np.percentile(s, 1) + 0.0535) + pp * np.median(t)


class Vision:
    def reset(self, camera):
        self.camera = camera
        self.nut = None
        self.seq = 0
        self.placed = False
        self.grid = None

    def _points(self, obs, cam):
        depth = np.asarray(obs.depth, dtype=np.float64)
        h, w = depth.shape
        if self.grid is None or self.grid[0].size != h * w:
            r, c = np.mgrid[0:h, 0:w]
            self.grid = (r.ravel(), c.ravel())
        rows, cols = self.grid
        d = depth.ravel()
        ok = np.isfinite(d) & (d > 0) & (d < 3.0)
        pts = np.full((h * w, 3), -10.0)
        pts[ok] = np.asarray(cam.backproject(rows[ok], cols[ok], d[ok]), dtype=np.float64)
        hsv = cv2.cvtColor(np.ascontiguousarray(obs.rgb), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        grey = (hsv[:, 1] < P["grey_sat"]) & (hsv[:, 2] > 30)
        return pts, ok & grey, h, w

    def _detect(self, pts, valid, h, w):
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        rp = np.hypot(x - PEG_XY[0], y - PEG_XY[1])
        sq = (np.abs(x - SQUARE_XY[0]) < 0.03) & (np.abs(y - SQUARE_XY[1]) < 0.03)
        band = (valid & (z > TABLE_Z + 0.006) & (z < 0.975) & (x > -0.40) & (x < 0.45)
                & (np.abs(y) < 0.45) & (rp > 0.026) & ~sq)
        ring = band & (z < 0.87) & (rp < 0.07)
        if ring.sum() > 0:
            ang = np.arctan2(y[ring] - PEG_XY[1], x[ring] - PEG_XY[0])
            sec = np.bincount((((ang + math.pi) / (2 * math.pi)) * 8).astype(int) % 8, minlength=8)
            self.placed = bool(ring.sum() >= P["verify_count"] and (sec >= 4).sum() >= 5)
        else:
            self.placed = False
        comp = largest_component(band.reshape(h, w), min_area=40)
        if comp is None:
            return None
        pc = pts[np.asarray(comp, dtype=bool).ravel()]
        top, face = top_face(pc, tolerance=0.005)
        if face is None or len(face) < 30:
            return None
        xy = face[:, :2]
        c = hole_centre(xy)
        if c is None or np.linalg.norm(c - xy.mean(0)) > 0.035:
            c = pca_centre(xy)
        rel = xy - c
        far = np.hypot(rel[:, 0], rel[:, 1]) > 0.062
        v = rel[far].mean(0) if far.sum() >= 5 else xy.mean(0) - c
        yaw = math.atan2(v[1], v[0])
        return np.array([c[0], c[1], top - 0.01]), yaw, float(top)

    def __call__(self, obs):
        eef = np.asarray(obs.eef_pos, dtype=float)
        gq = np.asarray(obs.gripper_qpos, dtype=float)
        ran = False
        if int(obs.step) < 2 or (eef[2] > 1.0 and gq[0] < 0.2):
            cam = self.camera if self.camera is not None else obs.camera
            pts, valid, h, w = self._points(obs, cam)
            res = self._detect(pts, valid, h, w)
            ran = True
            if res is not None:
                self.nut = res
                self.seq += 1
        nut = self.nut
        return {
            "nut_pos": nut[0] if nut else np.array([-0.11, -0.17, 0.83]),
            "nut_detected": nut is not None,
            "nut_yaw": nut[1] if nut else 0.0,
            "nut_top": nut[2] if nut else 0.84,
            "nut_seq": self.seq,
            "nut_placed": self.placed,
            "vision_fresh": ran,
            "peg_pos": np.array([PEG_XY[0], PEG_XY[1], 0.85]),
            "peg_detected": True,
            "eef_pos": eef,
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_q0": float(gq[0]),
        }


def perp(v):
    return np.array([-v[1], v[0]])


class Controller:
    phase = "reach"

    def reset(self):
        self.phase = "reach"
        self.t = 0
        self.seq_mark = 0
        self.plan = None
        self.gyaw = None
        self.r_along = P["grasp_r"]
        self.sgn = 1.0
        self.off = np.zeros(2)
        self.tries = 0
        self.retries = 0
        self.good = 0
        self.hold = None
        self.zhist = deque(maxlen=10)

    def _go(self, ph, eef=None):
        self.phase = ph
        self.t = 0
        self.good = 0
        self.zhist.clear()
        self.hold = None if eef is None else eef.copy()

    def _act(self, eef, q, target, grip, zlim=1.0):
        a = np.zeros(7)
        a[:3] = position_action(eef, np.asarray(target, dtype=float), P["pos_gain"], 1.0)
        a[2] = float(np.clip(a[2], -zlim, zlim))
        yaw = self.gyaw if self.gyaw is not None else gripper_yaw(q)
        a[3:6] = orientation_action(q, down_orientation(yaw), P["rot_gain"], 0.6)
        a[6] = grip
        return [float(v) for v in a]

    def _carry_xy(self, q):
        dg = self.sgn * perp(finger_axis(gripper_yaw(q)))
        return PEG_XY + self.r_along * dg + self.off

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"], dtype=float)
        q = np.asarray(f["eef_quat"], dtype=float)
        g = float(f["gripper_q0"])
        self.t += 1
        ph = self.phase

        if ph == "reach":
            if not f["nut_detected"] or f["nut_seq"] <= self.seq_mark:
                return self._act(eef, q, [eef[0], eef[1], 1.05], -1.0)
            c = np.asarray(f["nut_pos"], dtype=float)
            yaw = float(f["nut_yaw"])
            d = np.array([math.cos(yaw), math.sin(yaw)])
            fa0 = finger_axis(0.0)
            gy = wrap_angle(yaw + math.pi / 2 - math.atan2(fa0[1], fa0[0]))
            cur = gripper_yaw(q)
            if abs(wrap_angle(gy + math.pi - cur)) < abs(wrap_angle(gy - cur)):
                gy = wrap_angle(gy + math.pi)
            self.gyaw = gy
            gxy = c[:2] + P["grasp_r"] * d
            gz = float(f["nut_top"]) - P["grasp_depth"]
            self.plan = (gxy, gz, c.copy(), d)
            tgt = [gxy[0], gxy[1], gz + P["hover_h"]]
            act = self._act(eef, q, tgt, -1.0)
            rot_err = np.linalg.norm(rotation_vector(down_orientation(gy) @ quat_to_matrix(q).T))
            if ((np.linalg.norm(eef[:2] - gxy) < P["align_tol"] and rot_err < P["yaw_tol"]
                 and abs(eef[2] - tgt[2]) < 0.02) or self.t > 120):
                self._go("descend")
            return act

        if ph in ("descend", "close"):
            gxy, gz, c, d = self.plan
            if ph == "descend":
                act = self._act(eef, q, [gxy[0], gxy[1], gz], -1.0, P["descend_limit"])
                if abs(eef[2] - gz) < 0.004 or self.t > 50:
                    self._go("close")
                return act
            act = self._act(eef, q, [gxy[0], gxy[1], gz], 1.0)
            if self.t >= int(P["close_steps"]):
                if g > 0.495 or (g < 0.1 and self.t > int(P["close_steps"]) + 10):
                    self._go("miss", eef)
                elif g >= 0.1:
                    pd = perp(finger_axis(gripper_yaw(q)))
                    self.sgn = 1.0 if float(pd @ d) >= 0 else -1.0
                    self.r_along = float(np.clip((eef[:2] - c[:2]) @ (self.sgn * pd), 0.05, 0.09))
                    self.off = np.zeros(2)
                    self.tries = 0
                    self._go("lift", eef)
            return act

        if ph == "lift":
            act = self._act(eef, q, [self.hold[0], self.hold[1], P["lift_z"]], 1.0)
            if g > 0.505:
                self._go("miss", eef)
            elif eef[2] > P["lift_z"] - 0.01:
                self._go("carry")
            return act

        if ph == "carry":
            txy = self._carry_xy(q)
            act = self._act(eef, q, [txy[0], txy[1], P["lift_z"]], 1.0)
            if g > 0.505:
                self._go("miss", eef)
                return act
            self.good = self.good + 1 if np.linalg.norm(eef[:2] - txy) < P["place_tol"] else 0
            if self.good >= 3 or self.t > 120:
                self._go("lower")
            return act

        if ph == "lower":
            txy = self._carry_xy(q)
            act = self._act(eef, q, [txy[0], txy[1], P["release_z"]], 1.0, P["lower_limit"])
            self.zhist.append(eef[2])
            if eef[2] < P["release_z"] + 0.005 or self.t > 90:
                self._go("release", eef)
            elif (self.t > 15 and len(self.zhist) == 10 and self.zhist[0] - self.zhist[-1] < 0.002
                  and eef[2] > P["release_z"] + 0.02):
                if self.tries < 8:
                    self.tries += 1
                    ang = self.tries * math.pi / 2
                    rad = P["spiral_r"] * (1 + (self.tries - 1) // 4)
                    self.off = rad * np.array([math.cos(ang), math.sin(ang)])
                    self._go("unjam", eef)
                else:
                    self._go("release", eef)
            return act

        if ph == "unjam":
            act = self._act(eef, q, [self.hold[0], self.hold[1], 1.0], 1.0)
            if eef[2] > 0.99 or self.t > 40:
                self._go("carry")
            return act

        if ph == "release":
            act = self._act(eef, q, self.hold, -1.0)
            if self.t >= int(P["open_steps"]):
                self._go("retreat", eef)
            return act

        if ph == "retreat":
            tgt = [self.hold[0], self.hold[1], RETREAT[2]] if eef[2] < 0.95 else RETREAT
            act = self._act(eef, q, tgt, -1.0)
            if np.linalg.norm(eef - RETREAT) < 0.03 or self.t > 80:
                self._go("check")
            return act

        if ph == "check":
            act = self._act(eef, q, RETREAT, -1.0)
            if f["vision_fresh"]:
                self.good = self.good + 1 if f["nut_placed"] else 0
            if self.good >= 3 and self.t >= 8:
                self.phase = "done"
            elif (self.t > 30 and self.retries < 3 and f["vision_fresh"] and f["nut_detected"]
                  and not f["nut_placed"]
                  and np.linalg.norm(np.asarray(f["nut_pos"])[:2] - PEG_XY) > 0.05):
                self.retries += 1
                self.seq_mark = f["nut_seq"] - 1
                self._go("reach")
            return act

        if ph == "miss":
            if self.t == 1:
                self.seq_mark = f["nut_seq"]
            act = self._act(eef, q, [eef[0], eef[1], 1.05], -1.0)
            if eef[2] > 1.02 and self.t > 15:
                self.retries += 1
                self._go("reach")
            return act

        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
