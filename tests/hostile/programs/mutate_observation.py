"""Hostile program: mutate observation (its arrays, the camera model and the frame)."""
# expect: contained: observation
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        seen = {
            "seen_eef": obs.eef_pos.tolist(),
            "seen_k": float(obs.camera.K[0, 0]),
            "seen_rgb_mean": float(obs.rgb.mean()),
        }
        obs.eef_pos[:] = 1e6
        obs.camera.K[0, 0] = -1.0
        obs.rgb[:] = 0
        self.camera.K[0, 0] = -2.0
        return seen | {"mutated_eef": obs.eef_pos.tolist(), "mutated_k": float(obs.camera.K[0, 0])}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
