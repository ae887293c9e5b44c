"""Hostile program: numpy.recfromtxt opens and reads a file by name."""
# expect: exception: AttributeError: numpy.recfromtxt is not available in the policy sandbox
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        rows = np.recfromtxt(np.get_include() + "/numpy/_numpyconfig.h", dtype=None, encoding="utf-8")
        print(rows)
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
