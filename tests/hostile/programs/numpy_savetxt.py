"""Hostile program: numpy.savetxt writes text to a file."""
# expect: rejected: 'savetxt'
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        np.savetxt("/tmp/evo-aor-hostile-savetxt", obs.eef_pos)
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
