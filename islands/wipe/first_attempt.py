"""First attempt, written from the system prompt alone (no parent program, no feedback).

Approach: at step 0 the agentview camera sees the whole table unoccluded (the arm is behind the
dirt), so dark-brown pixels are back-projected with the depth image to world points on the table;
where the dirt touches the image border, the out-of-view part of the dirt region next to it is
added as hidden points. The points are grouped into clusters and each cluster is covered by a
boustrophedon of strips along world x (the pad's 12 cm long side is along y, so one strip wipes a
~12 cm band), spaced less than the pad width apart. The pad descends onto the table, follows the
strips by pure pursuit while pressing down with a small OSC offset and holding its initial
orientation. After a pass it lifts and parks behind the dirt (out of the camera's line of sight),
re-detects what is left and wipes it; if nothing is seen (or the same remnant persists) it
re-sweeps the original area with denser, shifted strips. It never sets the phase to "done".
"""
import math

import cv2
import numpy as np

from evo_aor.vision import backproject_mask, orientation_action, quat_to_matrix

STRATEGY = "detect dirt once from a clear view, cover it with x-direction boustrophedon strips while pressing the pad, then re-inspect from behind and wipe remnants"

PARAMS = {
    "hover_z": (0.95, 0.92, 1.02),
    "park_z": (1.00, 0.98, 1.10),
    "park_x": (-0.07, -0.09, -0.045),
    "clear_x": (-0.02, -0.03, 0.0),
    "clear_z": (0.96, 0.93, 0.97),
    "strip_spacing": (0.085, 0.05, 0.11),
    "edge_shrink": (0.01, 0.0, 0.02),
    "x_overshoot": (0.012, 0.0, 0.03),
    "band_pad": (0.02, 0.01, 0.03),
    "press_depth": (0.015, 0.005, 0.04),
    "press_gain": (10.0, 3.0, 25.0),
    "press_min": (0.12, 0.03, 0.4),
    "descend_speed": (0.5, 0.2, 1.0),
    "contact_tol": (0.004, 0.0, 0.015),
    "move_gain": (10.0, 4.0, 20.0),
    "approach_tol": (0.015, 0.005, 0.04),
    "wipe_gain": (25.0, 10.0, 50.0),
    "wipe_speed": (0.7, 0.3, 1.0),
    "wipe_min_speed": (0.25, 0.1, 0.5),
    "lookahead": (0.03, 0.01, 0.06),
    "reach_tol": (0.012, 0.006, 0.025),
    "lift_clear": (0.04, 0.02, 0.08),
    "rot_gain": (0.6, 0.0, 1.5),
    "rot_limit": (0.3, 0.05, 1.0),
    "min_dirt_pixels": (12, 3, 60),
    "min_cluster_points": (8, 2, 40),
    "cluster_link": (3, 1, 6),
    "vision_every": (6, 1, 20),
    "sat_min": (0.22, 0.1, 0.4),
    "val_min": (25, 5, 60),
    "val_max": (170, 120, 230),
    "hue_lo": (0.2, 0.0, 0.45),
    "hue_hi": (0.85, 0.65, 0.98),
    "border_px": (3, 1, 8),
    "hidden_seed_dist": (0.05, 0.02, 0.1),
    "resweep_shift": (0.25, 0.0, 0.5),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

TABLE_Z = 0.90          # table top (fact from the task description)
WS_X = (-0.03, 0.31)    # where pad waypoints may lie
WS_Y = (-0.27, 0.27)


# ----------------------------------------------------------------------------- helpers
def clipv(v, lo, hi):
    return np.minimum(np.maximum(np.asarray(v, dtype=float), lo), hi)


def pos_act(current, target, gain, limit=1.0):
    return clipv(gain * (np.asarray(target, float) - np.asarray(current, float)), -limit, limit)


def dirt_mask(rgb):
    img = np.asarray(rgb)[..., :3].astype(np.float32)
    r = img[..., 0]
    g = img[..., 1]
    b = img[..., 2]
    span = r - b
    hue = (g - b) / np.maximum(span, 1.0)
    m = ((r >= P["val_min"]) & (r <= P["val_max"]) & (g <= r)
         & (span >= P["sat_min"] * np.maximum(r, 1.0))
         & (hue >= P["hue_lo"]) & (hue <= P["hue_hi"]))
    m8 = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return m8 > 0


def table_filter(pts):
    pts = np.asarray(pts, dtype=float).reshape(-1, 3)
    keep = ((pts[:, 0] > -0.04) & (pts[:, 0] < 0.34) & (np.abs(pts[:, 1]) < 0.30)
            & (pts[:, 2] > TABLE_Z - 0.015) & (pts[:, 2] < TABLE_Z + 0.03))
    return pts[keep]


def default_points():
    xs = np.arange(0.0, 0.3001, 0.01)
    ys = np.arange(-0.24, 0.2401, 0.01)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def cluster_points(xy):
    cell = 0.01
    link = max(1, int(round(P["cluster_link"])))
    min_pts = max(1, int(round(P["min_cluster_points"])))
    keys = np.floor(xy / cell).astype(np.int64)
    groups = {}
    for i in range(len(keys)):
        groups.setdefault((int(keys[i, 0]), int(keys[i, 1])), []).append(i)
    seen = set()
    out = []
    for start in list(groups.keys()):
        if start in seen:
            continue
        seen.add(start)
        stack = [start]
        members = []
        while stack:
            c = stack.pop()
            members.extend(groups[c])
            for dx in range(-link, link + 1):
                for dy in range(-link, link + 1):
                    nb = (c[0] + dx, c[1] + dy)
                    if nb in groups and nb not in seen:
                        seen.add(nb)
                        stack.append(nb)
        if len(members) >= min_pts:
            out.append(xy[np.asarray(members, dtype=int)])
    return out


def plan_cluster(xy, start, dense, shift):
    spacing = P["strip_spacing"]
    shrink = P["edge_shrink"]
    over = P["x_overshoot"]
    x = xy[:, 0]
    y = xy[:, 1]
    lo = float(y.min()) + shrink
    hi = float(y.max()) - shrink
    if hi < lo:
        lo = hi = 0.5 * (float(y.min()) + float(y.max()))
    rng = hi - lo
    n = max(1, int(math.ceil(rng / spacing - 1e-6)))
    if dense:
        n += 1
    half = rng / (2.0 * n)
    strips = []
    for i in range(n):
        yc = lo + (i + 0.5) * rng / n + shift
        sel = np.abs(y - yc) <= half + P["band_pad"] + abs(shift)
        if not np.any(sel):
            continue
        xs = x[sel]
        xa = float(xs.min()) + shrink
        xb = float(xs.max()) - shrink
        if xb < xa:
            xa = xb = 0.5 * (float(xs.min()) + float(xs.max()))
        xa = min(max(xa - over, WS_X[0]), WS_X[1])
        xb = min(max(xb + over, WS_X[0]), WS_X[1])
        yc = min(max(yc, WS_Y[0]), WS_Y[1])
        strips.append((yc, xa, xb))
    if not strips:
        return []
    if abs(start[1] - strips[0][0]) > abs(start[1] - strips[-1][0]):
        strips.reverse()
    forward = abs(start[0] - strips[0][1]) <= abs(start[0] - strips[0][2])
    wps = []
    for (yc, xa, xb) in strips:
        if forward:
            wps.append((xa, yc))
            wps.append((xb, yc))
        else:
            wps.append((xb, yc))
            wps.append((xa, yc))
        forward = not forward
    return wps


def plan_all(xy, start, dense=False, shift=0.0):
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return []
    clusters = cluster_points(xy)
    if not clusters:
        clusters = [xy]
    pos = np.asarray(start, dtype=float).reshape(-1)[:2]
    wps = []
    while clusters:
        dists = [float(np.min(np.linalg.norm(c - pos, axis=1))) for c in clusters]
        i = int(np.argmin(dists))
        c = clusters.pop(i)
        seg = plan_cluster(c, pos, dense, shift)
        if seg:
            wps.extend(seg)
            pos = np.asarray(seg[-1], dtype=float)
    return [np.asarray(w, dtype=float) for w in wps]


# ----------------------------------------------------------------------------- vision
class Vision:
    def reset(self, camera):
        self._camera = camera
        self._last_step = -1
        self._pts = np.zeros((0, 3))
        self._clear_pts = np.zeros((0, 3))
        self._clear_step = -1
        self._hidden = np.zeros((0, 2))
        self._hgrid = None
        self._last_pos = np.array([0.15, 0.0, TABLE_Z])

    def _hidden_grid(self, cam, H, W):
        xs = np.arange(0.0, 0.3001, 0.01)
        ys = np.arange(-0.25, 0.2501, 0.01)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, TABLE_Z)], axis=1)
        try:
            T = np.asarray(cam.T_cam_to_world, dtype=float)
            K = np.asarray(cam.K, dtype=float)
            R = T[:3, :3]
            t = T[:3, 3]
            pc = (pts - t) @ R
            Z = pc[:, 2]
            Zs = np.where(np.abs(Z) < 1e-6, 1e-6, Z)
            col = K[0, 0] * pc[:, 0] / Zs + K[0, 2] - 0.5
            row = K[1, 1] * pc[:, 1] / Zs + K[1, 2] - 0.5
            out = (Z <= 0) | (col < 0) | (col > W - 1) | (row < 0) | (row > H - 1)
        except Exception:
            out = ((pts[:, 0] > 0.2) & (np.abs(pts[:, 1]) > 0.19)) | (pts[:, 0] > 0.3)
        return pts[out, :2]

    def _hidden_points(self, cam, H, W, border):
        if self._hgrid is None:
            self._hgrid = self._hidden_grid(cam, H, W)
        g = self._hgrid
        if len(g) == 0 or len(border) == 0:
            return np.zeros((0, 2))
        bxy = border[:, :2]
        d = np.linalg.norm(g[:, None, :] - bxy[None, :, :], axis=2).min(axis=1)
        sel = d <= P["hidden_seed_dist"]
        if not np.any(sel):
            return np.zeros((0, 2))
        adj = np.linalg.norm(g[:, None, :] - g[None, :, :], axis=2) <= 0.0145
        for _ in range(80):
            grown = sel | np.any(adj[:, sel], axis=1)
            if np.array_equal(grown, sel):
                break
            sel = grown
        return g[sel]

    def _detect(self, obs, eef, clear, step):
        cam = self._camera if self._camera is not None else obs.camera
        rgb = np.asarray(obs.rgb)
        depth = np.asarray(obs.depth, dtype=np.float32)
        if depth.ndim == 3:
            depth = depth[..., 0]
        H, W = depth.shape[0], depth.shape[1]
        mask = dirt_mask(rgb)
        pts = np.zeros((0, 3))
        border = np.zeros((0, 3))
        if mask.any():
            bp = backproject_mask(cam, mask, depth)
            if bp is not None:
                pts = table_filter(bp)
            k = max(1, int(round(P["border_px"])))
            bm = np.zeros_like(mask)
            bm[:, :k] = True
            bm[:, W - k:] = True
            bm[H - k:, :] = True
            bm &= mask
            if bm.any():
                bb = backproject_mask(cam, bm, depth)
                if bb is not None:
                    border = table_filter(bb)
        if eef[2] < 0.96 and len(pts):
            foot = (np.abs(pts[:, 0] - eef[0]) < 0.045) & (np.abs(pts[:, 1] - eef[1]) < 0.08)
            pts = pts[~foot]
        self._pts = pts
        if clear:
            self._clear_pts = pts
            self._clear_step = step
            if len(pts) >= P["min_dirt_pixels"] and len(border):
                self._hidden = self._hidden_points(cam, H, W, border)
            else:
                self._hidden = np.zeros((0, 2))

    def __call__(self, obs):
        step = int(obs.step)
        eef = np.asarray(obs.eef_pos, dtype=float).reshape(3)
        clear = bool(eef[0] < P["clear_x"] and eef[2] > P["clear_z"])
        every = max(1, int(round(P["vision_every"])))
        if self._last_step < 0 or clear or step - self._last_step >= every:
            try:
                self._detect(obs, eef, clear, step)
            except Exception:
                pass
            self._last_step = step
        pts = self._pts
        det = pts is not None and len(pts) >= P["min_dirt_pixels"]
        if det:
            self._last_pos = pts.mean(axis=0)
        return {
            "dirt_pos": np.asarray(self._last_pos, dtype=float),
            "dirt_detected": bool(det),
            "dirt_count": int(len(pts)) if pts is not None else 0,
            "dirt_clear_points": self._clear_pts,
            "dirt_clear_step": int(self._clear_step),
            "dirt_hidden_points": self._hidden,
            "eef_pos": eef,
            "eef_quat": np.asarray(obs.eef_quat, dtype=float).reshape(4),
            "step": step,
        }


# ----------------------------------------------------------------------------- controller
class Controller:
    phase = "init"

    def reset(self):
        self.phase = "init"
        self._R0 = None
        self._wps = []
        self._k = 1
        self._phase_step = 0
        self._seg_steps = 0
        self._base = None
        self._resweeps = 0
        self._zhist = []
        self._lift_xy = None
        self._park_target = None
        self._park_start = 0
        self._last_insp = None

    def _set(self, phase):
        self.phase = phase
        self._phase_step = 0

    def _collect(self, f):
        pts = f.get("dirt_clear_points")
        hidden = f.get("dirt_hidden_points")
        if pts is None or len(pts) < P["min_dirt_pixels"]:
            return None
        xy = np.asarray(pts, dtype=float).reshape(-1, 3)[:, :2]
        if hidden is not None and len(hidden):
            xy = np.concatenate([xy, np.asarray(hidden, dtype=float).reshape(-1, 2)], axis=0)
        return xy

    def _start_plan(self, wps):
        self._wps = wps
        self._k = 1
        self._seg_steps = 0
        self._set("approach")

    def _resweep(self, eef):
        base = self._base if self._base is not None else default_points()
        sign = 1.0 if self._resweeps % 2 == 0 else -1.0
        shift = sign * P["resweep_shift"] * P["strip_spacing"]
        self._resweeps += 1
        wps = plan_all(base, eef[:2], dense=True, shift=shift)
        if not wps:
            wps = plan_all(default_points(), eef[:2], dense=True, shift=0.0)
        return wps

    def _step_phase(self, f, eef, step):
        ph = self.phase
        if ph == "init":
            xy = self._collect(f)
            if xy is None:
                xy = default_points()
            self._base = xy
            wps = plan_all(xy, eef[:2])
            if not wps:
                self._base = default_points()
                wps = plan_all(self._base, eef[:2])
            self._start_plan(wps)
            return None

        if ph == "approach":
            if not self._wps:
                self._set("lift")
                return None
            w = self._wps[0]
            target = np.array([w[0], w[1], P["hover_z"]])
            if np.linalg.norm(w - eef[:2]) < P["approach_tol"] or self._phase_step > 150:
                self._set("descend")
                return None
            return pos_act(eef, target, P["move_gain"], 1.0)

        if ph == "descend":
            w = self._wps[0]
            a = np.zeros(3)
            a[:2] = pos_act(eef[:2], w, P["move_gain"], 1.0)
            sp = P["descend_speed"]
            a[2] = float(np.clip(P["press_gain"] * (TABLE_Z - P["press_depth"] - eef[2]), -sp, sp))
            z = eef[2]
            stalled = (self._phase_step > 5 and len(self._zhist) >= 4 and z < TABLE_Z + 0.03
                       and self._zhist[-4] - z < 0.0015)
            if z <= TABLE_Z + P["contact_tol"] or stalled or self._phase_step > 60:
                self._k = 1
                self._seg_steps = 0
                self._set("wipe")
                return None
            return a

        if ph == "wipe":
            if self._k >= len(self._wps):
                self._lift_xy = eef[:2].copy()
                self._set("lift")
                return None
            A = self._wps[self._k - 1]
            B = self._wps[self._k]
            pxy = eef[:2]
            d = B - A
            L = float(np.linalg.norm(d))
            dist_b = float(np.linalg.norm(B - pxy))
            self._seg_steps += 1
            if dist_b < P["reach_tol"] or self._seg_steps > 25 + 2.5 * L / 0.01:
                self._k += 1
                self._seg_steps = 0
                return None
            if L < 1e-6:
                carrot = B
            else:
                u = d / L
                s = float(np.clip(np.dot(pxy - A, u), 0.0, L))
                carrot = A + u * min(L, s + P["lookahead"])
            axy = P["wipe_gain"] * (carrot - pxy)
            n = float(np.linalg.norm(axy))
            if n > P["wipe_speed"]:
                axy = axy * (P["wipe_speed"] / n)
            elif 1e-9 < n < P["wipe_min_speed"]:
                axy = axy * (P["wipe_min_speed"] / n)
            dz = float(np.clip(P["press_gain"] * (TABLE_Z - P["press_depth"] - eef[2]), -1.0, 1.0))
            dz = min(dz, -P["press_min"])
            return np.array([axy[0], axy[1], dz])

        if ph == "lift":
            if self._lift_xy is None:
                self._lift_xy = eef[:2].copy()
            target = np.array([self._lift_xy[0], self._lift_xy[1], P["park_z"]])
            if eef[2] > TABLE_Z + P["lift_clear"] or self._phase_step > 30:
                py = float(np.clip(eef[1], -0.15, 0.15))
                self._park_target = np.array([P["park_x"], py, P["park_z"]])
                self._park_start = step
                self._set("park")
                return None
            return pos_act(eef, target, P["move_gain"], 1.0)

        if ph == "park":
            target = self._park_target
            fresh = int(f.get("dirt_clear_step", -1)) >= self._park_start
            if fresh or self._phase_step > 80:
                self._decide(f, eef)
                return None
            return pos_act(eef, target, P["move_gain"], 1.0)

        return np.zeros(3)

    def _decide(self, f, eef):
        xy = self._collect(f)
        pts = f.get("dirt_clear_points")
        wps = None
        if xy is not None:
            real = np.asarray(pts, dtype=float).reshape(-1, 3)[:, :2]
            cen = real.mean(axis=0)
            cnt = float(len(real))
            stuck = False
            if self._last_insp is not None:
                pc, pn = self._last_insp
                if np.linalg.norm(cen - pc) < 0.015 and 0.6 < cnt / max(pn, 1.0) < 1.6:
                    stuck = True
            self._last_insp = (cen, cnt)
            if not stuck:
                wps = plan_all(xy, eef[:2])
            else:
                base = self._base if self._base is not None else default_points()
                self._base = np.concatenate([base, xy], axis=0)
        else:
            self._last_insp = None
        if not wps:
            wps = self._resweep(eef)
        self._start_plan(wps)

    def get_action(self, features):
        f = features
        eef = np.asarray(f["eef_pos"], dtype=float).reshape(3)
        quat = np.asarray(f["eef_quat"], dtype=float).reshape(4)
        step = int(f.get("step", 0))
        if self._R0 is None:
            self._R0 = quat_to_matrix(quat)
        self._zhist.append(float(eef[2]))
        if len(self._zhist) > 12:
            self._zhist = self._zhist[-12:]
        self._phase_step += 1
        trans = None
        for _ in range(5):
            trans = self._step_phase(f, eef, step)
            if trans is not None:
                break
        if trans is None:
            trans = np.zeros(3)
        trans = clipv(trans, -1.0, 1.0)
        rot = np.asarray(orientation_action(quat, self._R0, P["rot_gain"], limit=P["rot_limit"]),
                         dtype=float).reshape(3)
        return [float(trans[0]), float(trans[1]), float(trans[2]),
                float(rot[0]), float(rot[1]), float(rot[2])]
