'''Horizontal diagonal grasp of the door lever (fingers closing vertically), lever turned up, door pulled.

Approach:
- Vision (unchanged): in the first agentview frames segment the brass lever by HSV colour,
  back-project it with depth inside a world box around the handle, read off the free end
  (handle_pos), the lever yaw and its length; then lock the estimate.
- Controller: the earlier top-down grasp with the fingers along the door normal left the open rear
  finger and the wrist against the door face, so the hand stalled about 9 cm above the lever.
  Now the hand points horizontally at the lever from the robot side and front (tool axis between
  +x along the lever and -y towards the door), fingers closing vertically on the top and bottom
  faces of the lever: nothing goes behind the lever and the wrist stays well in front of the door.
  The hand slides in along its own axis from a pre-grasp point, closes, turns the lever UP about
  the hub (the grasp frame rolls with the lever) past the latch, then pulls the grasp along an
  arc about the estimated hinge. Missed grasps are retried a couple of times.
'''
import math

import numpy as np
import cv2

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    hsv_mask,
    orientation_action,
    position_action,
    quat_to_matrix,
    wrap_angle,
)

STRATEGY = ('grasp the lever horizontally from the front-side with fingers closing vertically, '
            'turn it up about the hub past the latch, then pull the grasp along an arc about the hinge')

PARAMS = {
    # vision
    'h_min': (5.0, 0.0, 12.0),
    'h_max': (25.0, 18.0, 29.0),
    's_min': (80.0, 40.0, 150.0),
    'v_min': (75.0, 40.0, 120.0),
    'lever_half_h': (0.016, 0.010, 0.022),
    'lever_len': (0.12, 0.09, 0.16),
    'hub_vision_weight': (0.5, 0.0, 1.0),
    'yaw_trust': (1.0, 0.0, 1.0),
    # grasp
    'approach_yaw': (0.8, 0.3, 1.3),
    'grasp_inset': (0.025, 0.01, 0.05),
    'grasp_dy': (0.0, -0.015, 0.015),
    'grasp_dz': (0.0, -0.015, 0.015),
    'grasp_depth': (0.008, -0.01, 0.03),
    'pre_dist': (0.08, 0.05, 0.14),
    'align_tol': (0.012, 0.006, 0.025),
    'approach_gain': (15.0, 5.0, 25.0),
    'descend_gain': (15.0, 5.0, 25.0),
    'descend_limit': (0.6, 0.2, 1.0),
    'track_gain': (20.0, 8.0, 30.0),
    'rot_gain': (0.8, 0.3, 1.5),
    'preclose_steps': (0.0, 0.0, 4.0),
    'close_steps': (14.0, 8.0, 25.0),
    'miss_q': (0.48, 0.42, 0.51),
    # handle turn
    'turn_goal': (1.40, 1.20, 1.55),
    'turn_rate': (0.05, 0.02, 0.10),
    'turn_lead': (0.30, 0.10, 0.60),
    'turn_follow': (1.0, 0.0, 1.0),
    # door pull
    'hinge_dx': (0.31, 0.27, 0.35),
    'hinge_dy': (0.09, 0.06, 0.12),
    'open_goal': (0.40, 0.32, 0.45),
    'open_rate': (0.02, 0.008, 0.04),
    'open_lead': (0.08, 0.03, 0.15),
    'open_done': (0.34, 0.31, 0.40),
    'hold_steps': (10.0, 5.0, 40.0),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NOMINAL_END = np.array([-0.14, -0.25, 1.075])
MAX_RETRIES = 2
ZHAT = np.array([0.0, 0.0, 1.0])


def _rot_axis(axis, angle):
    a = np.asarray(axis, dtype=float).reshape(3)
    nrm = float(np.linalg.norm(a))
    if nrm < 1e-9:
        return np.eye(3)
    a = a / nrm
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _rot_angle(R):
    M = np.asarray(R, dtype=float).reshape(3, 3)
    c = (float(np.trace(M)) - 1.0) * 0.5
    return math.acos(max(-1.0, min(1.0, c)))


class Vision:
    def reset(self, camera):
        self._camera = camera
        self._samples = []
        self._locked = None

    def _detect(self, obs):
        cam = obs.camera
        if cam is None:
            cam = self._camera
        rgb = np.ascontiguousarray(obs.rgb)
        depth = np.asarray(obs.depth, dtype=np.float32)
        lower = (int(P['h_min']), int(P['s_min']), int(P['v_min']))
        upper = (int(P['h_max']), 255, 250)
        mask = np.asarray(hsv_mask(rgb, lower, upper), dtype=bool)
        roi = np.zeros(mask.shape, dtype=bool)
        roi[40:215, 0:125] = True
        mask = np.logical_and(mask, roi)
        if int(mask.sum()) < 15:
            return None
        pts = blob_points(cam, mask, depth,
                          low=np.array([-0.34, -0.36, 1.00]),
                          high=np.array([0.08, -0.16, 1.15]),
                          min_points=15)
        if pts is None:
            return None
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(pts) < 15:
            return None

        end_x = float(np.percentile(pts[:, 0], 2.0))
        outer = pts[pts[:, 0] < end_x + 0.06]
        if len(outer) < 6:
            return None
        zt = float(np.percentile(outer[:, 2], 85.0))
        top = outer[outer[:, 2] > zt - 0.008]
        if len(top) < 3:
            top = outer
        y_lever = float(np.median(top[:, 1]))
        z_lever = float(np.clip(zt - P['lever_half_h'], 1.055, 1.095))

        psi = 0.0
        y_end = y_lever
        sel = ((pts[:, 0] < end_x + 0.085) & (np.abs(pts[:, 1] - y_lever) < 0.03)
               & (pts[:, 2] > zt - 0.008))
        lev = pts[sel]
        if len(lev) >= 12 and float(np.ptp(lev[:, 0])) > 0.04:
            slope, icpt = np.polyfit(lev[:, 0], lev[:, 1], 1)
            psi = float(np.clip(math.atan(float(slope)), -0.15, 0.15)) * P['yaw_trust']
            ye = float(icpt + slope * end_x)
            if abs(ye - y_lever) < 0.02:
                y_end = ye

        L = P['lever_len']
        stem = pts[(pts[:, 1] < y_lever - 0.03) & (pts[:, 0] > end_x + 0.06)]
        if len(stem) >= 10:
            hub_x = float(np.median(stem[:, 0])) - 0.004
            Lv = (hub_x - end_x) / max(math.cos(psi), 0.9)
            if 0.08 < Lv < 0.18:
                w = P['hub_vision_weight']
                L = w * Lv + (1.0 - w) * L
        end = np.array([end_x, y_end, z_lever])
        if not np.all(np.isfinite(end)):
            return None
        return (end, psi, L)

    def _combine(self):
        if not self._samples:
            return (NOMINAL_END.copy(), 0.0, P['lever_len'], False)
        ends = np.array([s[0] for s in self._samples])
        psi = float(np.mean([s[1] for s in self._samples]))
        L = float(np.mean([s[2] for s in self._samples]))
        return (np.median(ends, axis=0), psi, L, True)

    def __call__(self, obs):
        step = int(obs.step)
        if self._locked is None:
            if step <= 2 or (not self._samples and step <= 4):
                try:
                    est = self._detect(obs)
                except Exception:
                    est = None
                if est is not None:
                    self._samples.append(est)
            if (step >= 2 and self._samples) or step >= 4:
                self._locked = self._combine()
            current = self._combine() if self._locked is None else self._locked
        else:
            current = self._locked
        end, psi, L, det = current
        return {
            'handle_pos': np.array(end, dtype=float),
            'handle_detected': bool(det),
            'handle_yaw': float(psi),
            'lever_len': float(L),
            'eef_pos': np.asarray(obs.eef_pos, dtype=float),
            'eef_quat': np.asarray(obs.eef_quat, dtype=float),
            'gripper_qpos': np.asarray(obs.gripper_qpos, dtype=float),
            'step': step,
        }


class Controller:
    phase = 'approach'

    def reset(self):
        self.phase = 'approach'
        self._t = 0
        self._flip = None
        self._local = None
        self._a_local = np.array([0.0, 0.0, 1.0])
        self._retries = 0
        self._extra_depth = 0.0
        self._grip_hold = -1.0
        self._phi_cmd = 0.0
        self._phi_goal = P['turn_goal']
        self._phi_ok = 0
        self._turn_tries = 0
        self._lost_q = P['miss_q']
        self._pull_init = False
        self._pull_start = None
        self._pull_ang0 = 0.0
        self._pull_R = None
        self._theta_cmd = 0.0
        self._best_theta = 0.0
        self._best_t = 0
        self._pulls = 0

    def _go(self, name):
        self.phase = name
        self._t = 0

    # ---------------------------------------------------------------- geometry
    def _geometry(self, f, quat):
        end = np.asarray(f['handle_pos'], dtype=float).reshape(3)
        if not np.all(np.isfinite(end)):
            end = NOMINAL_END.copy()
        psi = float(f.get('handle_yaw', 0.0))
        L = float(f.get('lever_len', P['lever_len']))
        c, s = math.cos(psi), math.sin(psi)
        self._u = np.array([c, s, 0.0])           # from free end towards hub
        self._n = np.array([-s, c, 0.0])          # hub axis / door normal (+y)
        self._hub = end + L * self._u
        self._r = max(L - P['grasp_inset'], 0.06)
        if self._local is None:
            # the gripper's own axes (tool axis, finger-closing axis) in its local frame
            Rd = np.asarray(down_orientation(0.0), dtype=float).reshape(3, 3)
            fa = np.asarray(finger_axis(0.0), dtype=float).reshape(-1)
            a_l = Rd.T @ np.array([0.0, 0.0, -1.0])
            f_l = Rd.T @ np.array([float(fa[0]), float(fa[1]), 0.0])
            f_l = f_l - float(f_l @ a_l) * a_l
            f_l = f_l / max(float(np.linalg.norm(f_l)), 1e-9)
            c_l = np.cross(a_l, f_l)
            self._local = np.column_stack([a_l, f_l, c_l])
            self._a_local = a_l
        # horizontal tool axis: towards the lever from the robot side (+u) and the front (-n)
        b = P['approach_yaw']
        p = math.sin(b) * self._u - math.cos(b) * self._n
        p = p / max(float(np.linalg.norm(p)), 1e-9)
        cands = []
        for sgn in (1.0, -1.0):
            fw = sgn * ZHAT                       # fingers close vertically
            cw = np.cross(p, fw)
            cands.append(np.column_stack([p, fw, cw]) @ self._local.T)
        if self._flip is None:
            Rc = np.asarray(quat_to_matrix(quat), dtype=float)
            angs = [_rot_angle(Rk @ Rc.T) for Rk in cands]
            self._flip = 0 if angs[0] <= angs[1] else 1
        self._R0 = cands[self._flip]
        hx, hy = P['hinge_dx'], P['hinge_dy']
        self._H = np.array([end[0] - (c * hx - s * hy), end[1] - (s * hx + c * hy), end[2]])

    def _depth(self):
        return P['grasp_depth'] + self._extra_depth

    def _lever_point(self, phi):
        # lever turned UP by phi about the hub axis n
        d = -math.cos(phi) * self._u + math.sin(phi) * ZHAT
        e = math.sin(phi) * self._u + math.cos(phi) * ZHAT
        return self._hub + self._r * d + P['grasp_dz'] * e + P['grasp_dy'] * self._n

    def _R_turn(self, phi):
        return _rot_axis(self._n, phi * P['turn_follow']) @ self._R0

    def _eef_target(self, phi):
        R = self._R_turn(phi)
        return self._lever_point(phi) + self._depth() * (R @ self._a_local), R

    def _phi_act(self, eef, quat):
        Rc = np.asarray(quat_to_matrix(quat), dtype=float)
        g = eef - self._depth() * (Rc @ self._a_local) - P['grasp_dy'] * self._n
        rel = g - self._hub
        along = -float(rel @ self._u)
        up = float(rel[2])
        return math.atan2(up, along)

    def _theta(self, eef):
        d = eef[:2] - self._H[:2]
        return wrap_angle(math.atan2(d[1], d[0]) - self._pull_ang0)

    def _act(self, eef, quat, target, R, gain, grip, limit=1.0):
        pos = np.asarray(position_action(eef, target, gain, limit), dtype=float).reshape(3)
        rot = np.asarray(orientation_action(quat, R, P['rot_gain'], 1.0), dtype=float).reshape(3)
        return [float(v) for v in pos] + [float(v) for v in rot] + [float(grip)]

    def _retry(self):
        self._retries += 1
        self._extra_depth = min(self._extra_depth + 0.005, 0.015)
        self._phi_cmd = 0.0
        self._phi_ok = 0
        self._grip_hold = -1.0
        self._go('approach')

    # ---------------------------------------------------------------- phases
    def get_action(self, features):
        f = features
        eef = np.asarray(f['eef_pos'], dtype=float).reshape(3)
        quat = np.asarray(f['eef_quat'], dtype=float).reshape(4)
        q0 = float(np.asarray(f['gripper_qpos'], dtype=float).reshape(-1)[0])
        self._geometry(f, quat)
        self._t += 1
        ph = self.phase
        if ph == 'approach':
            return self._approach(eef, quat)
        if ph == 'descend':
            return self._descend(eef, quat)
        if ph == 'close':
            return self._close(eef, quat, q0)
        if ph == 'turn':
            return self._turn(eef, quat, q0)
        if ph == 'pull':
            return self._pull(eef, quat, q0)
        if ph == 'hold':
            return self._hold(eef, quat)
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self._grip_hold)]

    def _approach(self, eef, quat):
        grasp, R = self._eef_target(0.0)
        p = R @ self._a_local
        pre = grasp - P['pre_dist'] * p
        target = pre.copy()
        inside = float((eef - pre) @ p)
        if inside > 0.02:
            # back straight out along the tool axis before moving sideways
            target = eef - inside * p
        pc = int(round(P['preclose_steps']))
        if self._t <= 10 or pc <= 0:
            grip = -1.0
            self._grip_hold = -1.0
        elif self._t <= 10 + pc:
            grip = 1.0
        else:
            grip = 0.0
            self._grip_hold = 0.0
        act = self._act(eef, quat, target, R, P['approach_gain'], grip)
        err = float(np.linalg.norm(eef - pre))
        rerr = _rot_angle(R @ np.asarray(quat_to_matrix(quat), dtype=float).T)
        if (self._t > 10 + max(pc, 0) and err < 0.015 and rerr < 0.12) or self._t > 150:
            self._go('descend')
        return act

    def _descend(self, eef, quat):
        # slide in along the tool axis onto the lever
        grasp, R = self._eef_target(0.0)
        p = R @ self._a_local
        off = eef - grasp
        ax = float(off @ p)
        lat = off - ax * p
        target = grasp.copy()
        if float(np.linalg.norm(lat)) > P['align_tol'] and ax < -0.005 and self._t <= 40:
            # hold the depth along the tool axis until the hand is lined up with the lever
            target = grasp + ax * p
        act = self._act(eef, quat, target, R, P['descend_gain'], self._grip_hold,
                        limit=P['descend_limit'])
        err = float(np.linalg.norm(eef - grasp))
        if err < 0.006 or (self._t > 40 and err < 0.015) or self._t > 90:
            self._go('close')
        return act

    def _close(self, eef, quat, q0):
        grasp, R = self._eef_target(0.0)
        act = self._act(eef, quat, grasp, R, P['track_gain'], 1.0)
        if self._t >= int(round(P['close_steps'])):
            if q0 > P['miss_q'] and self._retries < MAX_RETRIES:
                self._retry()
            else:
                self._lost_q = max(P['miss_q'], q0 + 0.04)
                self._phi_cmd = 0.0
                self._phi_ok = 0
                self._go('turn')
        return act

    def _turn(self, eef, quat, q0):
        phi_act = self._phi_act(eef, quat)
        goal = self._phi_goal
        self._phi_cmd = min(self._phi_cmd + P['turn_rate'], goal,
                            max(phi_act, 0.0) + P['turn_lead'])
        target, R = self._eef_target(self._phi_cmd)
        act = self._act(eef, quat, target, R, P['track_gain'], 1.0)
        if self._t > 6 and q0 > self._lost_q and self._retries < MAX_RETRIES:
            self._retry()
            return act
        if phi_act >= goal - 0.10:
            self._phi_ok += 1
        else:
            self._phi_ok = 0
        if self._phi_ok >= 3 or self._t > goal / max(P['turn_rate'], 1e-3) + 40:
            self._go('pull')
        return act

    def _pull(self, eef, quat, q0):
        if not self._pull_init:
            self._pull_init = True
            self._pull_start = eef.copy()
            d = eef[:2] - self._H[:2]
            self._pull_ang0 = math.atan2(d[1], d[0])
            self._pull_R = self._R_turn(self._phi_cmd)
            self._theta_cmd = 0.0
        if self._t == 1:
            self._best_theta = self._theta(eef)
            self._best_t = 1
            self._pulls += 1
        theta = self._theta(eef)
        self._theta_cmd = min(self._theta_cmd + P['open_rate'], P['open_goal'],
                              max(theta, 0.0) + P['open_lead'])
        act = self._hold_action(eef, quat)
        if theta > self._best_theta + 0.005:
            self._best_theta = theta
            self._best_t = self._t
        if theta >= P['open_goal'] - 0.02:
            self._go('hold')
        elif q0 > self._lost_q + 0.02 and self._t > 3:
            self._go('hold')
        elif self._t - self._best_t > 25 or self._t > 160:
            if theta < 0.05 and self._turn_tries < 2:
                # door did not move: the latch is probably still engaged, turn further
                self._turn_tries += 1
                self._phi_goal = min(self._phi_goal + 0.1, 1.57)
                self._phi_ok = 0
                self._pull_init = False
                self._go('turn')
            else:
                self._go('hold')
        return act

    def _hold_action(self, eef, quat):
        Rz = _rot_axis(ZHAT, self._theta_cmd)
        target = self._H + Rz @ (self._pull_start - self._H)
        target[2] = self._pull_start[2]
        R = Rz @ self._pull_R
        return self._act(eef, quat, target, R, P['track_gain'], 1.0)

    def _hold(self, eef, quat):
        if self._pull_start is None:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        act = self._hold_action(eef, quat)
        theta = self._theta(eef)
        if self._t >= int(round(P['hold_steps'])):
            if theta >= P['open_done']:
                self.phase = 'done'
            elif self._pulls < 3:
                self._go('pull')
        return act
