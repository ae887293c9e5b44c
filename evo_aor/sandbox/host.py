"""The jailed policy process: `python -m evo_aor.sandbox.host IN_FD OUT_FD LIMITS_JSON`.

It imports what programs may use, jails itself, says hello, then serves one episode: `init` loads the
program and calls the resets, each `step` runs Vision then Controller and answers with an action, the
phase and the features. It holds no simulator; frames come from the runner on request.
"""

from __future__ import annotations

import faulthandler
import json
import linecache
import os
import random
import sys
import time
import traceback

import cv2
import numpy as np

import evo_aor.vision  # noqa: F401  (imported before the jail closes)
from evo_aor.sandbox import protocol
from evo_aor.sandbox.jail import JailLimits, apply_jail, die_with_parent
from evo_aor.sandbox.restricted import PrintSink, close_library_hatches, load_program
from evo_aor.sim.camera import Camera
from evo_aor.sim.observation import ARM_FIELDS, Arm, Observation

MAX_FEATURE_CHARS = 8_000
MAX_TRACEBACK_CHARS = 4_000
MAX_PHASE_CHARS = 64


def main(argv: list[str]) -> int:
    in_fd, out_fd = int(argv[1]), int(argv[2])
    limits = JailLimits(**json.loads(argv[3]))
    die_with_parent()
    faulthandler.enable()  # a native crash leaves its stack in the stderr log
    cv2.setNumThreads(1)
    close_library_hatches()
    report = apply_jail(limits)
    protocol.send(out_fd, {"type": "hello", "jail": report, "pid": os.getpid()})
    header, _ = protocol.receive(in_fd)
    if header["type"] != "init":
        return 2
    episode = _Episode(header, in_fd, out_fd)
    if not episode.start():
        return 0
    while True:
        header, _ = protocol.receive(in_fd)
        if header["type"] == "step":
            protocol.send(out_fd, episode.step(header))
        elif header["type"] == "end":
            protocol.send(out_fd, {"type": "bye", "printed": episode.sink.text()})
            return 0
        else:
            return 2


class _Episode:
    """One program instance across one episode."""

    def __init__(self, init: dict, in_fd: int, out_fd: int):
        self.init, self.in_fd, self.out_fd = init, in_fd, out_fd
        self.sink = PrintSink()
        self.camera = Camera.from_dict(init["camera"])
        self.dt = float(init["dt"])
        self.action_size = int(init["action_size"])
        self.frame_wait = 0.0

    def start(self) -> bool:
        seed = int(self.init["seed"])
        # Episodes are deterministic: a program's random draws depend only on the seed.
        random.seed(seed)
        np.random.seed(seed % 2**32)
        source = self.init["source"]
        linecache.cache["<policy>"] = (len(source), None, source.splitlines(True), "<policy>")
        try:
            namespace = load_program(source, self.sink)
            self.vision = namespace["Vision"]()
            self.controller = namespace["Controller"]()
            self.vision.reset(self.camera)
            self.controller.reset()
            phase = _phase_of(self.controller)
        except BaseException as error:  # a program can raise anything, SystemExit included
            protocol.send(self.out_fd, {"type": "failed", "reason": _one_line(error), "traceback": _traceback()})
            return False
        protocol.send(self.out_fd, {"type": "ready", "phase": phase})
        return True

    def fetch_frame(self):
        started = time.perf_counter()
        protocol.send(self.out_fd, {"type": "frame_request"})
        header, blob = protocol.receive(self.in_fd, max_blob=1 << 24)
        height, width = header["shape"]
        split = height * width * 3
        rgb = np.frombuffer(blob[:split], dtype=np.uint8).reshape(height, width, 3).copy()
        depth = np.frombuffer(blob[split:], dtype=np.float32).reshape(height, width).copy()
        self.frame_wait += time.perf_counter() - started
        return rgb, depth

    def step(self, message: dict) -> dict:
        arms = _arms(message)
        obs = Observation(
            step=int(message["step"]),
            dt=self.dt,
            eef_pos=arms[0].eef_pos,
            eef_quat=arms[0].eef_quat,
            gripper_qpos=arms[0].gripper_qpos,
            camera=Camera.from_dict(self.init["camera"]),  # a fresh copy: a program edits only its own
            fetch_frame=self.fetch_frame,
            arms=arms,
        )
        self.frame_wait = 0.0
        started = time.perf_counter()
        reply: dict = {"type": "action"}
        features = None
        try:
            features = self.vision(obs)
            raw_action = self.controller.get_action(features)
            reply["action"] = _as_action(raw_action, self.action_size)
        except BaseException as error:
            reply["error"] = _one_line(error)
            reply["traceback"] = _traceback()
        try:
            reply["phase"] = _phase_of(self.controller)
        except BaseException as error:
            reply["phase"] = "?"
            reply.setdefault("error", f"reading controller.phase: {_one_line(error)}")
        reply["policy_ms"] = 1000.0 * (time.perf_counter() - started - self.frame_wait)
        reply["features"] = _jsonable_features(features)
        return reply


def _arms(message: dict) -> tuple[Arm, ...]:
    """Each arm's proprioception from a step message: arm 0's under its own names, arm i's as `arm<i>_...`."""
    arms, prefix = [], ""
    while f"{prefix}eef_pos" in message:
        arms.append(Arm(*(np.asarray(message[prefix + name], dtype=float) for name in ARM_FIELDS)))
        prefix = f"arm{len(arms)}_"
    return tuple(arms)


def _phase_of(controller) -> str:
    return str(getattr(controller, "phase", "?"))[:MAX_PHASE_CHARS]


def _as_action(raw, size: int) -> list[float]:
    if raw is None:
        raise TypeError("get_action returned None")
    action = np.asarray(raw, dtype=np.float64).reshape(-1)
    if action.shape != (size,):
        raise ValueError(f"action has {action.size} numbers, expected {size}")
    return action.tolist()


def _jsonable(value, depth: int = 0):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return round(float(value), 6)
    if isinstance(value, str):
        return value[:200]
    if value is None or depth > 3:
        return None
    if isinstance(value, np.ndarray):
        if value.size > 64:
            return f"<array {value.shape} {value.dtype}>"
        return _jsonable(value.tolist(), depth + 1)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, depth + 1) for v in value[:64]]
    if isinstance(value, dict):
        return {str(k)[:64]: _jsonable(v, depth + 1) for k, v in list(value.items())[:64]}
    return f"<{type(value).__name__}>"


def _jsonable_features(features) -> dict | None:
    if features is None:
        return None
    if not isinstance(features, dict):
        return {"_invalid": f"Vision returned {type(features).__name__}, expected dict"}
    try:
        converted = _jsonable(features)
    except BaseException as error:  # a key's __str__ is program code too
        return {"_invalid": _one_line(error)}
    if len(json.dumps(converted)) > MAX_FEATURE_CHARS:
        return {"_truncated": f"features over {MAX_FEATURE_CHARS} characters"}
    return converted


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())[:300]
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _traceback() -> str:
    return traceback.format_exc()[-MAX_TRACEBACK_CHARS:]


if __name__ == "__main__":
    sys.exit(main(sys.argv))
