"""Syntax trees built one thread at a time.

CPython 3.11 and 3.12 keep the AST constructor's recursion depth in one counter per interpreter, so
two threads building trees at once can fail with "SystemError: AST constructor recursion depth
mismatch" (python/cpython#106905). The search validates children in its proposal threads while the
engine validates and formats errors in the main thread; everything that builds a tree in this
process goes through this lock (3.11's traceback formatting parses source lines for its carets).
"""

from __future__ import annotations

import ast
import threading
import traceback

_LOCK = threading.Lock()


def parse(source: str, filename: str = "<unknown>") -> ast.Module:
    """`ast.parse`, safe beside other threads that parse."""
    with _LOCK:
        return ast.parse(source, filename=filename)


def format_exception(error: BaseException) -> str:
    """The full traceback of `error`, safe beside other threads that parse."""
    with _LOCK:
        return "".join(traceback.format_exception(error))
