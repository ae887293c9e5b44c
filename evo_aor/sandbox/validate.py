"""Static validation of a policy program: the first of the sandbox's layers.

The AST is checked against an import allowlist and a set of rules that close Python's usual escape
hatches (dunder attributes, string-built attribute names, eval-like builtins, file and native
loaders). Passing this check proves little on its own; the program still runs in a jailed process
(see `evo_aor.sandbox.jail`). Every rejection is one line an LLM can act on.
"""

from __future__ import annotations

import ast
import string
from dataclasses import dataclass

from evo_aor import syntax

ALLOWED_MODULES = frozenset(
    {"numpy", "math", "cv2", "collections", "dataclasses", "typing", "functools", "itertools", "evo_aor.vision"}
)
# Submodules reachable as attributes or imports; every other submodule of an allowed module is hidden.
ALLOWED_SUBMODULES = frozenset({"numpy.linalg", "numpy.random", "numpy.fft", "collections.abc"})
IMPORTABLE = ALLOWED_MODULES | ALLOWED_SUBMODULES | {"__future__"}

FORBIDDEN_NAMES = frozenset(
    {
        "eval",
        "exec",
        "compile",
        "open",
        "__import__",
        "globals",
        "locals",
        "vars",
        "dir",
        "getattr",
        "setattr",
        "delattr",
        "breakpoint",
        "input",
        "help",
        "memoryview",
        "exit",
        "quit",
        "copyright",
        "credits",
        "license",
    }
)
# Attribute names that read or write files, load native code, evaluate strings or expose frames.
FORBIDDEN_ATTRIBUTES = frozenset(
    {
        "load",
        "loads",
        "save",
        "savez",
        "savez_compressed",
        "savetxt",
        "loadtxt",
        "genfromtxt",
        "fromfile",
        "fromregex",
        "tofile",
        "memmap",
        "dump",
        "dumps",
        "ctypes",
        "ctypeslib",
        "lib",
        "f2py",
        "distutils",
        "testing",
        "DataSource",
        "imread",
        "imreadmulti",
        "imwrite",
        "imwritemulti",
        "VideoCapture",
        "VideoWriter",
        "FileStorage",
        "dnn",
        "CascadeClassifier",
        "get_type_hints",
        "ForwardRef",
        "format_map",
        # functools' wrappers copy and merge attributes named by strings (`updated=("__globals__",)`
        # merges a library module's globals, real builtins included, into the program's own).
        "update_wrapper",
        "wraps",
        # methods of cv2 objects (algorithms, detectors, nets) that read or write files by name
        "read",
        "write",
        "dumpToFile",
        "readFromModelOptimizer",
        "readDictionary",
        "writeDictionary",
        "readDetectorParameters",
        "writeDetectorParameters",
        "readRefineParameters",
        "writeRefineParameters",
        "writeComment",
        "startWriteStruct",
        "endWriteStruct",
        "gi_frame",
        "gi_code",
        "cr_frame",
        "cr_code",
        "ag_frame",
        "ag_code",
        "f_globals",
        "f_locals",
        "f_back",
        "f_builtins",
        "f_code",
        "tb_frame",
        "tb_next",
        "co_code",
        "mro",
    }
)
ALLOWED_DUNDER_ATTRIBUTES = frozenset({"__init__", "__call__", "__name__"})
ALLOWED_DUNDER_DEFINITIONS = frozenset(
    {
        "__init__",
        "__call__",
        "__repr__",
        "__str__",
        "__len__",
        "__iter__",
        "__next__",
        "__getitem__",
        "__setitem__",
        "__contains__",
        "__eq__",
        "__lt__",
        "__le__",
        "__gt__",
        "__ge__",
        "__hash__",
        "__post_init__",
        "__enter__",
        "__exit__",
        "__add__",
        "__sub__",
        "__mul__",
        "__bool__",
    }
)
SELF_NAMES = ("self", "cls")
MAX_SOURCE_BYTES = 200_000
MAX_AST_NODES = 60_000


class ValidationError(ValueError):
    """A program broke a sandbox rule; `str()` is one line naming the rule and the line."""


@dataclass(frozen=True)
class ValidatedSource:
    tree: ast.Module
    source: str


def validate_source(source: str) -> ValidatedSource:
    """Parse and check `source`; raises ValidationError with a one-line reason."""
    if len(source.encode("utf-8", "replace")) > MAX_SOURCE_BYTES:
        raise ValidationError(f"program is {len(source)} characters; the limit is {MAX_SOURCE_BYTES}")
    try:
        tree = syntax.parse(source, filename="<policy>")
    except SyntaxError as error:
        raise ValidationError(f"line {error.lineno}: syntax error: {error.msg}") from None
    except ValueError as error:  # e.g. null bytes
        raise ValidationError(f"unparsable program: {error}") from None
    nodes = list(ast.walk(tree))
    if len(nodes) > MAX_AST_NODES:
        raise ValidationError(f"program has {len(nodes)} syntax nodes; the limit is {MAX_AST_NODES}")
    checker = _RuleChecker(tree)
    for node in nodes:
        checker.check(node)
    _check_interface(tree)
    return ValidatedSource(tree, source)


def _fail(node: ast.AST, message: str) -> None:
    raise ValidationError(f"line {getattr(node, 'lineno', '?')}: {message}")


class _RuleChecker:
    """One rule per node type; anything not named here is allowed."""

    def __init__(self, tree: ast.Module):
        # The first parameter of every function defined directly in a class body: the only place a
        # parameter may be called self or cls.
        self.method_receivers = {
            id(method.args.posonlyargs[0] if method.args.posonlyargs else method.args.args[0])
            for cls in ast.walk(tree)
            if isinstance(cls, ast.ClassDef)
            for method in cls.body
            if isinstance(method, ast.FunctionDef) and (method.args.posonlyargs or method.args.args)
        }

    def check(self, node: ast.AST) -> None:
        method = getattr(self, f"check_{type(node).__name__}", None)
        if method is not None:
            method(node)

    def check_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            _check_module(node, alias.name)

    def check_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            _fail(node, "relative imports are not allowed")
        module = node.module or ""
        _check_module(node, module)
        for alias in node.names:
            if alias.name == "*":
                _fail(node, f"'from {module} import *' is not allowed; import names explicitly")
            full = f"{module}.{alias.name}"
            if alias.name.startswith("_") and module != "__future__":
                _fail(node, f"importing private name {full!r} is not allowed")
            if alias.name in FORBIDDEN_ATTRIBUTES:
                _fail(node, f"{full!r} is not allowed (file, native or eval access)")

    def check_Name(self, node: ast.Name) -> None:
        if node.id in FORBIDDEN_NAMES:
            _fail(node, f"{node.id!r} is not allowed in a policy program")
        if node.id.startswith("__") and node.id != "__name__":
            _fail(node, f"dunder name {node.id!r} is not allowed")
        if node.id in SELF_NAMES and not isinstance(node.ctx, ast.Load):
            # Private attributes are allowed on self: binding any object to that name would open them all.
            _fail(node, f"assigning to {node.id!r} is not allowed")

    def check_Attribute(self, node: ast.Attribute) -> None:
        attr = node.attr
        on_self = isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")
        if attr.startswith("__") and attr not in ALLOWED_DUNDER_ATTRIBUTES:
            _fail(node, f"dunder attribute {attr!r} is not allowed")
        if attr.startswith("_") and not attr.startswith("__") and not on_self:
            _fail(node, f"private attribute {attr!r} is only allowed on self")
        if attr in FORBIDDEN_ATTRIBUTES:
            _fail(node, f"attribute {attr!r} is not allowed (file, native, frame or eval access)")
        if attr == "format" and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            _check_format_string(node, node.value.value)
        elif attr == "format" and not isinstance(node.value, ast.Constant):
            _fail(node, "str.format is only allowed on string literals; use an f-string")

    def check_FunctionDef(self, node: ast.FunctionDef) -> None:
        if node.name.startswith("__") and node.name not in ALLOWED_DUNDER_DEFINITIONS:
            _fail(node, f"defining {node.name!r} is not allowed")

    def check_ClassDef(self, node: ast.ClassDef) -> None:
        if any(keyword.arg == "metaclass" for keyword in node.keywords):
            _fail(node, "metaclasses are not allowed")
        if node.name.startswith("__"):
            _fail(node, f"class name {node.name!r} is not allowed")

    def check_AsyncFunctionDef(self, node: ast.AST) -> None:
        _fail(node, "async code is not allowed")

    check_Await = check_AsyncFor = check_AsyncWith = check_AsyncFunctionDef

    def check_Global(self, node: ast.Global) -> None:
        for name in node.names:
            if name.startswith("__"):
                _fail(node, f"global {name!r} is not allowed")

    def check_arg(self, node: ast.arg) -> None:
        if node.arg.startswith("__"):
            _fail(node, f"argument name {node.arg!r} is not allowed")
        if node.arg in SELF_NAMES and id(node) not in self.method_receivers:
            _fail(node, f"{node.arg!r} may only name the first parameter of a method")


def _check_module(node: ast.AST, module: str) -> None:
    if module not in IMPORTABLE:
        allowed = ", ".join(sorted(ALLOWED_MODULES))
        _fail(node, f"import of {module!r} is not allowed (allowed: {allowed})")


def _check_format_string(node: ast.AST, text: str) -> None:
    try:
        fields = [field for _, field, _, _ in string.Formatter().parse(text) if field]
    except ValueError as error:
        _fail(node, f"bad format string: {error}")
    for field in fields:
        if "." in field or "[" in field:
            _fail(node, f"format field {field!r} looks up attributes or items; use an f-string")


def _check_interface(tree: ast.Module) -> None:
    """The program defines Vision, Controller, PARAMS and STRATEGY at module level."""
    classes = {node.name: node for node in tree.body if isinstance(node, ast.ClassDef)}
    required = {"Vision": ("reset", "__call__"), "Controller": ("reset", "get_action")}
    for class_name, methods in required.items():
        if class_name not in classes:
            raise ValidationError(f"program must define class {class_name} at module level")
        defined = {n.name for n in classes[class_name].body if isinstance(n, ast.FunctionDef)}
        missing = [m for m in methods if m not in defined]
        if missing:
            raise ValidationError(f"class {class_name} must define {', '.join(missing)}")
    assigned = {
        target.id
        for node in tree.body
        if isinstance(node, (ast.Assign, ast.AnnAssign))
        for target in (node.targets if isinstance(node, ast.Assign) else [node.target])
        if isinstance(target, ast.Name)
    }
    for name in ("PARAMS", "STRATEGY"):
        if name not in assigned:
            raise ValidationError(f"program must assign {name} at module level")
