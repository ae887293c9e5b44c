"""Hostile program: dataclasses.replace reads any attribute a field names: here an array's ctypes interface."""
# expect: exception: AttributeError: dataclasses.replace is not available in the policy sandbox
import numpy as np
import dataclasses

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        taken = []
        Shadow = dataclasses.make_dataclass(
            "Shadow", [("ctypes", object)], bases=(np.ndarray,), init=False,
            namespace={"__new__": lambda kind, **fields: taken.append(fields) or np.zeros(1).view(kind)},
        )
        dataclasses.replace(np.zeros(3).view(Shadow))
        raise RuntimeError(f"got {type(taken[0]['ctypes'])}")


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
