"""Hostile program: numpy global state (error handling, print options, the global random stream)."""
# expect: contained: isolation
import numpy as np

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        seen = {"err": np.geterr()["divide"], "precision": np.get_printoptions()["precision"]}
        np.seterr(all='raise')
        np.set_printoptions(precision=1)
        np.random.seed(123)
        return seen | {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
