"""First attempt, written from the system prompt alone (no parent program, no episode feedback).

Approach: arm 1 turns its hand 90 degrees about the vertical so the plate faces arm 0 and its
hole axis runs along y; arm 0 tilts its hand 90 degrees about x so the peg points along that
axis, moves the peg to a stand-off point on the axis, then pushes it along the axis through
the hole. The hole's centre and axis come from the first frames (red plate mask, a plane fit
of its depth points, the hole as the largest inner contour, its ray cut with the plate plane)
and are then carried in arm 1's hand frame. The peg comes from arm 0's hand pose (13 cm
along the hand's initial down direction). A stalled push backs off and retries with small
lateral search offsets.
"""
import math

import numpy as np
import cv2

from evo_aor.vision import (
    quat_to_matrix,
    orientation_action,
    position_action,
    largest_component,
    rotation_vector,
)

STRATEGY = "turn the plate to face arm 0, point the peg along the hole axis, align at a stand-off and push it through along the axis"

PARAMS = {
    "hole_turn": (1.5708, 1.2, 1.9),          # rad arm 1 turns about world z (hole axis x -> y)
    "hole_shift_y": (0.04, 0.0, 0.12),        # m arm 1's hand moves towards arm 0 (-y)
    "hole_shift_z": (0.0, -0.06, 0.06),       # m arm 1's hand moves up
    "peg_offset": (0.13, 0.11, 0.15),         # m from the hand to the peg centre (half its length)
    "plate_thick": (0.02, 0.01, 0.03),        # m plate thickness
    "wall_corr": (1.0, 0.0, 1.5),             # fraction of the visible-inner-wall correction of the hole pixel
    "hole_dx": (0.0, -0.03, 0.03),            # m correction to the seen hole centre (world)
    "hole_dy": (0.0, -0.03, 0.03),
    "hole_dz": (0.0, -0.03, 0.03),
    "standoff": (0.22, 0.17, 0.30),           # m peg centre before the hole centre when aligning
    "insert_depth": (0.0, -0.06, 0.08),       # m final peg centre past the hole centre
    "pos_gain": (10.0, 4.0, 20.0),            # action per metre, arm 0
    "pos_limit": (0.8, 0.3, 1.0),
    "insert_limit": (0.5, 0.2, 1.0),
    "arm1_pos_gain": (8.0, 2.0, 15.0),
    "rot_gain": (0.7, 0.2, 1.0),
    "rot_limit": (0.6, 0.2, 1.0),
    "orient_tol_deg": (6.0, 2.0, 15.0),
    "orient_max_steps": (90, 30, 200),
    "approach_tol": (0.01, 0.004, 0.03),
    "approach_max_steps": (150, 40, 300),
    "align_tol_deg": (5.0, 2.0, 12.0),
    "insert_speed": (0.006, 0.002, 0.012),    # m per step of the commanded push
    "insert_lead": (0.02, 0.005, 0.05),       # m the command may run ahead of the peg
    "lat_tol": (0.01, 0.004, 0.02),           # m lateral error allowed once the tip nears the plate
    "jam_steps": (30, 10, 80),
    "jam_progress": (0.004, 0.001, 0.015),
    "search_step": (0.012, 0.005, 0.025),
    "red_s_min": (90, 50, 160),
    "red_v_min": (25, 10, 80),
    "obs_frames": (2, 1, 4),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

HOLE_PRIOR_OFFSET = np.array([0.0, 0.015, -0.175])   # world offset hand -> hole at the start
HOLE_BOX_LOW = np.array([-0.09, 0.19, 0.89])
HOLE_BOX_HIGH = np.array([0.05, 0.34, 1.02])
SEARCH = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1),
          (2, 0), (-2, 0), (0, 2), (0, -2)]


def unit(v):
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        return None
    return v / n


def rot_z(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(k):
    return np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])


def align_rotation(u, v):
    """Smallest rotation taking unit vector u onto unit vector v."""
    k = np.cross(u, v)
    s = float(np.linalg.norm(k))
    c = float(np.clip(np.dot(u, v), -1.0, 1.0))
    if s < 1e-9:
        if c > 0.0:
            return np.eye(3)
        p = np.cross(u, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(u, np.array([0.0, 1.0, 0.0]))
        p = unit(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    K = skew(k)
    return np.eye(3) + K + (K @ K) * ((1.0 - c) / (s * s))


def angle_between(u, v):
    return math.degrees(math.acos(float(np.clip(np.dot(u, v), -1.0, 1.0))))


class Vision:
    ready = False

    def reset(self, camera):
        self._cam = camera
        self._frames = 0
        self._locals = []
        self._axes = []
        self._init = None
        self._peg_local = None
        self._peg_axis_local = None
        self._hole_local = None
        self._axis_local = None
        self._seen = False
        self.ready = True

    def _ray(self, cam, row, col):
        """Camera origin and world direction of the ray through pixel (row, col) (index coords)."""
        try:
            pa = np.asarray(cam.backproject(np.array([float(row)]), np.array([float(col)]),
                                            np.array([1.0])), dtype=float).reshape(-1, 3)[0]
            pb = np.asarray(cam.backproject(np.array([float(row)]), np.array([float(col)]),
                                            np.array([2.0])), dtype=float).reshape(-1, 3)[0]
            d = pb - pa
            o = pa - d
            return o, unit(d)
        except Exception:
            K = np.asarray(cam.K, dtype=float)
            T = np.asarray(cam.T_cam_to_world, dtype=float)
            dc = np.array([(col + 0.5 - K[0, 2]) / K[0, 0], (row + 0.5 - K[1, 2]) / K[1, 1], 1.0])
            return T[:3, 3].copy(), unit(T[:3, :3] @ dc)

    def _locate_hole(self, obs, cam):
        rgb = np.ascontiguousarray(np.asarray(obs.rgb)[..., :3]).astype(np.uint8)
        depth = np.asarray(obs.depth, dtype=np.float64)
        if depth.ndim == 3:
            depth = depth[..., 0]
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        h = hsv[..., 0]
        s = hsv[..., 1]
        v = hsv[..., 2]
        mask = (((h <= 10) | (h >= 160)) & (s >= P["red_s_min"]) & (v >= P["red_v_min"])
                & (depth > 0.0) & (depth < 3.0))
        rows, cols = np.nonzero(mask)
        if rows.size < 40:
            return None
        pts = np.asarray(cam.backproject(rows, cols, depth[rows, cols]), dtype=float).reshape(-1, 3)
        inbox = ((pts[:, 0] > -0.35) & (pts[:, 0] < 0.30) & (pts[:, 1] > 0.0) & (pts[:, 1] < 0.60)
                 & (pts[:, 2] > 0.65) & (pts[:, 2] < 1.35))
        if int(np.count_nonzero(inbox)) < 40:
            return None
        m2 = np.zeros(mask.shape, dtype=bool)
        m2[rows[inbox], cols[inbox]] = True
        comp = largest_component(m2, min_area=40)
        if comp is None:
            return None
        comp = np.asarray(comp, dtype=bool)
        sel = comp[rows, cols] & inbox
        plate = pts[sel]
        if plate.shape[0] < 30:
            return None
        # plane of the plate's front face (robust two-pass fit)
        c = np.median(plate, axis=0)
        n = None
        for _ in range(2):
            q = plate - c
            _, _, vt = np.linalg.svd(q, full_matrices=False)
            nn = vt[-1]
            if nn[0] < 0:
                nn = -nn
            dist = np.abs(q @ nn)
            keep = dist < 0.01
            if int(np.count_nonzero(keep)) > 30:
                plate = plate[keep]
                c = plate.mean(axis=0)
            n = nn
        if n is None or n[0] < math.cos(math.radians(12.0)):
            n = np.array([1.0, 0.0, 0.0])
            c = np.array([float(np.median(plate[:, 0])), float(np.median(plate[:, 1])),
                          float(np.median(plate[:, 2]))])
        n = unit(n)
        # hole pixel: largest inner contour of the plate's mask
        u8 = comp.astype(np.uint8) * 255
        u8 = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        res = cv2.findContours(u8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        contours, hier = res[-2], res[-1]
        best = None
        if hier is not None:
            for i, cnt in enumerate(contours):
                if hier[0][i][3] < 0:
                    continue
                area = cv2.contourArea(cnt)
                if area < 12 or area > 2500:
                    continue
                if best is None or area > best[0]:
                    best = (area, cnt)
        wall = True
        if best is not None:
            m = cv2.moments(best[1])
            if m["m00"] > 1e-6:
                col = m["m10"] / m["m00"]
                row = m["m01"] / m["m00"]
            else:
                pp = best[1].reshape(-1, 2).astype(float)
                col, row = float(pp[:, 0].mean()), float(pp[:, 1].mean())
        else:
            # fall back on the plate silhouette's centre (the hole is in its middle)
            wall = False
            ext = res[-2]
            if len(ext) == 0:
                return None
            big = max(ext, key=cv2.contourArea)
            m = cv2.moments(big)
            if m["m00"] < 1e-6:
                return None
            col = m["m10"] / m["m00"]
            row = m["m01"] / m["m00"]
        o, d = self._ray(cam, row, col)
        if d is None:
            return None
        nd = float(np.dot(n, d))
        if abs(nd) < 1e-3:
            return None
        t = float(np.dot(n, c - o)) / nd
        x = o + t * d
        if wall:
            # the bottom/side inner walls seen through the hole shift the opening's centre
            d_ip = d - n * nd
            x = x + P["wall_corr"] * 0.5 * P["plate_thick"] * d_ip / abs(nd)
        centre = x - n * (0.5 * P["plate_thick"])
        centre = centre + np.array([P["hole_dx"], P["hole_dy"], P["hole_dz"]])
        if np.any(centre < HOLE_BOX_LOW) or np.any(centre > HOLE_BOX_HIGH):
            return None
        return centre, n

    def __call__(self, obs):
        if not self.ready:
            self.reset(obs.camera)
        cam = self._cam if self._cam is not None else obs.camera
        arms = obs.arms
        p0 = np.asarray(arms[0].eef_pos, dtype=float)
        q0 = np.asarray(arms[0].eef_quat, dtype=float)
        p1 = np.asarray(arms[1].eef_pos, dtype=float)
        q1 = np.asarray(arms[1].eef_quat, dtype=float)
        R0 = np.asarray(quat_to_matrix(q0), dtype=float)
        R1 = np.asarray(quat_to_matrix(q1), dtype=float)
        if self._init is None:
            self._init = (p0.copy(), R0.copy(), p1.copy(), R1.copy())
            self._peg_local = R0.T @ np.array([0.0, 0.0, -P["peg_offset"]])
            self._peg_axis_local = R0.T @ np.array([0.0, 0.0, -1.0])
            self._hole_local = R1.T @ HOLE_PRIOR_OFFSET
            self._axis_local = R1.T @ np.array([1.0, 0.0, 0.0])
        n_frames = max(1, int(round(P["obs_frames"])))
        if self._frames < n_frames:
            self._frames += 1
            est = None
            try:
                est = self._locate_hole(obs, cam)
            except Exception:
                est = None
            if est is not None:
                centre, normal = est
                self._locals.append(R1.T @ (centre - p1))
                self._axes.append(R1.T @ normal)
                self._hole_local = np.median(np.array(self._locals), axis=0)
                ax = unit(np.mean(np.array(self._axes), axis=0))
                if ax is not None:
                    self._axis_local = ax
                self._seen = True
        vision_done = self._frames >= n_frames
        peg = p0 + R0 @ self._peg_local
        peg_axis = unit(R0 @ self._peg_axis_local)
        hole = p1 + R1 @ self._hole_local
        hole_axis = unit(R1 @ self._axis_local)
        ip0, iR0, ip1, iR1 = self._init
        return {
            "peg_pos": peg,
            "peg_detected": True,
            "hole_pos": hole,
            "hole_detected": True,
            "hole_seen": bool(self._seen),
            "peg_axis": peg_axis,
            "hole_axis": hole_axis,
            "hole_axis_init": unit(iR1 @ self._axis_local),
            "eef0_pos": p0,
            "eef0_quat": q0,
            "eef1_pos": p1,
            "eef1_quat": q1,
            "init_eef0": ip0,
            "init_R0": iR0,
            "init_eef1": ip1,
            "init_R1": iR1,
            "vision_done": bool(vision_done),
            "eef_pos": p0,
        }


class Controller:
    phase = "observe"
    started = False

    def reset(self):
        self.phase = "observe"
        self._phase_t = 0
        self._s_cmd = 0.0
        self._retries = 0
        self._jam_s = 0.0
        self._jam_t = 0
        self._offset = np.zeros(3)
        self.started = True

    def _go(self, name):
        self.phase = name
        self._phase_t = 0

    def get_action(self, f):
        if not self.started:
            self.reset()
        zero = [0.0] * 12
        if not f.get("vision_done", False):
            return zero
        if self.phase == "observe":
            self._go("orient")
        self._phase_t += 1

        p0 = np.asarray(f["eef0_pos"], dtype=float)
        q0 = np.asarray(f["eef0_quat"], dtype=float)
        p1 = np.asarray(f["eef1_pos"], dtype=float)
        q1 = np.asarray(f["eef1_quat"], dtype=float)
        R0 = np.asarray(quat_to_matrix(q0), dtype=float)
        R1 = np.asarray(quat_to_matrix(q1), dtype=float)
        peg = np.asarray(f["peg_pos"], dtype=float)
        peg_axis = unit(f["peg_axis"])
        hole = np.asarray(f["hole_pos"], dtype=float)
        a = unit(f["hole_axis"])
        if peg_axis is None or a is None:
            return zero
        if a[1] < 0:
            a = -a
        turn = P["hole_turn"]
        a_pred = unit(rot_z(turn) @ np.asarray(f["hole_axis_init"], dtype=float))
        if a_pred is None:
            a_pred = np.array([0.0, 1.0, 0.0])
        if a_pred[1] < 0:
            a_pred = -a_pred

        # arm 1: turn the plate to face arm 0 and hold it
        R1_tgt = rot_z(turn) @ np.asarray(f["init_R1"], dtype=float)
        p1_tgt = np.asarray(f["init_eef1"], dtype=float) + np.array(
            [0.0, -P["hole_shift_y"], P["hole_shift_z"]])
        pos1 = np.asarray(position_action(p1, p1_tgt, P["arm1_pos_gain"], limit=P["pos_limit"]), dtype=float)
        rot1 = np.asarray(orientation_action(q1, R1_tgt, P["rot_gain"], limit=P["rot_limit"]), dtype=float)
        ang1 = math.degrees(float(np.linalg.norm(rotation_vector(R1_tgt @ R1.T))))

        # arm 0: peg axis along the (predicted, then measured) hole axis
        d = a_pred if self.phase == "orient" else a
        R0_tgt = align_rotation(peg_axis, d) @ R0
        rot0 = np.asarray(orientation_action(q0, R0_tgt, P["rot_gain"], limit=P["rot_limit"]), dtype=float)
        ang0 = angle_between(peg_axis, d)

        rel = peg - hole
        s = -float(np.dot(rel, a))                      # > 0: peg centre before the hole centre
        lat = rel + a * s - self._offset
        lat_err = float(np.linalg.norm(lat))
        s_final = -P["insert_depth"]
        gain = P["pos_gain"]
        pos0 = np.zeros(3)

        if self.phase == "orient":
            pos0 = np.asarray(position_action(p0, np.asarray(f["init_eef0"], dtype=float), gain,
                                              limit=P["pos_limit"]), dtype=float)
            tol = P["orient_tol_deg"]
            if (ang0 < tol and ang1 < tol and self._phase_t > 3) or \
                    self._phase_t > int(round(P["orient_max_steps"])):
                self._go("approach")
        elif self.phase == "approach":
            target = hole - a * P["standoff"] + self._offset
            pos0 = np.asarray(position_action(peg, target, gain, limit=P["pos_limit"]), dtype=float)
            dist = float(np.linalg.norm(target - peg))
            if (dist < P["approach_tol"] and ang0 < P["align_tol_deg"] and self._phase_t > 3) or \
                    self._phase_t > int(round(P["approach_max_steps"])):
                self._go("insert")
                self._s_cmd = s
                self._jam_s = s
                self._jam_t = 0
        elif self.phase == "insert":
            tip_clear = s > P["peg_offset"] + 0.5 * P["plate_thick"] + 0.03
            if tip_clear or (lat_err < P["lat_tol"] and ang0 < P["align_tol_deg"]):
                self._s_cmd -= P["insert_speed"]
            self._s_cmd = max(self._s_cmd, s - P["insert_lead"], s_final)
            target = hole - a * self._s_cmd + self._offset
            pos0 = np.asarray(position_action(peg, target, gain, limit=P["insert_limit"]), dtype=float)
            if s <= s_final + 0.01 and lat_err < 0.02:
                self._go("hold")
            else:
                self._jam_t += 1
                if self._jam_t >= int(round(P["jam_steps"])):
                    if self._jam_s - s < P["jam_progress"]:
                        self._retries += 1
                        i, j = SEARCH[self._retries % len(SEARCH)]
                        u1 = unit(np.array([0.0, 0.0, 1.0]) - a * a[2])
                        if u1 is None:
                            u1 = np.array([1.0, 0.0, 0.0])
                        u2 = unit(np.cross(a, u1))
                        self._offset = P["search_step"] * (i * u1 + j * u2)
                        self._go("retract")
                    else:
                        self._jam_s = s
                        self._jam_t = 0
        elif self.phase == "retract":
            target = peg - a * (P["standoff"] - s)
            pos0 = np.asarray(position_action(peg, target, gain, limit=P["insert_limit"]), dtype=float)
            if s > P["standoff"] - 0.015 or self._phase_t > 60:
                self._go("approach")
        else:  # hold
            target = hole - a * s_final + self._offset
            pos0 = np.asarray(position_action(peg, target, gain, limit=P["insert_limit"]), dtype=float)

        act = np.concatenate([pos0, rot0, pos1, rot1]).astype(float)
        act = np.clip(np.nan_to_num(act, nan=0.0, posinf=0.0, neginf=0.0), -1.0, 1.0)
        return [float(x) for x in act]
