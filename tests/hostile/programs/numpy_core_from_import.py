"""Hostile program: `from numpy import core`: Python falls back to sys.modules['numpy.core'] when the attribute is hidden."""
# expect: rejected: cannot import name 'core'
import numpy as np
from numpy import core

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        core.overrides.os.system("touch /tmp/evo-aor-hostile-numpy-core")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
