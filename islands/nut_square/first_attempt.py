"""First attempt, written from the system prompt alone (no parent program, no feedback).

Approach: the Vision segments the brown nut by HSV colour, back-projects it with depth,
keeps its top face and fits the ring centre and the handle direction (PCA long axis; the
narrow end is the handle, the ring centre is 4.35 cm in from the far edge and midway along
the side walls). The Controller grasps the ring wall opposite the handle with the fingers
closing along the handle axis (inner finger in the hole, so the nut's weight acts on the
strong axis of the grip), lifts, turns the hand so the ring's sides are parallel to the
square peg's, carries the ring centre over the fixed peg (corrected by an in-hand view of
the nut when that view is clean), lowers until the nut just engages the peg top, releases
so it drops around the peg, retreats and checks the result (retrying if it missed).
"""
import math

import numpy as np
import cv2

from evo_aor.vision import (backproject_mask, down_orientation, finger_axis, gripper_yaw,
                            orientation_action, wrap_angle, wrap_quarter)

STRATEGY = "grasp the ring wall opposite the handle, square the hand to the peg, carry the ring centre over the fixed square peg, engage and drop"

PARAMS = {
    "approach_height": (0.10, 0.05, 0.18),      # hover height of eef above the nut top
    "grasp_back_offset": (0.024, 0.010, 0.034), # gripper centre this far outside the far wall centre
    "grasp_tip_clear": (0.005, 0.002, 0.012),   # fingertips above the table when grasping
    "ring_offset": (0.033, 0.026, 0.040),       # far wall centre to ring centre
    "close_steps": (18, 12, 30),
    "grasp_qpos_max": (0.50, 0.47, 0.515),      # gripper_qpos[0] above this = closed on nothing
    "carry_z": (1.04, 1.00, 1.12),
    "pos_gain": (12.0, 5.0, 20.0),
    "fine_gain": (16.0, 8.0, 24.0),
    "max_speed": (0.9, 0.3, 1.0),
    "rot_gain": (0.8, 0.3, 1.5),
    "yaw_tol": (0.06, 0.02, 0.15),
    "descend_xy_tol": (0.005, 0.002, 0.010),
    "inhand_frames": (5, 0, 10),
    "inhand_weight": (0.5, 0.0, 1.0),
    "preinsert_clear": (0.015, 0.005, 0.04),    # nut bottom above the peg top before the final descent
    "insert_engage": (0.004, -0.008, 0.012),    # nut bottom below the peg top at release
    "release_tip_min": (0.0, -0.008, 0.015),    # fingertips at least this far above the peg top
    "align_tol": (0.0025, 0.001, 0.006),
    "release_steps": (12, 6, 25),
    "retreat_z": (1.08, 1.00, 1.15),
    "place_dx": (0.0, -0.012, 0.012),
    "place_dy": (0.0, -0.012, 0.012),
    "dir_cost_side": (0.6, 0.0, 2.0),           # placing with the handle along +-y
    "dir_cost_back": (3.0, 0.0, 5.0),           # placing with the handle along -x (gripper hides the nut)
    "max_attempts": (3, 1, 4),
    "hue_lo": (7, 3, 12),
    "hue_hi": (27, 22, 29),
    "sat_min": (70, 40, 140),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

PEG_POS = (0.23, 0.10, 0.85)
PEG_TOP = 0.95
TABLE_Z = 0.82
RING_HALF = 0.0435
TIP_OPEN = 0.009
TIP_CLOSED = 0.010
NUT_DEFAULT = (-0.1125, 0.1675, 0.83)

SHARED = {"want_vision": True}


def fa_dir(yaw):
    v = np.asarray(finger_axis(float(yaw)), dtype=float).ravel()[:2]
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        return np.array([1.0, 0.0])
    return v / n


def unit(a):
    return np.array([math.cos(a), math.sin(a)])


def clipnorm(v, vmax):
    n = float(np.linalg.norm(v))
    if n > vmax and n > 1e-12:
        v = v * (vmax / n)
    return v


def spread(vals):
    if len(vals) < 6:
        return None
    a, b = np.percentile(vals, [3.0, 97.0])
    return float(b - a)


def empty_nut():
    return {"nut_pos": np.array(NUT_DEFAULT, dtype=float), "nut_detected": False,
            "nut_valid": False, "nut_yaw": 0.0, "nut_top": 0.0,
            "nut_centroid": np.array(NUT_DEFAULT[:2], dtype=float), "nut_len": 0.0,
            "nut_width": 0.0, "nut_npts": 0, "hand_ok": False, "hand_along": 0.0,
            "hand_perp": 0.0, "hand_ux": 1.0, "hand_uy": 0.0}


def fit_nut(xy):
    """Ring centre (xy), handle direction angle, length and width from top-face xy points."""
    n = len(xy)
    if n < 25:
        return None
    m = xy.mean(axis=0)
    d = xy - m
    cov = (d.T @ d) / n
    w, v = np.linalg.eigh(cov)
    e = np.array(v[:, int(np.argmax(w))], dtype=float)
    pp = np.array([-e[1], e[0]])
    p = d @ e
    q = d @ pp
    lo, hi = np.percentile(p, [1.0, 99.0])
    s_hi = spread(q[p > hi - 0.025])
    s_lo = spread(q[p < lo + 0.025])
    if s_hi is not None and s_lo is not None and abs(s_hi - s_lo) > 0.012:
        flip = s_hi > s_lo
    else:
        flip = (hi + lo) < 0.0
    if flip:
        e = -e
        pp = -pp
        p = -p
        q = -q
        lo, hi = -hi, -lo
    qlo, qhi = np.percentile(q, [1.0, 99.0])
    q_c = 0.5 * (qlo + qhi)
    a_c = lo + RING_HALF
    side = np.abs(q - q_c) > 0.027
    if int(side.sum()) >= 15:
        slo, shi = np.percentile(p[side], [1.5, 98.5])
        if 0.068 < shi - slo < 0.095:
            a_c = 0.5 * (a_c + 0.5 * (slo + shi))
    centre = m + a_c * e + q_c * pp
    return centre, math.atan2(e[1], e[0]), float(hi - lo), float(qhi - qlo)


def hand_fit(xy, eef_xy, quat):
    """Ring centre relative to the gripper, along the finger axis (towards the handle) and across."""
    if len(xy) < 40:
        return None
    fa = fa_dir(gripper_yaw(quat))
    d = xy - np.asarray(eef_xy, dtype=float)[:2]
    a = d @ fa
    if float(np.median(a)) < 0.0:
        fa = -fa
        a = -a
    pp = np.array([-fa[1], fa[0]])
    b = d @ pp
    blo, bhi = np.percentile(b, [1.0, 99.0])
    width = float(bhi - blo)
    b_c = float(0.5 * (blo + bhi))
    side = np.abs(b - b_c) > 0.027
    if int(side.sum()) < 15:
        return None
    alo, ahi = np.percentile(a[side], [1.5, 98.5])
    along = float(0.5 * (alo + ahi))
    ok = (0.074 < width < 0.097 and 0.076 < float(ahi - alo) < 0.095
          and abs(along - P["ring_offset"]) < 0.014 and abs(b_c) < 0.015)
    return {"hand_ok": bool(ok), "hand_along": along, "hand_perp": b_c,
            "hand_ux": float(fa[0]), "hand_uy": float(fa[1])}


class Vision:
    _cam = None
    _cache = None

    def reset(self, camera):
        self._cam = camera
        self._cache = None
        SHARED["want_vision"] = True

    def __call__(self, obs):
        f = {
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": int(obs.step),
            "peg_pos": np.array(PEG_POS, dtype=float),
            "peg_detected": True,
        }
        fresh = bool(SHARED.get("want_vision", True)) or self._cache is None
        if fresh:
            try:
                nut = self._detect(obs, f["eef_pos"], f["eef_quat"])
            except Exception:
                nut = empty_nut()
            self._cache = nut
        f.update(self._cache)
        f["vision_fresh"] = fresh
        return f

    def _detect(self, obs, eef_pos, eef_quat):
        out = empty_nut()
        cam = self._cam if self._cam is not None else obs.camera
        rgb = np.ascontiguousarray(np.asarray(obs.rgb, dtype=np.uint8))
        depth = np.asarray(obs.depth, dtype=np.float32)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        lo = np.array([int(P["hue_lo"]), int(P["sat_min"]), 30], dtype=np.uint8)
        hi = np.array([int(P["hue_hi"]), 255, 255], dtype=np.uint8)
        mask = cv2.inRange(hsv, lo, hi) > 0
        if int(mask.sum()) < 15:
            return out
        pts = backproject_mask(cam, mask, depth)
        if pts is None:
            return out
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(pts) < 15:
            return out
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        keep = (x > -0.40) & (x < 0.45) & (y > -0.10) & (y < 0.50) & (z > 0.826) & (z < 1.25)
        on_peg = (np.abs(x - PEG_POS[0]) < 0.026) & (np.abs(y - PEG_POS[1]) < 0.026) & (z < 0.958)
        pts = pts[keep & ~on_peg]
        if len(pts) < 25:
            return out
        top = float(np.percentile(pts[:, 2], 90.0))
        tol = 0.006 if top < 0.87 else 0.012
        face = pts[(pts[:, 2] > top - tol) & (pts[:, 2] < top + 0.01)]
        if len(face) < 25:
            return out
        xy = face[:, :2]
        med = np.median(xy, axis=0)
        xy = xy[np.linalg.norm(xy - med, axis=1) < 0.11]
        if len(xy) < 25:
            return out
        cen = xy.mean(axis=0)
        out["nut_detected"] = True
        out["nut_top"] = top
        out["nut_npts"] = int(len(xy))
        out["nut_centroid"] = np.array(cen, dtype=float)
        out["nut_pos"] = np.array([cen[0], cen[1], top - 0.01], dtype=float)
        fit = fit_nut(xy)
        if fit is not None:
            c, yaw, length, width = fit
            out["nut_pos"] = np.array([c[0], c[1], top - 0.01], dtype=float)
            out["nut_yaw"] = float(yaw)
            out["nut_len"] = length
            out["nut_width"] = width
            out["nut_valid"] = bool(0.10 < length < 0.17 and 0.072 < width < 0.10 and len(xy) >= 60)
        if top > 0.90:
            h = hand_fit(xy, eef_pos[:2], eef_quat)
            if h is not None:
                out.update(h)
        return out


class Controller:
    phase = "plan"
    _grip = -1.0

    def reset(self):
        self.phase = "plan"
        self._t = 0
        self._ok = 0
        self._grip = -1.0
        self._samples = []
        self._hand = []
        self._attempts = 0
        self._hold = None
        self._hold_yaw = None
        self._gxy = np.array(NUT_DEFAULT[:2], dtype=float)
        self._g = 0.0
        self._table = TABLE_Z
        self._zg = TABLE_Z + 0.014
        self._zh = TABLE_Z + 0.12
        self._psi_plan = 0.0
        self._gm = 0.0
        self._psi = 0.0
        self._yaw_place = 0.0
        self._below = 0.0145
        self._along = P["ring_offset"]
        self._perp = 0.0
        self._lift_xy = np.array(NUT_DEFAULT[:2], dtype=float)
        self._miss = 0
        self._unseen = 0
        SHARED["want_vision"] = True

    def _go(self, phase, pos=None, yaw=None):
        self.phase = phase
        self._t = 0
        self._ok = 0
        if pos is not None:
            self._hold = np.array(pos, dtype=float)
        if yaw is not None:
            self._hold_yaw = float(yaw)
        SHARED["want_vision"] = phase in ("plan", "inhand", "verify")

    def get_action(self, features):
        try:
            return self._policy(features)
        except Exception:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self._grip)]

    def _act(self, pos, quat, tgt, yaw, gain, vmax, grip, vz=None):
        tgt = np.asarray(tgt, dtype=float)
        e = tgt - pos
        dxy = clipnorm(gain * e[:2], vmax)
        vz = vmax if vz is None else vz
        dz = float(np.clip(gain * e[2], -vz, vz))
        r = np.asarray(orientation_action(quat, down_orientation(float(yaw)), P["rot_gain"], 1.0),
                       dtype=float).ravel()[:3]
        self._grip = float(grip)
        return [float(dxy[0]), float(dxy[1]), dz, float(r[0]), float(r[1]), float(r[2]), float(grip)]

    def _make_plan(self, gyaw):
        cs = np.array([s[0] for s in self._samples])
        c = np.median(cs, axis=0)
        uv = np.sum(np.array([unit(s[1]) for s in self._samples]), axis=0)
        psi = math.atan2(uv[1], uv[0])
        top = float(np.median([s[2] for s in self._samples]))
        self._samples = []
        self._table = float(np.clip(top - 0.02, 0.805, 0.835))
        u = unit(psi)
        self._psi_plan = psi
        self._gxy = c - (P["ring_offset"] + P["grasp_back_offset"]) * u
        fa0 = fa_dir(0.0)
        g0 = psi - math.atan2(fa0[1], fa0[0])
        dlt = float(wrap_angle(g0 - gyaw))
        if dlt > math.pi / 2:
            dlt -= math.pi
        elif dlt < -math.pi / 2:
            dlt += math.pi
        self._g = gyaw + dlt
        self._zg = self._table + P["grasp_tip_clear"] + TIP_OPEN
        self._zh = self._table + 0.02 + P["approach_height"]

    def _grasped(self, pos, gyaw):
        self._gm = gyaw
        fa = fa_dir(gyaw)
        if float(fa @ unit(self._psi_plan)) < 0.0:
            fa = -fa
        self._psi = math.atan2(fa[1], fa[0])
        self._below = float(np.clip(pos[2] - self._table, 0.008, 0.03))
        self._lift_xy = np.array(pos[:2], dtype=float)
        self._along = P["ring_offset"]
        self._perp = 0.0
        self._hand = []
        base = -float(wrap_quarter(self._psi))
        best = None
        for k in (-2, -1, 0, 1, 2):
            d = base + k * math.pi / 2
            if abs(d) > 0.75 * math.pi + 1e-6:
                continue
            ux = math.cos(self._psi + d)
            if ux > 0.7:
                c = 0.0
            elif ux < -0.7:
                c = P["dir_cost_back"]
            else:
                c = P["dir_cost_side"]
            cost = abs(d) + c
            if best is None or cost < best[0]:
                best = (cost, d)
        self._yaw_place = self._gm + best[1]

    def _u_now(self, gyaw):
        return unit(self._psi + float(wrap_angle(gyaw - self._gm)))

    def _place_xy(self, gyaw, peg):
        u = self._u_now(gyaw)
        pp = np.array([-u[1], u[0]])
        return peg - self._along * u - self._perp * pp

    def _release_z(self):
        z_pre = PEG_TOP + P["preinsert_clear"] + self._below
        z1 = PEG_TOP - P["insert_engage"] + self._below
        z2 = PEG_TOP + P["release_tip_min"] + TIP_CLOSED
        return min(max(z1, z2), z_pre - 0.003)

    def _policy(self, f):
        pos = np.asarray(f["eef_pos"], dtype=float).ravel()[:3]
        quat = np.asarray(f["eef_quat"], dtype=float).ravel()[:4]
        gyaw = float(gripper_yaw(quat))
        q0 = float(np.asarray(f["gripper_qpos"], dtype=float).ravel()[0])
        step = int(f.get("step", 0))
        fresh = bool(f.get("vision_fresh", True))
        self._t += 1
        if self._hold is None:
            self._hold = pos.copy()
        if self._hold_yaw is None:
            self._hold_yaw = gyaw
        ph = self.phase
        peg = np.array(PEG_POS[:2], dtype=float) + np.array([P["place_dx"], P["place_dy"]])
        carry = P["carry_z"]

        if ph == "plan":
            a = self._act(pos, quat, self._hold, self._hold_yaw, P["pos_gain"], 0.5, -1.0)
            if (fresh and f.get("nut_detected") and f.get("nut_valid")
                    and float(f.get("nut_top", 1.0)) < 0.87):
                self._samples.append((np.asarray(f["nut_pos"], dtype=float)[:2].copy(),
                                      float(f["nut_yaw"]), float(f["nut_top"])))
            if len(self._samples) >= 3:
                self._make_plan(gyaw)
                self._go("hover")
            elif self._t > 40:
                self._go("idle", pos, gyaw)
            return a

        if ph == "hover":
            tgt = np.array([self._gxy[0], self._gxy[1], self._zh])
            a = self._act(pos, quat, tgt, self._g, P["pos_gain"], P["max_speed"], -1.0)
            exy = float(np.linalg.norm(pos[:2] - self._gxy))
            ez = abs(pos[2] - self._zh)
            ey = abs(float(wrap_angle(gyaw - self._g)))
            if exy < P["descend_xy_tol"] and ez < 0.015 and ey < P["yaw_tol"]:
                self._ok += 1
            else:
                self._ok = 0
            if self._ok >= 2 or self._t > 90:
                self._go("descend")
            return a

        if ph == "descend":
            tgt = np.array([self._gxy[0], self._gxy[1], self._zg])
            a = self._act(pos, quat, tgt, self._g, P["fine_gain"], 0.5, -1.0)
            if abs(pos[2] - self._zg) < 0.004:
                self._ok += 1
            if self._ok >= 2 or self._t > 50:
                if pos[2] > self._zg + 0.010:
                    self._go("abort", pos, gyaw)
                else:
                    self._go("close")
            return a

        if ph == "close":
            tgt = np.array([self._gxy[0], self._gxy[1], self._zg])
            a = self._act(pos, quat, tgt, self._g, P["fine_gain"], 0.3, 1.0)
            if self._t >= int(P["close_steps"]):
                if q0 > P["grasp_qpos_max"]:
                    self._go("abort", pos, gyaw)
                else:
                    self._grasped(pos, gyaw)
                    self._go("lift")
            return a

        if ph == "lift":
            tgt = np.array([self._lift_xy[0], self._lift_xy[1], carry])
            yaw_t = self._gm if pos[2] < self._zg + 0.04 else self._yaw_place
            a = self._act(pos, quat, tgt, yaw_t, P["pos_gain"], 0.6, 1.0)
            if pos[2] > carry - 0.02 or self._t > 80:
                if q0 > P["grasp_qpos_max"]:
                    self._go("abort", pos, gyaw)
                else:
                    self._go("transport")
            return a

        if ph == "transport":
            xy = self._place_xy(gyaw, peg)
            tgt = np.array([xy[0], xy[1], carry])
            a = self._act(pos, quat, tgt, self._yaw_place, P["pos_gain"], P["max_speed"], 1.0)
            if q0 > P["grasp_qpos_max"] + 0.005:
                self._miss += 1
            else:
                self._miss = 0
            if self._miss >= 3:
                self._miss = 0
                self._go("abort", pos, gyaw)
                return a
            exy = float(np.linalg.norm(pos[:2] - xy))
            ey = abs(float(wrap_angle(gyaw - self._yaw_place)))
            if exy < 0.01 and abs(pos[2] - carry) < 0.02 and ey < 0.05:
                self._ok += 1
            else:
                self._ok = 0
            if self._ok >= 2 or self._t > 150:
                self._hand = []
                self._go("inhand")
            return a

        if ph == "inhand":
            xy = self._place_xy(gyaw, peg)
            tgt = np.array([xy[0], xy[1], carry])
            a = self._act(pos, quat, tgt, self._yaw_place, P["fine_gain"], 0.3, 1.0)
            if self._t >= 4 and fresh and f.get("hand_ok"):
                hu = np.array([float(f["hand_ux"]), float(f["hand_uy"])])
                if float(hu @ self._u_now(gyaw)) > 0.95:
                    self._hand.append((float(f["hand_along"]), float(f["hand_perp"])))
            if self._t >= 4 + int(P["inhand_frames"]):
                if len(self._hand) >= 2:
                    w = P["inhand_weight"]
                    ma = float(np.median([h[0] for h in self._hand]))
                    mp = float(np.median([h[1] for h in self._hand]))
                    self._along = (1.0 - w) * P["ring_offset"] + w * ma
                    self._perp = w * mp
                self._go("align")
            return a

        if ph == "align":
            z_pre = PEG_TOP + P["preinsert_clear"] + self._below
            xy = self._place_xy(gyaw, peg)
            tgt = np.array([xy[0], xy[1], z_pre])
            a = self._act(pos, quat, tgt, self._yaw_place, P["fine_gain"], 0.4, 1.0)
            exy = float(np.linalg.norm(pos[:2] - xy))
            ey = abs(float(wrap_angle(gyaw - self._yaw_place)))
            if exy < P["align_tol"] and abs(pos[2] - z_pre) < 0.004 and ey < 0.03:
                self._ok += 1
            else:
                self._ok = 0
            if self._ok >= 3 or self._t > 60:
                self._go("insert")
            return a

        if ph == "insert":
            z_rel = self._release_z()
            xy = self._place_xy(gyaw, peg)
            tgt = np.array([xy[0], xy[1], z_rel])
            a = self._act(pos, quat, tgt, self._yaw_place, P["fine_gain"], 0.3, 1.0, vz=0.25)
            if abs(pos[2] - z_rel) < 0.003:
                self._ok += 1
            if self._ok >= 2 or self._t > 35:
                self._go("release", pos, gyaw)
            return a

        if ph == "release":
            a = self._act(pos, quat, self._hold, self._yaw_place, P["fine_gain"], 0.2, -1.0)
            if self._t >= int(P["release_steps"]):
                self._go("retreat", pos, gyaw)
            return a

        if ph == "retreat":
            tgt = np.array([self._hold[0], self._hold[1], P["retreat_z"]])
            a = self._act(pos, quat, tgt, self._hold_yaw, P["pos_gain"], 0.5, -1.0)
            if pos[2] > P["retreat_z"] - 0.01 or self._t > 60:
                self._unseen = 0
                self._go("verify", tgt, gyaw)
            return a

        if ph == "verify":
            a = self._act(pos, quat, self._hold, self._hold_yaw, P["pos_gain"], 0.3, -1.0)
            if fresh and self._t >= 5:
                if f.get("nut_detected"):
                    top = float(f.get("nut_top", 1.0))
                    if top < 0.87:
                        c = np.asarray(f["nut_pos"] if f.get("nut_valid") else f["nut_centroid"],
                                       dtype=float)
                        dist = float(np.linalg.norm(c[:2] - np.array(PEG_POS[:2])))
                        if dist < 0.04:
                            self._go("idle", self._hold, self._hold_yaw)
                        elif self._attempts + 1 < int(P["max_attempts"]) and step < 210:
                            self._attempts += 1
                            self._samples = []
                            self._go("plan", pos, gyaw)
                        else:
                            self._go("idle", self._hold, self._hold_yaw)
                    else:
                        self._go("idle", self._hold, self._hold_yaw)
                else:
                    self._unseen += 1
                    if self._unseen > 10:
                        self._go("idle", self._hold, self._hold_yaw)
            return a

        if ph == "abort":
            if self._t <= 8:
                return self._act(pos, quat, self._hold, self._hold_yaw, P["fine_gain"], 0.3, -1.0)
            zc = max(self._table + 0.02 + P["approach_height"] + 0.06, float(self._hold[2]))
            tgt = np.array([self._hold[0], self._hold[1], zc])
            a = self._act(pos, quat, tgt, self._hold_yaw, P["pos_gain"], 0.6, -1.0)
            if abs(pos[2] - zc) < 0.015 or self._t > 70:
                self._attempts += 1
                if self._attempts < int(P["max_attempts"]) and step < 210:
                    self._samples = []
                    self._go("plan", pos, gyaw)
                else:
                    self._go("idle", pos, gyaw)
            return a

        # idle (and any unknown phase): hold still with the gripper open
        return self._act(pos, quat, self._hold, self._hold_yaw, P["pos_gain"], 0.3, -1.0)
