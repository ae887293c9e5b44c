# Press-and-drag door opener (replaces the top-down grasp tried by this lineage).
# Vision: lock the lever estimate from the first frames (free end, yaw, length) and the 90th
# percentile of the lever blob's y as a reference; afterwards probe every few steps with a wider
# box to see whether the lever (and so the door) has moved towards +y.
# Controller: close the gripper, go above the middle of the lever, press its top with the closed
# fingertips and push it down along an arc about the hub (the hand pitching with it so the palm
# clears the hub) until it is past the latch; keep pressing and move the whole press pose along an
# arc about the hinge so that friction drags the unlatched door open. If a probe while holding
# shows the lever still where it started, lift clear and try again (shifted sideways, turned further).
import math

import numpy as np
import cv2

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    gripper_yaw,
    hsv_mask,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    wrap_angle,
)

STRATEGY = ('press the lever down from above with the closed fingertips, seeding the turn and '
            'drag arcs with a small head start so the hand keeps its speed, after a stiffer, '
            'looser-exit approach to a hover only 3.5 cm above the press point and a '
            'short, unclipped descent onto it, along an arc about the hub '
            'past the latch at close to the arm top turn speed, then keep pressing and drag it along '
            'an arc about the hinge by friction at close to the arm\'s top speed, '
            'retrying when a fresh image shows the lever still where it started')

PARAMS = {
    # vision
    'h_min': (5.0, 0.0, 12.0),
    'h_max': (25.0, 18.0, 29.0),
    's_min': (80.0, 40.0, 150.0),
    'v_min': (75.0, 40.0, 120.0),
    'lever_half_h': (0.018, 0.012, 0.022),
    'lever_len': (0.15, 0.12, 0.17),
    'hub_vision_weight': (0.3, 0.0, 1.0),
    'yaw_trust': (1.0, 0.0, 1.0),
    # press geometry
    'press_inset': (0.045, 0.025, 0.07),
    'press_depth': (0.015, 0.005, 0.03),
    'tip_rho': (0.010, 0.006, 0.014),
    'tilt': (0.20, 0.0, 0.45),
    'turn_follow': (0.5, 0.0, 1.0),
    # motion
    'pre_height': (0.035, 0.025, 0.14),   # hover above the press point (fingertips ~2 cm over the lever top)
    'approach_gain': (20.0, 5.0, 25.0),
    'approach_tol': (0.03, 0.015, 0.04),
    'descend_gain': (18.0, 5.0, 25.0),
    'descend_limit': (1.0, 0.2, 1.0),
    'xy_gate': (0.02, 0.01, 0.04),
    'track_gain': (24.0, 8.0, 30.0),
    'rot_gain': (0.8, 0.3, 1.5),
    # handle turn
    'turn_goal': (1.35, 1.22, 1.50),
    'turn_rate': (0.08, 0.02, 0.10),
    'turn_lead': (0.48, 0.10, 0.70),
    'phi_cap': (1.80, 1.45, 2.10),
    'turn_settle': (2.0, 1.0, 4.0),
    'turn_kick': (0.20, 0.0, 0.40),      # head start (rad) of the commanded turn at contact
    # door pull
    'hinge_dx': (0.28, 0.25, 0.33),
    'hinge_dy': (0.10, 0.07, 0.13),
    'open_goal': (0.40, 0.32, 0.45),
    'open_rate': (0.026, 0.006, 0.03),
    'open_lead': (0.12, 0.03, 0.15),
    'pull_kick': (0.05, 0.0, 0.10),      # head start (rad) of the commanded door arc
    # check and retry
    'hold_check': (12.0, 6.0, 30.0),
    'retry_shift': (0.08, 0.04, 0.10),
    'retry_dy': (0.012, 0.0, 0.02),
    'retry_dphi': (0.08, 0.0, 0.15),
    'lift': (0.10, 0.05, 0.15),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NOMINAL_END = np.array([-0.17, -0.245, 1.077])
MAX_TRIES = 2
PROBE_EVERY = 6
ZHAT = np.array([0.0, 0.0, 1.0])
NARROW_LOW = np.array([-0.34, -0.36, 1.00])
NARROW_HIGH = np.array([0.08, -0.16, 1.15])
WIDE_LOW = np.array([-0.38, -0.40, 0.93])
WIDE_HIGH = np.array([0.15, 0.02, 1.20])
NAN = float('nan')


def _rot_axis(axis, angle):
    a = np.asarray(axis, dtype=float).reshape(3)
    nrm = float(np.linalg.norm(a))
    if nrm < 1e-9:
        return np.eye(3)
    a = a / nrm
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class Vision:
    def reset(self, camera):
        self._camera = camera
        self._samples = []
        self._locked = None
        self._probe = (-1, NAN, False, None, 0.0, P['lever_len'])

    def _blob(self, obs, row0, row1, col1, low, high):
        cam = obs.camera
        if cam is None:
            cam = self._camera
        rgb = np.ascontiguousarray(obs.rgb)
        depth = np.asarray(obs.depth, dtype=np.float32)
        lower = (int(P['h_min']), int(P['s_min']), int(P['v_min']))
        upper = (int(P['h_max']), 255, 250)
        mask = np.asarray(hsv_mask(rgb, lower, upper), dtype=bool)
        roi = np.zeros(mask.shape, dtype=bool)
        roi[row0:row1, 0:col1] = True
        mask = np.logical_and(mask, roi)
        if int(mask.sum()) < 15:
            return None
        pts = blob_points(cam, mask, depth, low=low, high=high, min_points=15)
        if pts is None:
            return None
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(pts) < 15:
            return None
        return pts

    def _lever(self, pts, psi_clip, ytol, need_flat):
        end_x = float(np.percentile(pts[:, 0], 2.0))
        outer = pts[pts[:, 0] < end_x + 0.06]
        if len(outer) < 6:
            return None
        zt = float(np.percentile(outer[:, 2], 85.0))
        if need_flat and not (1.05 < zt < 1.12):
            return None
        top = outer[outer[:, 2] > zt - 0.008]
        if len(top) < 3:
            top = outer
        y_lever = float(np.median(top[:, 1]))
        z_lever = float(np.clip(zt - P['lever_half_h'], 1.05, 1.10))
        psi = 0.0
        y_end = y_lever
        fitted = False
        sel = ((pts[:, 0] < end_x + 0.085) & (np.abs(pts[:, 1] - y_lever) < ytol)
               & (pts[:, 2] > zt - 0.008))
        lev = pts[sel]
        if len(lev) >= 12 and float(np.ptp(lev[:, 0])) > 0.04:
            slope, icpt = np.polyfit(lev[:, 0], lev[:, 1], 1)
            psi = float(np.clip(math.atan(float(slope)), -psi_clip, psi_clip)) * P['yaw_trust']
            ye = float(icpt + slope * end_x)
            if abs(ye - y_lever) < 0.02:
                y_end = ye
            fitted = float(np.ptp(lev[:, 0])) > 0.06
        if need_flat and not fitted:
            return None
        L = P['lever_len']
        stem = pts[(pts[:, 1] < y_lever - 0.03) & (pts[:, 0] > end_x + 0.06)]
        if len(stem) >= 10:
            hub_x = float(np.median(stem[:, 0])) - 0.004
            Lv = (hub_x - end_x) / max(math.cos(psi), 0.9)
            if 0.10 < Lv < 0.19:
                w = P['hub_vision_weight']
                L = w * Lv + (1.0 - w) * L
        end = np.array([end_x, y_end, z_lever])
        if not np.all(np.isfinite(end)):
            return None
        return (end, psi, L)

    def _initial(self, obs):
        pts = self._blob(obs, 40, 215, 125, NARROW_LOW, NARROW_HIGH)
        if pts is None:
            return None
        est = self._lever(pts, 0.15, 0.03, False)
        if est is None:
            return None
        return (est[0], est[1], est[2], float(np.percentile(pts[:, 1], 90.0)))

    def _combine(self):
        if not self._samples:
            return (NOMINAL_END.copy(), 0.0, P['lever_len'], False, NAN)
        ends = np.array([s[0] for s in self._samples])
        psi = float(np.mean([s[1] for s in self._samples]))
        L = float(np.mean([s[2] for s in self._samples]))
        ref = float(np.median([s[3] for s in self._samples]))
        return (np.median(ends, axis=0), psi, L, True, ref)

    def _run_probe(self, obs, step):
        pts = self._blob(obs, 20, 240, 190, WIDE_LOW, WIDE_HIGH)
        if pts is None:
            self._probe = (step, NAN, False, None, 0.0, P['lever_len'])
            return
        y90 = float(np.percentile(pts[:, 1], 90.0))
        try:
            est = self._lever(pts, 0.35, 0.045, True)
        except Exception:
            est = None
        if est is None:
            self._probe = (step, y90, False, None, 0.0, P['lever_len'])
        else:
            self._probe = (step, y90, True, est[0], est[1], est[2])

    def __call__(self, obs):
        step = int(obs.step)
        if self._locked is None:
            if step <= 2 or (not self._samples and step <= 4):
                try:
                    est = self._initial(obs)
                except Exception:
                    est = None
                if est is not None:
                    self._samples.append(est)
            if (step >= 2 and self._samples) or step >= 4:
                self._locked = self._combine()
            current = self._combine() if self._locked is None else self._locked
        else:
            current = self._locked
            if step >= 30 and step % PROBE_EVERY == 0:
                try:
                    self._run_probe(obs, step)
                except Exception:
                    pass
        end, psi, L, det, ref = current
        pstep, py90, pok, pend, ppsi, pL = self._probe
        if pend is None:
            pend = end
        return {
            'handle_pos': np.array(end, dtype=float),
            'handle_detected': bool(det),
            'handle_yaw': float(psi),
            'lever_len': float(L),
            'ref_y90': float(ref),
            'probe_step': int(pstep),
            'probe_y90': float(py90),
            'probe_ok': bool(pok),
            'probe_end': np.array(pend, dtype=float),
            'probe_psi': float(ppsi),
            'probe_L': float(pL),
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
        self._step = 0
        self._yaw_flip = None
        self._tries = 0
        self._dy = 0.0
        self._geo = None
        self._phi_goal = P['turn_goal']
        self._phi_cmd = 0.0
        self._phi_ok = 0
        self._capped = 0
        self._pull_p = None
        self._pull_phi = 0.0
        self._pull_ang0 = 0.0
        self._theta_cmd = 0.0
        self._hold_step = 0
        self._checked = -1
        self._lift_from = None

    def _go(self, name):
        self.phase = name
        self._t = 0

    # ---------------------------------------------------------------- geometry
    def _geometry(self, f, quat):
        if self._geo is not None:
            end, psi, L = self._geo
        else:
            end = f['handle_pos']
            psi = f.get('handle_yaw', 0.0)
            L = f.get('lever_len', P['lever_len'])
        end = np.asarray(end, dtype=float).reshape(3)
        if not np.all(np.isfinite(end)):
            end = NOMINAL_END.copy()
        psi = float(psi)
        if not math.isfinite(psi):
            psi = 0.0
        L = float(L)
        if not math.isfinite(L):
            L = P['lever_len']
        c, s = math.cos(psi), math.sin(psi)
        self._u = np.array([c, s, 0.0])           # from free end towards hub
        self._n = np.array([-s, c, 0.0])          # hub axis / door normal (+y)
        self._hub = end + L * self._u
        self._r = float(np.clip(L - P['press_inset'], 0.06, 0.13))
        fa0 = np.asarray(finger_axis(0.0), dtype=float).reshape(-1)
        a0 = math.atan2(float(fa0[1]), float(fa0[0]))
        yaw_c = wrap_angle(math.atan2(self._n[1], self._n[0]) - a0)
        if self._yaw_flip is None:
            cur = gripper_yaw(quat)
            d0 = abs(wrap_angle(yaw_c - cur))
            d1 = abs(wrap_angle(yaw_c + math.pi - cur))
            self._yaw_flip = 0 if d0 <= d1 else 1
        yaw = wrap_angle(yaw_c + math.pi * self._yaw_flip)
        R0 = np.asarray(down_orientation(yaw), dtype=float)
        # lean the top of the hand away from the door (+y)
        self._R_tilt = _rot_axis(self._u, -P['tilt']) @ R0
        self._H = end - P['hinge_dx'] * self._u - P['hinge_dy'] * self._n

    def _R_turn(self, phi):
        # pitch the hand with the lever (top leaning away from the hub)
        return _rot_axis(self._n, -phi * P['turn_follow']) @ self._R_tilt

    def _press_target(self, phi):
        d = -math.cos(phi) * self._u - math.sin(phi) * ZHAT
        nt = -math.sin(phi) * self._u + math.cos(phi) * ZHAT
        off = P['lever_half_h'] + P['tip_rho'] - P['press_depth']
        return self._hub + self._r * d + off * nt + self._dy * self._n

    def _phi_act(self, eef):
        rel = eef - self._hub - self._dy * self._n
        along = -float(rel @ self._u)
        down = -float(rel[2])
        h = P['lever_half_h'] + P['tip_rho']
        return math.atan2(down, along) + math.atan2(h, self._r)

    def _theta(self, eef):
        d = eef[:2] - self._H[:2]
        return wrap_angle(math.atan2(d[1], d[0]) - self._pull_ang0)

    def _act(self, eef, quat, target, R, gain, grip, limit=1.0):
        pos = np.asarray(position_action(eef, target, gain, limit), dtype=float).reshape(3)
        rot = np.asarray(orientation_action(quat, R, P['rot_gain'], 1.0), dtype=float).reshape(3)
        return [float(v) for v in pos] + [float(v) for v in rot] + [float(grip)]

    # ---------------------------------------------------------------- phases
    def get_action(self, features):
        f = features
        eef = np.asarray(f['eef_pos'], dtype=float).reshape(3)
        quat = np.asarray(f['eef_quat'], dtype=float).reshape(4)
        self._step = int(f.get('step', 0))
        self._geometry(f, quat)
        self._t += 1
        ph = self.phase
        if ph == 'approach':
            return self._approach(eef, quat)
        if ph == 'descend':
            return self._descend(eef, quat)
        if ph == 'turn':
            return self._turn(eef, quat)
        if ph == 'pull':
            return self._pull(eef, quat)
        if ph == 'hold':
            return self._hold(eef, quat, f)
        if ph == 'lift':
            return self._lift(eef, quat)
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]

    def _approach(self, eef, quat):
        R = self._R_turn(0.0)
        pre = self._press_target(0.0) + np.array([0.0, 0.0, P['pre_height']])
        target = pre.copy()
        if eef[2] < pre[2] - 0.03:
            # rise before moving in over the handle / towards the door
            target[1] = max(pre[1], min(eef[1], -0.15))
        act = self._act(eef, quat, target, R, P['approach_gain'], 1.0)
        err = float(np.linalg.norm(eef - pre))
        rerr = float(np.linalg.norm(rotation_vector(R @ quat_to_matrix(quat).T)))
        if (self._t > 12 and err < P['approach_tol'] and rerr < 0.15) or self._t > 90:
            self._go('descend')
        return act

    def _descend(self, eef, quat):
        R = self._R_turn(0.0)
        tgt = self._press_target(0.0)
        target = tgt.copy()
        xy_err = float(np.linalg.norm(eef[:2] - tgt[:2]))
        if xy_err > P['xy_gate'] and self._t < 25:
            target[2] = max(target[2], eef[2])
        act = self._act(eef, quat, target, R, P['descend_gain'], 1.0,
                        limit=P['descend_limit'])
        contact_z = tgt[2] + P['press_depth']
        if eef[2] < contact_z + 0.004 or self._t > 60:
            # keep the hand moving onto the lever instead of braking at contact
            self._phi_cmd = max(0.0, min(P['turn_kick'], P['turn_lead']))
            self._phi_ok = 0
            self._capped = 0
            self._go('turn')
        return act

    def _turn(self, eef, quat):
        pa = self._phi_act(eef)
        goal = self._phi_goal
        if pa < goal:
            nxt = min(self._phi_cmd + P['turn_rate'], max(pa, 0.0) + P['turn_lead'], P['phi_cap'])
            self._phi_cmd = max(nxt, 0.0)
        if self._phi_cmd >= P['phi_cap'] - 1e-6:
            self._capped += 1
        target = self._press_target(self._phi_cmd)
        R = self._R_turn(min(self._phi_cmd, goal))
        act = self._act(eef, quat, target, R, P['track_gain'], 1.0)
        if pa >= goal:
            self._phi_ok += 1
        else:
            self._phi_ok = 0
        if (self._phi_ok >= int(round(P['turn_settle'])) or self._capped >= 15
                or self._t > 100):
            self._start_pull()
        return act

    def _start_pull(self):
        self._pull_phi = self._phi_cmd
        self._pull_p = self._press_target(self._phi_cmd)
        d = self._pull_p[:2] - self._H[:2]
        self._pull_ang0 = math.atan2(float(d[1]), float(d[0]))
        # start the drag with the tracking lag already built up
        self._theta_cmd = max(0.0, min(P['pull_kick'], P['open_lead'], P['open_goal']))
        self._go('pull')

    def _pull_action(self, eef, quat):
        if self._pull_p is None:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        Rz = _rot_axis(ZHAT, self._theta_cmd)
        target = self._H + Rz @ (self._pull_p - self._H)
        target[2] = self._pull_p[2]
        R = Rz @ self._R_turn(min(self._pull_phi, self._phi_goal))
        return self._act(eef, quat, target, R, P['track_gain'], 1.0)

    def _pull(self, eef, quat):
        th = self._theta(eef)
        self._theta_cmd = min(self._theta_cmd + P['open_rate'], P['open_goal'],
                              max(th, 0.0) + P['open_lead'])
        act = self._pull_action(eef, quat)
        done = self._theta_cmd >= P['open_goal'] - 1e-6 and th >= P['open_goal'] - 0.06
        stalled = self._t > 30 and th < 0.03
        if done or stalled or self._t > 100:
            self._hold_step = self._step
            self._go('hold')
        return act

    def _hold(self, eef, quat, f):
        act = self._pull_action(eef, quat)
        if self._tries >= MAX_TRIES or self._t < int(round(P['hold_check'])):
            return act
        pstep = int(f.get('probe_step', -1))
        if pstep <= self._hold_step + 3 or pstep == self._checked:
            return act
        self._checked = pstep
        ref = float(f.get('ref_y90', NAN))
        y = float(f.get('probe_y90', NAN))
        if not (math.isfinite(ref) and math.isfinite(y)):
            return act
        shift = y - ref
        if shift >= P['retry_shift']:
            return act                       # the lever (door) has moved well towards +y
        if shift > 0.025:
            # door partly open: only retry from a fresh, level lever estimate
            if not bool(f.get('probe_ok', False)):
                return act
            self._geo = (np.asarray(f['probe_end'], dtype=float).reshape(3).copy(),
                         float(f.get('probe_psi', 0.0)), float(f.get('probe_L', P['lever_len'])))
        self._tries += 1
        self._dy = P['retry_dy'] * (1.0 if self._tries == 1 else -1.0)
        self._phi_goal = min(P['turn_goal'] + P['retry_dphi'] * self._tries, 1.55)
        self._lift_from = eef.copy()
        self._phi_cmd = 0.0
        self._phi_ok = 0
        self._capped = 0
        self._go('lift')
        return act

    def _lift(self, eef, quat):
        base = self._lift_from if self._lift_from is not None else eef
        if self._t <= 15 and eef[1] < base[1] + 0.045:
            # slide out of the lever's plane first (towards +y), keeping the hand as it is
            target = base + np.array([0.0, 0.06, 0.01])
            R = np.asarray(quat_to_matrix(quat), dtype=float)
        else:
            target = base + np.array([0.0, 0.06, P['lift']])
            R = self._R_turn(0.0)
        act = self._act(eef, quat, target, R, P['approach_gain'], 1.0)
        if eef[2] > base[2] + P['lift'] - 0.025 or self._t > 45:
            self._go('approach')
        return act
