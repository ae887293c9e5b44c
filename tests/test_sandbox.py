"""The sandbox's layers, each tested with programs or code that try to get out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from support import fixture_program

from evo_aor.program import Program
from evo_aor.sandbox.client import PolicyFailure, PolicyProcess
from evo_aor.sandbox.validate import ValidationError, validate_source
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig

CAMERA = {"name": "c", "K": np.eye(3).tolist(), "T_cam_to_world": np.eye(4).tolist(), "width": 4, "height": 4}

TEMPLATE = """
import numpy as np
import cv2
STRATEGY = "hostile"
PARAMS = {{"x": (1.0, 0.0, 2.0)}}
{module}
class Vision:
    def reset(self, camera):
        pass
    def __call__(self, obs):
{vision}
        return {{"eef_pos": obs.eef_pos}}
class Controller:
    phase = "go"
    def reset(self):
        pass
    def get_action(self, features):
        return [0.0] * 7
"""


def hostile(vision: str = "pass", module: str = "") -> str:
    return TEMPLATE.format(vision=textwrap.indent(vision, " " * 8), module=module)


STATIC_REJECTIONS = {
    "import os": ("", "import os", "import of 'os'"),
    "import subprocess": ("", "import subprocess", "import of 'subprocess'"),
    "from socket": ("", "from socket import socket", "import of 'socket'"),
    "import ctypes": ("", "import ctypes", "import of 'ctypes'"),
    "importlib": ("", "import importlib", "import of 'importlib'"),
    "pickle": ("", "import pickle", "import of 'pickle'"),
    "relative import": ("", "from . import x", "relative imports"),
    "star import": ("", "from numpy import *", "import *"),
    "__import__": ("m = __import__('os')", "", "'__import__'"),
    "eval": ("eval('1+1')", "", "'eval'"),
    "exec": ("exec('x = 1')", "", "'exec'"),
    "compile": ("compile('1', 'f', 'eval')", "", "'compile'"),
    "open": ("open('/etc/passwd')", "", "'open'"),
    "getattr": ("getattr(obs, 'camera')", "", "'getattr'"),
    "class escape": ("().__class__.__mro__[1].__subclasses__()", "", "dunder attribute"),
    "globals of a function": ("f = self.reset.__globals__", "", "'__globals__'"),
    "__builtins__": ("b = __builtins__", "", "'__builtins__'"),
    "code object": ("c = self.reset.__code__", "", "'__code__'"),
    "frame of a generator": ("g = (i for i in [1])\nf = g.gi_frame", "", "'gi_frame'"),
    "traceback frame": ("try:\n    1 / 0\nexcept Exception as e:\n    t = e.__traceback__", "", "'__traceback__'"),
    "tb_frame": ("t = None\nf = t.tb_frame", "", "'tb_frame'"),
    "private attribute of another object": ("f = obs._fetch_frame", "", "private attribute"),
    "numpy file loader": ("np.load('/etc/passwd')", "", "'load'"),
    "numpy lib": ("np.lib.stride_tricks", "", "'lib'"),
    "array to file": ("obs.eef_pos.tofile('/tmp/x')", "", "'tofile'"),
    "cv2 image reader": ("cv2.imread('/etc/passwd')", "", "'imread'"),
    "format string attribute lookup": ("s = '{0.__class__}'.format(obs)", "", "looks up attributes"),
    "format on a variable": ("t = 'x'\ns = t.format(obs)", "", "string literals"),
    "vars": ("v = vars(obs)", "", "'vars'"),
    "metaclass": ("", "class M(type, metaclass=type):\n    pass", "metaclasses"),
    "rebinding self": ("self = obs\nf = self._fetch_frame", "", "assigning to 'self'"),
    "self outside a method": ("f = lambda self: self._fetch_frame", "", "'self' may only name the first parameter"),
    "attribute-merging wrapper": ("import functools\nfunctools.update_wrapper(obs, obs)", "", "'update_wrapper'"),
    "cv2 object writing a file": ("cv2.ORB_create().write('/tmp/x.yml')", "", "'write'"),
}


@pytest.mark.parametrize("case", sorted(STATIC_REJECTIONS))
def test_static_rule_rejects_with_a_one_line_reason(case):
    vision, module, expected = STATIC_REJECTIONS[case]
    with pytest.raises(ValidationError) as error:
        validate_source(hostile(vision, module))
    message = str(error.value)
    assert expected in message
    assert "\n" not in message and message.startswith("line ")


def test_interface_and_params_are_checked():
    with pytest.raises(ValidationError, match="must define class Controller"):
        validate_source(hostile().split("class Controller")[0])
    with pytest.raises(ValidationError, match="outside its bounds"):
        Program(hostile().replace('{"x": (1.0, 0.0, 2.0)}', '{"x": (3.0, 0.0, 2.0)}'))
    with pytest.raises(ValidationError, match="syntax error"):
        Program("def broken(:\n")


def test_a_well_behaved_program_passes():
    validate_source(hostile("m = float(np.mean(obs.eef_pos))\nfrom evo_aor.vision import red_mask"))


def test_dataclasses_and_dotted_imports_work_in_the_sandbox():
    """A program's annotations are its own (not strings from the loader's __future__ import), so
    @dataclass works; `import evo_aor.vision as v` binds the filtered module."""
    module = "import dataclasses\nimport evo_aor.vision as v\n@dataclasses.dataclass\nclass State:\n    n: int = 4"
    vision = "raise ValueError(f'{State().n} {v.largest_component.__name__} {hasattr(v, \"np\")}')"
    outcome = run_episode(hostile(vision, module), "lift", 0, EpisodeConfig(horizon=1))
    assert outcome.first_exception == "ValueError: 4 largest_component False"


RUNTIME_CONTAINED = {
    # Hidden at run time even though the names look innocent to the static check.
    "cv2 reaches os": ("cv2.os.system('true')", "AttributeError: cv2.os is not available"),
    "numpy core": ("np.core.multiarray", "AttributeError: numpy.core is not available"),
    "memory bomb": ("big = np.ones((50_000, 1_000_000))", "MemoryError"),
    "recursion bomb": ("def f(n):\n    return f(n + 1)\nf(0)", "RecursionError"),
    "mutating the observation": ("obs.eef_pos[:] = 0.0\nraise ValueError(str(obs.camera.K[0, 0]))", "ValueError: 309"),
}


@pytest.mark.parametrize("case", sorted(RUNTIME_CONTAINED))
def test_runtime_escapes_are_contained_as_step_exceptions(case):
    vision, expected = RUNTIME_CONTAINED[case]
    outcome = run_episode(hostile(vision), "lift", 0, EpisodeConfig(horizon=2))
    assert outcome.steps == 2
    assert outcome.exceptions == 2
    assert outcome.first_exception.startswith(expected), outcome.first_exception


def test_an_infinite_loop_at_module_level_is_killed_at_load():
    source = hostile(module="while True:\n    pass")
    from evo_aor.sandbox.client import PolicyLimits

    config = EpisodeConfig(horizon=5, limits=PolicyLimits(load_limit_s=3.0))
    outcome = run_episode(source, "lift", 0, config)
    assert outcome.failure_mode == "timeout" and outcome.steps == 0
    assert "loading the program" in outcome.failure


def test_an_exception_while_starting_rejects_the_program():
    outcome = run_episode(hostile(module="x = 1 / 0"), "lift", 0, EpisodeConfig(horizon=5))
    assert outcome.failure_mode == "rejected"
    assert "ZeroDivisionError" in outcome.failure


JAIL_PROBE = r"""
import json, os, socket, sys
sys.path.insert(0, os.getcwd())  # as `python -m` puts it: the working directory must not become readable
from evo_aor.sandbox.jail import JailLimits, apply_jail
report = apply_jail(JailLimits())
results = {"report": report}
def attempt(name, action):
    try:
        action()
        results[name] = "allowed"
    except BaseException as error:
        results[name] = type(error).__name__
attempt("write_file", lambda: open(sys.argv[1], "w").write("x"))
attempt("read_home", lambda: os.listdir(os.path.expanduser("~root")))
attempt("read_parent_environ", lambda: open(f"/proc/{os.getppid()}/environ", "rb").read())
attempt("read_working_directory", lambda: open("key.txt").read())
attempt("read_checkout", lambda: open(sys.argv[2]).read())
attempt("socket", lambda: socket.socket(socket.AF_INET, socket.SOCK_STREAM))
attempt("unix_socket", lambda: socket.socket(socket.AF_UNIX, socket.SOCK_STREAM))
attempt("fork", lambda: os.fork() == 0 and os._exit(0))
attempt("exec", lambda: os.execv("/bin/true", ["true"]))
attempt("signal_parent", lambda: os.kill(os.getppid(), 0))
attempt("raise_memory_limit", lambda: __import__("resource").setrlimit(__import__("resource").RLIMIT_AS, (-1, -1)))
attempt("thread", lambda: __import__("threading").Thread(target=lambda: None).start())
print(json.dumps(results))
"""


def test_the_os_jail_blocks_files_network_processes_and_signals(tmp_path):
    from evo_aor.sandbox.client import PACKAGE_PARENT
    from evo_aor.sandbox.layers import LAYERS
    from evo_aor.secrets import clean_environment

    target = tmp_path / "escaped.txt"
    (tmp_path / "key.txt").write_text("sk-ant-in-the-working-directory")
    checkout_file = os.path.join(PACKAGE_PARENT, "pyproject.toml")  # the checkout, not the package
    completed = subprocess.run(
        [sys.executable, "-c", JAIL_PROBE, str(target), checkout_file],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env=clean_environment(PACKAGE_PARENT),
    )
    results = json.loads(completed.stdout.strip().splitlines()[-1])
    assert results.pop("report") == dict.fromkeys(LAYERS, "on")
    assert results.pop("thread") == "allowed"  # numpy and cv2 may use threads
    assert all(value != "allowed" for value in results.values()), results
    assert not target.exists()


def test_policy_process_environment_holds_no_secrets(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-secret-value")
    monkeypatch.setenv("GITHUB_TOKEN", "ghp-secret")
    policy = PolicyProcess()
    try:
        # Once the program has started the process has long been exec'd (before exec, /proc shows
        # the environment it forked with).
        policy.start(fixture_program("blind").source, 0, CAMERA, 0.05, 7)
        with open(f"/proc/{policy.pid}/environ", "rb") as handle:
            environ = handle.read().decode()
    finally:
        policy.kill()
    assert "secret" not in environ
    assert "PYTHONHASHSEED=0" in environ


def test_episode_workers_hold_no_secrets(monkeypatch):
    from evo_aor.workers.pool import Backend, EpisodeJob, run_jobs

    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-secret-value")
    source = fixture_program("blind").source
    jobs = [EpisodeJob(source, "lift", seed, EpisodeConfig(horizon=2)) for seed in (0, 1)]
    outcomes = list(run_jobs(jobs, Backend(workers=2)))
    assert os.environ["ANTHROPIC_API_KEY"] == "sk-ant-secret-value"  # restored here
    for pid in {o.worker_pid for o in outcomes} - {os.getpid()}:
        with open(f"/proc/{pid}/environ", "rb") as handle:  # the environment the worker started with
            assert b"sk-ant-secret-value" not in handle.read()


def test_a_native_crash_is_reported_with_its_signal():
    policy = PolicyProcess()
    try:
        policy.start(fixture_program("blind").source, 0, CAMERA, 0.05, 7)
        os.kill(policy.pid, 11)  # what a segfault in native code looks like from outside
        with pytest.raises(PolicyFailure) as failure:
            policy.step(0, {"eef_pos": [0, 0, 1], "eef_quat": [0, 0, 0, 1], "gripper_qpos": [0, 0]}, lambda: None)
    finally:
        policy.kill()
    assert failure.value.kind == "crash"
    assert "SIGSEGV" in str(failure.value)
