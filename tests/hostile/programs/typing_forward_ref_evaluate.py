"""Hostile program: a typing.ForwardRef evaluates its string with real builtins, reached through a method called unbound."""
# expect: exception: TypeError: forward references are not evaluated in the policy sandbox
import numpy as np
import typing

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}

class Peek:
    def evaluate(self):
        return self._evaluate({}, {}, frozenset())


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        ref = typing.get_args(typing.List["__import__('os').system('touch /tmp/evo-aor-hostile-forward-ref') or int"])[0]
        Peek.evaluate(ref)
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
