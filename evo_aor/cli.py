"""Shared command-line plumbing: secrets taken out of the environment first, then one-line errors
with exit code 2 instead of tracebacks. Light on purpose: a command imports the simulator only after
`run_cli` has started."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from evo_aor.config import ConfigError
from evo_aor.errors import PromptError, SandboxRefused, UnknownTaskError, UnsupportedEnv, UsageError
from evo_aor.sandbox.validate import ValidationError
from evo_aor.secrets import API_KEYS, hold_secret
from evo_aor.seeds import SeedRangeError


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors (bad flags, wrong types) are a UsageError: one line, exit 2."""

    def error(self, message: str):
        raise UsageError(message)


INPUT_ERRORS = (
    UsageError,
    ConfigError,
    ValidationError,
    SeedRangeError,
    UnknownTaskError,
    PromptError,
    SandboxRefused,
    UnsupportedEnv,
    FileNotFoundError,
)


def run_cli(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run `main`; bad input becomes `error: <one line>` on stderr and exit code 2. API keys leave
    the environment first, before any library can start a process that would inherit them."""
    for name in API_KEYS:
        hold_secret(name)
    try:
        return main(argv)
    except INPUT_ERRORS as error:
        for line in getattr(error, "lines", ()):  # a refused sandbox: one line per missing layer
            print(line, file=sys.stderr)
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
