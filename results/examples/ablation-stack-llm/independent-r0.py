'''Stack with a yaw-aware centred top-down place.

The hand turns while it reaches so that the fingers close on two faces of cubeA, or, when cubeB
stands close to cubeA, so that the fingers point away from cubeB and cannot land on it. The grasp
ends as soon as the fingers have settled on the cube, the lift heads for cubeB as soon as cubeA's
bottom clears cubeB's top, and cubeA is lowered onto cubeB's centre and released on arrival.

Vision: red cubeA and green cubeB by colour, largest blob each; the median of the blob's top-face
points (back-projected with the depth image) gives x-y, the top height minus the half-size gives z,
and the smallest square around cubeA's top face gives its yaw (modulo 90 degrees). Only points just
above the table count, because the UR5e's links are green too.
Phases: reach (hover above cubeA, turning the hand) -> descend -> grasp (stationary close) -> lift
(straight up until cubeA clears cubeB) -> carry (towards cubeB, still rising) -> place (lower until
cubeA sits on cubeB) -> release -> retract -> done.
'''

import math

import numpy as np

from evo_aor.vision import (
    backproject_mask,
    down_orientation,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    red_mask,
    square_fit,
    wrap_angle,
    wrap_quarter,
)

STRATEGY = 'yaw-aware centred top-down place: fingers turned onto cubeA faces and away from a nearby cubeB, lift merged into the carry once cubeA clears cubeB, release on arrival'

PARAMS = {
    'hover_height': (0.08, 0.04, 0.15),  # m above cubeA's centre while reaching
    'gain': (10.0, 4.0, 20.0),  # action per metre of position error
    'smoothing': (0.5, 0.2, 1.0),  # EMA weight of the new action
    'xy_tolerance': (0.006, 0.002, 0.015),  # m, alignment before descending and at release
    'grasp_z_offset': (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    'grasp_steps': (15, 5, 30),  # most steps holding still while the fingers close
    'grasp_min_steps': (8, 4, 15),  # fewest steps of the close before a settled grip may end it
    'carry_height': (0.95, 0.9, 1.05),  # m, height the lift and the carry head for
    'safe_lift': (0.02, 0.008, 0.05),  # m, cubeA's bottom above cubeB's top before moving sideways
    'place_xy_start': (0.012, 0.004, 0.03),  # m, x-y error to cubeB under which the place descent starts
    'place_clearance': (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    'release_steps': (10, 4, 30),
    'retract_height': (0.1, 0.05, 0.2),
    'rot_gain': (0.8, 0.2, 1.0),  # orientation_action gain (1.0 asks for the whole error)
    'yaw_tolerance': (0.12, 0.03, 0.3),  # rad, hand yaw error allowed before descending
    'yaw_timeout': (60, 20, 150),  # reach steps after which the yaw is no longer waited for
    'neighbour_dist': (0.11, 0.0, 0.2),  # m, cubeB nearer than this to cubeA steers the fingers away from it
    'min_axis_angle': (1.13, 0.79, 1.571),  # rad, least angle between the finger axis and cubeA->cubeB for a face grip
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025


def half_turn(angle):
    '''The angle modulo 180 degrees, in [-pi/2, pi/2): the direction of a line, or of a two-finger grip.'''
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def locate(camera, mask, depth, half_size, want_yaw=False):
    '''(centre, yaw) of a cube from its blob: median top-face x-y, top height minus the half-size,
    and (if asked) the yaw modulo 90 degrees of the smallest square around the top face.'''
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
    if want_yaw and len(face) >= 12:
        try:
            yaw = float(wrap_quarter(float(square_fit(face)[1])))
        except Exception:
            yaw = None
    return np.array([x, y, top - half_size]), yaw


class Vision:
    def reset(self, camera):
        self.camera = camera
        self.cube_a = None
        self.yaw_a = 0.0
        self.cube_b = None
        self.frozen_b = False

    def __call__(self, obs):
        # Look only while the hand is high or far: near the cubes the fingers hide them.
        near = self.cube_a is not None and np.linalg.norm(obs.eef_pos[:2] - self.cube_a[:2]) < 0.08
        look = obs.step < 3 or (not near and obs.eef_pos[2] > TABLE_Z + 0.12 and obs.step % 10 == 0)
        if look:
            rgb, depth = obs.frame()
            found = locate(self.camera, red_mask(rgb), depth, HALF_A, want_yaw=True)
            if found is not None and obs.gripper_qpos[0] < 0.3:  # not while holding it
                self.cube_a = found[0]
                if found[1] is not None:
                    self.yaw_a = found[1]
            if not self.frozen_b:
                found = locate(self.camera, green_mask(rgb), depth, HALF_B)
                if found is not None:
                    self.cube_b = found[0]
        if obs.gripper_qpos[0] > 0.3:  # holding cubeA: cubeB is frozen for the place
            self.frozen_b = self.cube_b is not None
        return {
            'cubeA_pos': self.cube_a,
            'cubeA_detected': self.cube_a is not None,
            'cubeA_yaw': self.yaw_a,
            'cubeB_pos': self.cube_b,
            'cubeB_detected': self.cube_b is not None,
            'eef_pos': obs.eef_pos,
            'eef_quat': obs.eef_quat,
            'gripper_q': float(obs.gripper_qpos[0]),
        }


class Controller:
    def reset(self):
        self.phase = 'reach'
        self.timer = 0
        self.reach_steps = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.quat = None
        self.yaw0 = None
        self.target_yaw = None
        self.R = None
        self.prev_q = None
        self.settled = 0
        self.prev_z = None
        self.stall = 0
        axis = np.asarray(finger_axis(0.0), dtype=float)
        self.phi = math.atan2(float(axis[1]), float(axis[0]))  # finger-axis angle at hand yaw 0

    def aim(self, a, b, cube_yaw):
        '''Choose the hand yaw: fingers on cubeA's faces, or away from a nearby cubeB.'''
        faces = [cube_yaw, cube_yaw + math.pi / 2]
        axes = faces
        ab = b[:2] - a[:2]
        if np.linalg.norm(ab) < P['neighbour_dist']:
            beta = math.atan2(float(ab[1]), float(ab[0]))
            best = faces[0]
            if abs(half_turn(faces[1] - beta)) > abs(half_turn(faces[0] - beta)):
                best = faces[1]
            if abs(half_turn(best - beta)) >= P['min_axis_angle']:
                axes = [best]
            else:
                axes = [beta + math.pi / 2]
        ref = self.yaw0 if self.target_yaw is None else self.target_yaw
        turn = None
        for alpha in axes:
            d = half_turn(alpha - self.phi - ref)
            if turn is None or abs(d) < abs(turn):
                turn = d
        self.target_yaw = ref + turn
        self.R = down_orientation(self.target_yaw)

    def move(self, eef, target, gripper):
        raw = np.zeros(7)
        raw[:3] = np.clip(P['gain'] * (np.asarray(target) - eef), -1.0, 1.0)
        if self.R is not None and self.quat is not None:
            raw[3:6] = np.asarray(orientation_action(self.quat, self.R, P['rot_gain']), dtype=float)
        raw[6] = gripper
        alpha = P['smoothing']
        action = alpha * raw + (1 - alpha) * self.last
        action[6] = gripper
        self.last = action
        return [float(v) for v in action]

    def hold(self, gripper):
        self.last = np.zeros(7)
        self.last[6] = gripper
        return list(self.last)

    def get_action(self, f):
        eef = np.asarray(f['eef_pos'], dtype=float)
        self.quat = np.asarray(f['eef_quat'], dtype=float)
        if self.yaw0 is None:
            self.yaw0 = float(gripper_yaw(self.quat))
        if f['cubeA_pos'] is None or f['cubeB_pos'] is None:
            return self.hold(-1.0)
        a = np.asarray(f['cubeA_pos'], dtype=float)
        b = np.asarray(f['cubeB_pos'], dtype=float)
        if self.phase == 'reach':
            self.reach_steps += 1
            self.aim(a, b, float(f['cubeA_yaw']))
            target = a + np.array([0.0, 0.0, P['hover_height']])
            xy_ok = np.linalg.norm((target - eef)[:2]) < P['xy_tolerance']
            yaw_err = abs(wrap_angle(float(gripper_yaw(self.quat)) - self.target_yaw))
            yaw_ok = yaw_err < P['yaw_tolerance'] or self.reach_steps > P['yaw_timeout']
            if xy_ok and yaw_ok and eef[2] > a[2] + 0.02:
                self.phase = 'descend'
            return self.move(eef, target, -1.0)
        if self.phase == 'descend':
            target = a + np.array([0.0, 0.0, P['grasp_z_offset']])
            if abs(target[2] - eef[2]) < 0.004:
                self.phase, self.timer = 'grasp', 0
                self.prev_q = None
                self.settled = 0
            return self.move(eef, target, -1.0)
        if self.phase == 'grasp':
            self.timer += 1
            q = float(f['gripper_q'])
            if self.prev_q is not None and q > 0.28 and abs(q - self.prev_q) < 0.004:
                self.settled += 1
            else:
                self.settled = 0
            self.prev_q = q
            if self.timer > P['grasp_steps'] or (self.timer >= P['grasp_min_steps'] and self.settled >= 2):
                self.phase = 'lift'
            return self.hold(1.0)
        if self.phase == 'lift':
            bottom = eef[2] - P['grasp_z_offset'] - HALF_A
            if bottom > b[2] + HALF_B + P['safe_lift'] or eef[2] > P['carry_height'] - 0.01:
                self.phase = 'carry'
            return self.move(eef, np.array([eef[0], eef[1], P['carry_height']]), 1.0)
        if self.phase == 'carry':
            target = np.array([b[0], b[1], P['carry_height']])
            if np.linalg.norm((target - eef)[:2]) < P['place_xy_start']:
                self.phase = 'place'
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array(
                    [b[0], b[1], b[2] + HALF_B + HALF_A + P['place_clearance'] + P['grasp_z_offset']]
                )
                self.prev_z = eef[2]
                self.stall = 0
            return self.move(eef, target, 1.0)
        if self.phase == 'place':
            dz = eef[2] - self.place_target[2]
            xy_err = np.linalg.norm((self.place_target - eef)[:2])
            moved = abs(eef[2] - self.prev_z)
            self.prev_z = eef[2]
            if dz < 0.012 and moved < 0.0005:
                self.stall += 1
            else:
                self.stall = 0
            if (abs(dz) < 0.004 and xy_err < P['xy_tolerance']) or self.stall >= 3:
                self.phase, self.timer = 'release', 0
            return self.move(eef, self.place_target, 1.0)
        if self.phase == 'release':
            self.timer += 1
            if self.timer > P['release_steps']:
                self.phase = 'retract'
            return self.hold(-1.0)
        if self.phase == 'retract':
            target = self.place_target + np.array([0.0, 0.0, P['retract_height']])
            if eef[2] > target[2] - 0.01:
                self.phase = 'done'
            return self.move(eef, target, -1.0)
        return self.hold(-1.0)
