"""First attempt, written from the system prompt alone (no parent program, no episode feedback).
Arm 1 turns its plate 90 degrees about world y so that the hole's axis becomes vertical, then
carries the hole to a meeting point between the two bases; arm 0 keeps its peg hanging straight
down, stages it beside the meeting point, brings it above the hole and lowers it through (with a
small spiral search if it gets blocked). The hole is located by vision in the first frames (the
enclosed gap of the red plate blob, ray-cast onto the plate's front-face plane, corrected for the
2 cm thickness seen at 45 degrees) and then tracked through arm 1's hand pose; the peg is tracked
through arm 0's hand pose (centre 13 cm below the hand, fixed in the hand frame).
"""
import math
import numpy as np
import cv2
from evo_aor.vision import (hsv_mask, orientation_action, position_action, quat_to_matrix,
                            rotation_vector)

STRATEGY = "rotate the plate so the hole faces up, meet mid-way, lower the hanging peg through it"

PARAMS = {
    "pos_gain": (12.0, 4.0, 25.0),       # translation action per metre of error
    "rot_gain": (0.8, 0.2, 1.5),         # orientation_action gain
    "rot_limit": (0.6, 0.2, 1.0),        # clip of each rotation number
    "tilt_deg": (90.0, 80.0, 100.0),     # how far arm 1 turns its plate about world y
    "tilt_sign": (-1.0, -1.0, 1.0),      # <0: plate swings to +x (camera side), >=0: to -x
    "meet_x": (0.05, -0.10, 0.15),       # where the hole is carried to (world)
    "meet_y": (0.0, -0.10, 0.12),
    "meet_z": (0.98, 0.90, 1.10),
    "stage_dy": (0.25, 0.20, 0.35),      # peg waits this far on -y of the meeting point
    "pre_h": (0.06, 0.03, 0.12),         # peg tip height above the hole centre before descent
    "align_tol": (0.006, 0.002, 0.015),  # x-y alignment needed before descent
    "move_tol": (0.015, 0.005, 0.04),    # arrival tolerance of the carry / staging moves
    "rot_tol_deg": (4.0, 1.0, 10.0),     # plate orientation error accepted after the turn
    "insert_speed": (0.005, 0.002, 0.012),  # metres per step of the descent target
    "insert_depth": (0.0, -0.06, 0.06),  # final peg centre height relative to the hole centre
    "search_radius": (0.015, 0.0, 0.025),   # max spiral offset when blocked
    "hole_dy_bias": (0.0, -0.02, 0.02),  # corrections added to the vision estimate (world)
    "hole_dz_bias": (0.0, -0.02, 0.02),
    "red_min_s": (90.0, 50.0, 160.0),    # HSV thresholds of the plate's red
    "red_min_v": (25.0, 10.0, 70.0),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

PEG_HALF = 0.13                     # peg centre below the hand, and half its length
PLATE_T = 0.02                      # plate thickness
DEFAULT_OFF = np.array([0.0, 0.01, -0.175])   # hole centre minus arm-1 hand at the start (world)
N_SENSE = 3                         # frames used to locate the hole
EXPECT_RC = (130.0, 180.0)          # expected image (row, col) of the hole
EXPECT_TOL = 30.0


class Vision:
    def reset(self, camera):
        self.cam = camera
        self.n = 0
        self.samples = []
        self.peg_local = None
        self.default_local = None

    def _detect_hole(self, obs, h1):
        rgb, depth = obs.rgb, obs.depth
        s, v = int(P["red_min_s"]), int(P["red_min_v"])
        m = hsv_mask(rgb, (0, s, v), (12, 255, 255)) | hsv_mask(rgb, (160, s, v), (179, 255, 255))
        rows, cols = np.nonzero(m)
        if len(rows) < 50:
            return None
        z = depth[rows, cols]
        ok = (z > 0) & (z < 3.0)
        rows, cols, z = rows[ok], cols[ok], z[ok]
        if len(rows) < 50:
            return None
        pts = np.asarray(self.cam.backproject(rows, cols, z), float)
        d = pts - h1
        box = ((np.abs(d[:, 0]) < 0.15) & (np.abs(d[:, 1]) < 0.26)
               & (d[:, 2] > -0.45) & (d[:, 2] < 0.03))
        if box.sum() < 50:
            return None
        plate = np.zeros(m.shape, np.uint8)
        plate[rows[box], cols[box]] = 1
        plate = cv2.morphologyEx(plate, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(plate, connectivity=8)
        if n < 2:
            return None
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        blob = (lab == big).astype(np.uint8)
        cnts, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        filled = np.zeros_like(blob)
        cv2.drawContours(filled, cnts, -1, 1, -1)
        holes = ((filled > 0) & (blob == 0)).astype(np.uint8)
        n2, _, st2, c2 = cv2.connectedComponentsWithStats(holes, connectivity=4)
        best = None
        for i in range(1, n2):
            area = int(st2[i, cv2.CC_STAT_AREA])
            cc, rr = float(c2[i][0]), float(c2[i][1])
            if area < 30 or math.hypot(rr - EXPECT_RC[0], cc - EXPECT_RC[1]) > EXPECT_TOL:
                continue
            if best is None or area > best[0]:
                best = (area, rr, cc)
        if best is None:
            return None
        fp = pts[box]
        fp = fp[fp[:, 2] < h1[2] - 0.05]
        if len(fp) < 30:
            return None
        face_x = float(np.median(fp[:, 0]))
        ray = np.asarray(self.cam.backproject(np.array([best[1], best[1]]),
                                              np.array([best[2], best[2]]),
                                              np.array([1.0, 2.0])), float)
        dr = ray[1] - ray[0]
        if dr[0] > -1e-6:
            return None
        hit = ray[0] + dr * ((face_x - ray[0][0]) / dr[0])
        through = dr * (PLATE_T / -dr[0])       # front face to back face along the ray
        c = np.array([face_x - PLATE_T / 2.0,
                      hit[1] + 0.5 * through[1] + P["hole_dy_bias"],
                      hit[2] + 0.5 * through[2] + P["hole_dz_bias"]])
        off = c - h1
        if abs(off[0]) > 0.08 or abs(off[1]) > 0.08 or not (-0.25 < off[2] < -0.10):
            return None
        return c

    def __call__(self, obs):
        a0, a1 = obs.arms[0], obs.arms[1]
        h0 = np.asarray(a0.eef_pos, float)
        h1 = np.asarray(a1.eef_pos, float)
        q0 = np.asarray(a0.eef_quat, float)
        q1 = np.asarray(a1.eef_quat, float)
        R0, R1 = quat_to_matrix(q0), quat_to_matrix(q1)
        if self.peg_local is None:
            self.peg_local = R0.T @ np.array([0.0, 0.0, -PEG_HALF])
            self.default_local = R1.T @ DEFAULT_OFF
        seen = len(self.samples) > 0
        if self.n < N_SENSE:
            self.n += 1
            try:
                c = self._detect_hole(obs, h1)
            except Exception:
                c = None
            if c is not None:
                self.samples.append(R1.T @ (c - h1))
                seen = True
        local = np.mean(self.samples, axis=0) if self.samples else self.default_local
        return {
            "peg_pos": h0 + R0 @ self.peg_local, "peg_detected": True,
            "hole_pos": h1 + R1 @ local, "hole_detected": True, "hole_seen": seen,
            "hand0_pos": h0, "hand1_pos": h1, "hand0_quat": q0, "hand1_quat": q1,
            "ready": self.n >= N_SENSE,
        }


class Controller:
    phase = "sense"

    def reset(self):
        self.phase = "sense"
        self.pt = 0
        self.ok = 0
        self.R0 = None
        self.R1t = None
        self.h1_0 = None
        self.zoff = 0.0
        self.stuck = 0
        self.search = np.zeros(3)

    def _go(self, name):
        self.phase = name
        self.pt = 0
        self.ok = 0

    def _count(self, cond, need=3):
        self.ok = self.ok + 1 if cond else 0
        return self.ok >= need

    def get_action(self, f):
        self.pt += 1
        h1, q0, q1 = f["hand1_pos"], f["hand0_quat"], f["hand1_quat"]
        peg, hole = f["peg_pos"], f["hole_pos"]
        if self.R0 is None:
            self.R0 = quat_to_matrix(q0)
            ang = math.radians(P["tilt_deg"]) * (1.0 if P["tilt_sign"] >= 0 else -1.0)
            c, s = math.cos(ang), math.sin(ang)
            Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
            self.R1t = Ry @ quat_to_matrix(q1)
            self.h1_0 = np.array(h1, float)
        g = P["pos_gain"]
        M = np.array([P["meet_x"], P["meet_y"], P["meet_z"]])
        above = PEG_HALF + P["pre_h"]
        stage = M + np.array([0.0, -P["stage_dy"], above])
        rot0 = orientation_action(q0, self.R0, P["rot_gain"], P["rot_limit"])
        rot1 = orientation_action(q1, self.R1t, P["rot_gain"], P["rot_limit"])
        a0 = np.zeros(3)
        a1 = np.zeros(3)

        if self.phase == "sense":
            rot0 = np.zeros(3)
            rot1 = np.zeros(3)
            if f["ready"]:
                self._go("rotate")
        elif self.phase == "rotate":
            a1 = position_action(h1, self.h1_0, g)
            a0 = position_action(peg, stage, g)
            err = float(np.linalg.norm(rotation_vector(self.R1t @ quat_to_matrix(q1).T)))
            if self._count(err < math.radians(P["rot_tol_deg"])) or self.pt > 100:
                self._go("carry")
        elif self.phase == "carry":
            a1 = position_action(hole, M, g)
            a0 = position_action(peg, stage, g)
            done = (np.linalg.norm(hole - M) < P["move_tol"]
                    and np.linalg.norm(peg - stage) < P["move_tol"])
            if self._count(done) or self.pt > 120:
                self._go("approach")
        elif self.phase == "approach":
            a1 = position_action(hole, M, g)
            tgt = hole + np.array([0.0, 0.0, above])
            a0 = position_action(peg, tgt, g)
            e = tgt - peg
            aligned = np.linalg.norm(e[:2]) < P["align_tol"] and abs(e[2]) < 0.01
            if self._count(aligned) or self.pt > 100:
                self._go("insert")
                self.zoff = above
        elif self.phase in ("insert", "hold"):
            a1 = position_action(hole, M, g)
            if self.phase == "insert":
                self.zoff = max(P["insert_depth"], self.zoff - P["insert_speed"])
            tgt = hole + np.array([0.0, 0.0, self.zoff])
            lag = (peg[2] - hole[2]) - self.zoff
            tip_near_plate = (peg[2] - hole[2]) - PEG_HALF < 0.02
            if lag > 0.02 and tip_near_plate:
                self.stuck += 1
                if self.stuck > 8:
                    k = self.stuck - 8
                    r = min(P["search_radius"], 0.0008 * k)
                    self.search = np.array([r * math.cos(0.4 * k), r * math.sin(0.4 * k), 0.0])
            else:
                self.stuck = max(0, self.stuck - 1)
            tgt = tgt + self.search
            a0 = position_action(peg, tgt, g)
            if self.phase == "insert" and self.zoff <= P["insert_depth"] + 1e-9 and lag < 0.01:
                self._go("hold")
        act = np.concatenate([np.clip(a0, -1, 1), np.clip(rot0, -1, 1),
                              np.clip(a1, -1, 1), np.clip(rot1, -1, 1)])
        return [float(x) for x in np.nan_to_num(act)]
