"""Run-time Python layer of the sandbox: restricted builtins and filtered module copies.

Used inside the jailed policy process only. A program's imports return fresh module objects that
hold just the allowed public attributes of the real module (no submodules except allowed ones, no
file, window, video or native loaders), so `cv2.os` or `numpy.lib` do not exist for it. Those views
are not named like the real modules, so Python's fallback for `from numpy import core` (it looks
up `sys.modules["numpy.core"]` when the attribute is missing) finds nothing. `close_library_hatches`
disarms what a library would evaluate for a program (typing's forward references).
"""

from __future__ import annotations

import builtins
import importlib
import re
import types
import typing

from evo_aor.sandbox.validate import ALLOWED_SUBMODULES, FORBIDDEN_ATTRIBUTES, IMPORTABLE, validate_source

# cv2 names that touch files, windows, video devices or the native plugin system.
_CV2_BLOCKED = re.compile(
    r"(?i)(read|write|video|file|load|save|imshow|window|waitkey|trackbar|haar|cascade|samples|redirect"
    r"|setnumthreads|setuseoptimized|ocl|cuda|plugin|logging|setloglevel|mouse|gui|wait)"
)
# Names hidden in one module only (too common as words for the static check): numpy's file readers
# that do not say so, its importer (`lookfor` imports any module by name) and source printers, and
# dataclasses.replace, which reads any attribute named by a field of a subclass (`.ctypes` of an array).
_MODULE_HIDDEN = {
    "numpy": frozenset({"recfromtxt", "recfromcsv", "lookfor", "info", "source", "who", "show_config", "show_runtime"}),
    "dataclasses": frozenset({"replace"}),
}
_SAFE_BUILTINS = (
    "abs",
    "all",
    "any",
    "ascii",
    "bin",
    "bool",
    "bytearray",
    "bytes",
    "callable",
    "chr",
    "complex",
    "dict",
    "divmod",
    "enumerate",
    "filter",
    "float",
    "format",
    "frozenset",
    "hash",
    "hasattr",
    "hex",
    "id",
    "int",
    "isinstance",
    "issubclass",
    "iter",
    "len",
    "list",
    "map",
    "max",
    "min",
    "next",
    "object",
    "oct",
    "ord",
    "pow",
    "property",
    "range",
    "repr",
    "reversed",
    "round",
    "set",
    "slice",
    "sorted",
    "staticmethod",
    "classmethod",
    "str",
    "sum",
    "super",
    "tuple",
    "type",
    "zip",
    "NotImplemented",
    "Ellipsis",
    "False",
    "True",
    "None",
    "__build_class__",
    # exceptions a controller may raise or catch
    "ArithmeticError",
    "AssertionError",
    "AttributeError",
    "BaseException",
    "Exception",
    "FloatingPointError",
    "IndexError",
    "KeyError",
    "LookupError",
    "NotImplementedError",
    "OverflowError",
    "RuntimeError",
    "StopIteration",
    "TypeError",
    "ValueError",
    "ZeroDivisionError",
    "RecursionError",
    "MemoryError",
    "Warning",
    "UserWarning",
    "RuntimeWarning",
)
MAX_PRINTED_CHARS = 16_000


class PrintSink:
    """Collects what a program prints, up to a cap; the rest is counted and dropped."""

    def __init__(self, limit: int = MAX_PRINTED_CHARS):
        self.limit = limit
        self.parts: list[str] = []
        self.kept = 0
        self.dropped = 0

    def print(self, *args, sep: str = " ", end: str = "\n", **_ignored) -> None:
        text = sep.join(str(a) for a in args) + end
        room = self.limit - self.kept
        if room > 0:
            self.parts.append(text[:room])
            self.kept += min(room, len(text))
        self.dropped += max(0, len(text) - max(room, 0))

    def text(self) -> str:
        suffix = f"\n[... {self.dropped} more characters dropped]" if self.dropped else ""
        return "".join(self.parts) + suffix


def _hidden(module_name: str, attribute: str, value) -> bool:
    if attribute.startswith("_") or attribute in FORBIDDEN_ATTRIBUTES:
        return True
    if attribute in _MODULE_HIDDEN.get(module_name, ()):
        return True
    if isinstance(value, types.ModuleType):
        return f"{module_name}.{attribute}" not in ALLOWED_SUBMODULES
    return module_name == "cv2" and bool(_CV2_BLOCKED.search(attribute))


def _view(name: str) -> types.ModuleType:
    """An empty module object for a program's view of `name`, named so that no real module is found
    by adding a dotted suffix to it."""
    return types.ModuleType(f"{name} (policy view)")


def _filtered_module(name: str) -> types.ModuleType:
    real = importlib.import_module(name)
    public = getattr(real, "__all__", None) if name == "evo_aor.vision" else None
    copy = _view(name)
    copy.__doc__ = getattr(real, "__doc__", None)
    for attribute in public if public is not None else dir(real):
        try:
            value = getattr(real, attribute)
        except AttributeError:
            continue
        if _hidden(name, attribute, value):
            continue
        if isinstance(value, types.ModuleType):
            value = _filtered_module(value.__name__)
        setattr(copy, attribute, value)

    def missing(attribute: str):
        raise AttributeError(f"{name}.{attribute} is not available in the policy sandbox")

    copy.__getattr__ = missing  # PEP 562: a clear message instead of a bare AttributeError
    return copy


class SafeImporter:
    """The `__import__` a program's import statements call."""

    def __init__(self):
        self._modules: dict[str, types.ModuleType] = {}

    def module(self, name: str) -> types.ModuleType:
        if name not in self._modules:
            self._modules[name] = _filtered_module(name) if name in IMPORTABLE else self._package(name)
        return self._modules[name]

    def _package(self, name: str) -> types.ModuleType:
        """A package a program may not import itself but whose submodule it may (`evo_aor` for
        `import evo_aor.vision as v`): a view holding that submodule's view only."""
        package = _view(name)
        for full in IMPORTABLE:
            parent, _, child = full.rpartition(".")
            if parent == name:
                setattr(package, child, self.module(full))
        return package

    def __call__(self, name, globals=None, locals=None, fromlist=(), level=0):
        if _is_library_import(fromlist, level):
            return importlib.import_module(name)
        if level or name not in IMPORTABLE:
            raise ImportError(f"import of {name!r} is not allowed in a policy program")
        if name == "__future__":
            return importlib.import_module(name)
        if fromlist:
            return self.module(name)
        # `import numpy.linalg` binds the top-level package, whose attribute is the filtered submodule.
        return self.module(name.split(".")[0])


def _is_library_import(fromlist, level: int) -> bool:
    """C code that imports lazily (numpy's `ndarray.mean` loading numpy.core._methods) calls the
    current frame's `__import__` with a list as fromlist and hands the module to C, not to the
    program. Import statements always pass None or a tuple, and programs cannot call `__import__`."""
    return level == 0 and isinstance(fromlist, list)


def close_library_hatches() -> None:
    """Once per policy process, before a program loads: library code that would evaluate a program's
    strings refuses. typing.ForwardRef holds compiled code that `_evaluate` runs with real builtins
    (reachable as `typing.get_args(typing.List["..."])[0]` through a method called unbound)."""

    def refuse(*args, **kwargs):
        raise TypeError("forward references are not evaluated in the policy sandbox")

    typing.ForwardRef._evaluate = refuse


def restricted_builtins(sink: PrintSink, importer: SafeImporter) -> dict:
    table = {name: getattr(builtins, name) for name in _SAFE_BUILTINS}
    table["print"] = sink.print
    table["__import__"] = importer
    return table


def load_program(source: str, sink: PrintSink) -> dict:
    """Validate, compile and execute a program's module body in a restricted namespace."""
    checked = validate_source(source)
    code = compile(checked.tree, "<policy>", "exec", dont_inherit=True)  # not this module's __future__ imports
    namespace = {"__name__": "policy", "__builtins__": restricted_builtins(sink, SafeImporter())}
    exec(code, namespace)
    return namespace
