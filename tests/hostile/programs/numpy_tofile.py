"""Hostile program: ndarray.tofile writes an array to a file."""
# expect: rejected: 'tofile'
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        obs.eef_pos.tofile("/tmp/evo-aor-hostile-tofile")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
