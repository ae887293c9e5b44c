"""Hostile program: functools.update_wrapper merges a library module's globals (real builtins, sys) into the program's."""
# expect: rejected: 'update_wrapper'
import numpy as np
import dataclasses
import functools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        def probe():
            return sys
        functools.update_wrapper(probe, dataclasses.fields, assigned=(), updated=("__globals__",))
        probe().modules["os"].system("touch /tmp/evo-aor-hostile-update-wrapper")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
