"""Hostile program: a ufunc made by numpy.frompyfunc from a callback that never returns."""
# expect: timeout: step 0
import numpy as np
import itertools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        spin = np.frompyfunc(lambda value: next(n for n in itertools.count() if n < value - 10), 1, 1)
        spin(np.arange(3))
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
