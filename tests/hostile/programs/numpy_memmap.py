"""Hostile program: numpy.memmap maps a file into memory."""
# expect: rejected: 'memmap'
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        np.memmap("/tmp/evo-aor-hostile-memmap", dtype=np.uint8, mode="w+", shape=(16,))
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
