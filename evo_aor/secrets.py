"""Keeping secrets (API keys, tokens) away from episode workers and policy processes."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager

_SECRET_NAME = re.compile(r"(?i)(API_?KEY|TOKEN|SECRET|PASSWORD|PASSWD|CREDENTIAL|AUTH)")
API_KEYS = ("ANTHROPIC_API_KEY",)  # what the commands take out of the environment at start
_HELD: dict[str, str] = {}  # secrets taken out of the environment, kept in this process only


def is_secret_name(name: str) -> bool:
    return bool(_SECRET_NAME.search(name))


def hold_secret(name: str) -> None:
    """Move a secret from the environment into this process's memory, so that no process started
    from now on inherits it; `take_secret` finds it there."""
    if name in os.environ:
        _HELD[name] = os.environ.pop(name)


def forget_secrets() -> None:
    """Drop every held secret (a process that is done with them; tests that need a clean slate)."""
    _HELD.clear()


def has_secret(name: str) -> bool:
    return bool(os.environ.get(name) or _HELD.get(name))


def take_secret(name: str) -> str | None:
    """A secret, moved out of the environment first (see `hold_secret`); it stays in this process's
    memory for the next caller (an ablation makes one backend per run)."""
    hold_secret(name)
    return _HELD.get(name)


@contextmanager
def scrubbed_environ() -> Iterator[None]:
    """Hide secret-looking variables from os.environ while worker processes are spawned."""
    hidden = {name: os.environ.pop(name) for name in list(os.environ) if is_secret_name(name)}
    try:
        yield
    finally:
        os.environ.update(hidden)


def clean_environment(pythonpath: str) -> dict[str, str]:
    """The whole environment of a policy process: nothing inherited, one thread per library."""
    return {
        "PATH": "/usr/local/bin:/usr/bin:/bin",
        "LANG": "C.UTF-8",
        "HOME": "/nonexistent",
        "PYTHONPATH": pythonpath,
        "PYTHONHASHSEED": "0",
        "PYTHONDONTWRITEBYTECODE": "1",
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
