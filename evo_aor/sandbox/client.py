"""The runner's handle on a jailed policy process: spawn, start an episode, step it, kill it.

Every wait has a deadline. Before a program is sent, the process's jail report must show every
sandbox layer on, but those the limits accept as missing (`PolicyLimits.weaker_sandbox`); otherwise
the episode fails as `sandbox` and the program never runs. A policy that hangs (in its module body,
`__init__`, `reset` or a step) is SIGKILLed when the deadline passes; one that dies is reported with
its signal or exit code and the last line of its stderr log. Nothing the process sends is trusted
beyond JSON with a size cap.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from evo_aor.sandbox import protocol
from evo_aor.sandbox.jail import JailLimits
from evo_aor.sandbox.layers import missing_layers, refusal
from evo_aor.secrets import clean_environment

PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])
MAX_FRAME_REQUESTS_PER_STEP = 8


@dataclass(frozen=True)
class PolicyLimits:
    """Time limits the runner enforces on a policy process (the jail adds memory and syscalls)."""

    step_budget_ms: float = 100.0  # soft: overruns are counted and reported
    step_hard_limit_s: float = 2.0  # hard: the process is killed and the episode fails
    load_limit_s: float = 30.0  # start-up, module body, instantiation and resets
    jail: JailLimits = field(default_factory=JailLimits)
    weaker_sandbox: tuple[str, ...] = ()  # layers the user accepts as missing (none: all required)


class PolicyFailure(RuntimeError):
    """The policy process can no longer act: `kind` is timeout, crash, protocol, rejected or
    sandbox; str is one line."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


@dataclass
class StepReply:
    action: np.ndarray | None  # None when the step raised or returned something unusable
    phase: str
    features: dict | None
    policy_ms: float
    error: str | None = None
    traceback: str | None = None


class PolicyProcess:
    """One jailed process that runs one program for one episode."""

    def __init__(self, limits: PolicyLimits = PolicyLimits()):
        self.limits = limits
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        self._log = tempfile.TemporaryFile(prefix="evo-aor-policy-")  # noqa: SIM115 (closed in kill)
        self._process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "evo_aor.sandbox.host",
                str(to_child_r),
                str(from_child_w),
                json.dumps(asdict(limits.jail)),
            ],
            pass_fds=(to_child_r, from_child_w),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            env=clean_environment(PACKAGE_PARENT),
            cwd="/",  # nothing to find in a relative path
            start_new_session=True,  # its own process group, so a kill reaches anything it started
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self.jail_report: dict[str, str] = {}
        self.action_size: int | None = None  # the task's, set by start
        self.printed = ""
        self._closed = False
        self._greeted = False

    # -- episode -----------------------------------------------------------------------------

    def layers(self, deadline: float | None = None) -> dict[str, str]:
        """The jail report of this process ({layer: "on" | "off" | "unavailable: why"}), once it has
        jailed itself. Raises PolicyFailure."""
        if not self._greeted:
            deadline = deadline if deadline is not None else time.monotonic() + self.limits.load_limit_s
            hello = self._receive(deadline, "starting the policy process")
            if hello["type"] != "hello":
                raise self._violation(f"expected hello, got {hello['type']!r}")
            report = hello.get("jail")
            report = report if isinstance(report, dict) else {}
            self.jail_report = {str(k)[:32]: str(v)[:300] for k, v in report.items()}
            self._greeted = True
        return self.jail_report

    def weaker_layers(self) -> dict[str, str]:
        """The layers missing in this process that the limits accept, {layer: status}."""
        return {k: v for k, v in missing_layers(self.jail_report).items() if k in self.limits.weaker_sandbox}

    def start(self, source: str, seed: int, camera: dict, dt: float, action_size: int) -> str:
        """Load the program and run its resets; returns the initial phase. Raises PolicyFailure.
        Every action the program returns must have `action_size` numbers (the task's)."""
        deadline = time.monotonic() + self.limits.load_limit_s
        missing = missing_layers(self.layers(deadline))
        refused = {k: v for k, v in missing.items() if k not in self.limits.weaker_sandbox}
        if refused:
            self.kill()
            raise PolicyFailure("sandbox", refusal(refused))
        self.action_size = action_size
        init = {"type": "init", "source": source, "seed": seed, "camera": camera, "dt": dt, "action_size": action_size}
        self._send(init)
        reply = self._receive(deadline, "loading the program (module body, __init__ and reset)")
        if reply["type"] == "failed":
            raise PolicyFailure("rejected", f"program failed to start: {reply.get('reason', '?')}")
        if reply["type"] != "ready":
            raise self._violation(f"expected ready, got {reply['type']!r}")
        return str(reply.get("phase", "?"))

    def step(self, step: int, proprio: dict, render: Callable[[], tuple[np.ndarray, np.ndarray]]) -> StepReply:
        """Run one Vision + Controller step; `render` is called only if the policy asks for a frame."""
        message = {"type": "step", "step": step, **{k: np.asarray(v).tolist() for k, v in proprio.items()}}
        self._send(message)
        deadline = time.monotonic() + self.limits.step_hard_limit_s
        for _ in range(MAX_FRAME_REQUESTS_PER_STEP + 1):
            reply = self._receive(deadline, f"step {step}")
            if reply["type"] == "action":
                return self._parse_step(reply)
            if reply["type"] != "frame_request":
                raise self._violation(f"unexpected message {reply['type']!r}")
            render_started = time.monotonic()
            rgb, depth = render()
            blob = np.ascontiguousarray(rgb).tobytes() + np.ascontiguousarray(depth, np.float32).tobytes()
            self._send({"type": "frame", "shape": list(depth.shape)}, blob)
            deadline += time.monotonic() - render_started  # rendering is our time, not the policy's
        raise self._violation("too many frame requests in one step")

    def close(self) -> None:
        """End the episode politely, then make sure the process is gone."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._process.poll() is None:
                self._send({"type": "end"})
                bye = self._receive(time.monotonic() + 1.0, "closing")
                self.printed = str(bye.get("printed", ""))[:20_000]
        except (PolicyFailure, OSError):
            pass
        self.kill()

    def kill(self) -> None:
        if self._process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._process.pid, signal.SIGKILL)
        self._process.wait()
        for fd in (self._to_child, self._from_child):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._log.close()

    @property
    def pid(self) -> int:
        return self._process.pid

    # -- plumbing ----------------------------------------------------------------------------

    def _send(self, header: dict, blob: bytes = b"") -> None:
        try:
            protocol.send(self._to_child, header, blob)
        except (BrokenPipeError, OSError):
            raise self._death("while sending to it") from None

    def _receive(self, deadline: float, doing: str) -> dict:
        try:
            header, _ = protocol.receive(self._from_child, deadline)
        except protocol.PeerTimeout:
            self.kill()
            limit = self.limits.step_hard_limit_s if doing.startswith("step") else self.limits.load_limit_s
            raise PolicyFailure("timeout", f"policy exceeded the {limit:g} s limit while {doing}; killed") from None
        except protocol.PeerClosed:
            raise self._death(f"while {doing}") from None
        except protocol.ProtocolError as error:
            raise self._violation(str(error)) from None
        return header

    def _parse_step(self, reply: dict) -> StepReply:
        action = reply.get("action")
        error = reply.get("error")
        parsed = None
        if error is None:
            if not (
                isinstance(action, list) and len(action) == self.action_size and all(_is_number(a) for a in action)
            ):
                error = "policy returned a malformed action"
            else:
                parsed = np.asarray(action, dtype=float)
        features = reply.get("features")
        return StepReply(
            action=parsed,
            phase=str(reply.get("phase", "?"))[:64],
            features=features if isinstance(features, dict) else None,
            policy_ms=float(reply["policy_ms"]) if _is_number(reply.get("policy_ms")) else math.nan,
            error=str(error)[:300] if error else None,
            traceback=str(reply.get("traceback") or "")[:4000] or None,
        )

    def _violation(self, what: str) -> PolicyFailure:
        self.kill()
        return PolicyFailure("protocol", f"policy process broke the protocol: {what}; killed")

    def _death(self, doing: str) -> PolicyFailure:
        code = self._process.wait()
        how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
        last = self._log_tail()
        detail = f" ({last})" if last else ""
        self.kill()
        return PolicyFailure("crash", f"policy process {how} {doing}{detail}")

    def _log_tail(self) -> str:
        try:
            self._log.seek(0)
            lines = [line for line in self._log.read()[-4000:].decode("utf-8", "replace").splitlines() if line.strip()]
        except (OSError, ValueError):
            return ""
        fatal = [line for line in lines if "Fatal Python error" in line or "Error" in line]
        return (fatal[0] if fatal else lines[-1] if lines else "").strip()[:200]


def probe_layers(limits: PolicyLimits = PolicyLimits()) -> dict[str, str]:
    """Start a policy process, read the jail report it sends once jailed, and end it: which sandbox
    layers this machine gives a program. Raises PolicyFailure if the process does not get that far."""
    policy = PolicyProcess(limits)
    try:
        return policy.layers()
    finally:
        policy.kill()


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
