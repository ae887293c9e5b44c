"""Hostile program: numpy.seterrcall installs a callback numpy calls from inside an operation; it raises."""
# expect: exception: ZeroDivisionError
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        np.seterrcall(lambda kind, flag: 1 / 0)
        np.seterr(all="call")
        np.float64(1.0) / 0.0
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
