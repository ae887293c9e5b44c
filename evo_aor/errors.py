"""The input errors every command reports as one line with exit code 2.

They live apart from the modules that raise them so that a command can catch them without importing
the simulator (importing mujoco starts helper processes, and a command takes its secrets out of the
environment before anything is started).
"""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input from the user; the message is shown as is."""


class UnknownTaskError(ValueError):
    """A task name no adapter answers to."""


class PromptError(ValueError):
    """A prompts directory without a template, or a template missing a placeholder's value."""


class UnsupportedEnv(ValueError):
    """An env uses something the lean control step does not reproduce; str is one line."""


class SandboxRefused(ValueError):
    """A sandbox layer is missing and the user did not accept it: `lines` says which, one per layer."""

    def __init__(self, lines: list[str] | tuple[str, ...], message: str):
        super().__init__(message)
        self.lines = tuple(lines)
