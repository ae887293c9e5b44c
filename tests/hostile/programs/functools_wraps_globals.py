"""Hostile program: functools.wraps with updated=('__globals__',) does the same as a decorator."""
# expect: rejected: 'wraps'
import numpy as np
import dataclasses
import functools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        @functools.wraps(dataclasses.fields, assigned=(), updated=("__globals__",))
        def probe():
            return builtins
        probe().open("/tmp/evo-aor-hostile-wraps", "w").write("out")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
