"""A policy program: one Python file holding a vision pipeline, a feature dict and a controller.

PROGRAM FORMAT (quoted by the prompts, $action and $gripper filled in by action_format; keep it true)

    STRATEGY = "top-down place, release 1 cm above cubeB"      # one sentence naming the approach
    PARAMS = {                                                 # name: (value, low, high)
        "approach_height": (0.10, 0.05, 0.20),
        "gain": (8.0, 2.0, 15.0),
    }
    P = {name: spec[0] for name, spec in PARAMS.items()}        # read constants from PARAMS

    class Vision:
        def reset(self, camera): ...          # camera.K, camera.T_cam_to_world, camera.backproject(...)
        def __call__(self, obs) -> dict:      # obs.rgb / obs.depth render lazily when first read
            return {"cubeA_pos": ..., "cubeA_detected": True, "eef_pos": obs.eef_pos, ...}

    class Controller:
        phase = "reach"                        # a string; "done" ends the episode
        def reset(self): ...
        def get_action(self, features) -> list:  # $action
            ...

- The Vision returns a dict with `<object>_pos` (world metres) and `<object>_detected` for the task's
  objects (named with the task) plus anything else the controller needs.
- The Controller turns features into an action: OSC_POSE deltas in the world frame, each in [-1, 1]
  (their scale: the Actions section). Out-of-range values are clamped, NaN/inf become 0,
  an exception in a step gives a zero-motion action; an action of another length is an exception.
  $gripper
- `obs` holds eef_pos, eef_quat (x, y, z, w), gripper_qpos, step, dt and camera; never ground truth.
- Imports: numpy, math, cv2, collections, dataclasses, typing, functools, itertools and evo_aor.vision.
  No files, network, processes, environment or introspection (dunder attributes, getattr, eval...).
- PARAMS is a dict literal of (value, low, high) numbers with low <= value <= high; the tune mutator
  searches inside those bounds, so choose them with care.
"""

from __future__ import annotations

import ast
import hashlib
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from evo_aor import syntax
from evo_aor.sandbox.validate import ValidationError, validate_source

ParamSpec = tuple[float, float, float]

# What the format says about actions, for a task with a gripper (True) and one without (False).
ACTIONS: dict[bool, dict[str, str]] = {
    True: {
        "action": "7 numbers: dx dy dz, rotation (axis-angle), gripper",
        "gripper": "The gripper: +1 closes, -1 opens.",
    },
    False: {
        "action": "6 numbers: dx dy dz, rotation (axis-angle); this task has no gripper",
        "gripper": "No gripper number: a tool is fixed to the arm.",
    },
}


def action_format(arms: int, has_gripper: bool) -> dict[str, str]:
    """The format's $action and $gripper for a task: ACTIONS, with one arm's numbers per arm on two-arm tasks."""
    words = dict(ACTIONS[has_gripper])
    if arms > 1:
        size = int(words["action"].split()[0])
        words["action"] = f"{arms * size} numbers: {arms} arms' actions, arm 0's first, each {words['action']}"
        words["gripper"] += f" `obs.arms[i]` holds arm i's eef_pos, eef_quat and gripper_qpos ({arms} arms)."
    return words


@dataclass(frozen=True)
class Program:
    """The source of a policy program and what can be read from it without running it."""

    source: str
    name: str = "program"
    path: str | None = None
    _tree: ast.Module = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", validate_source(self.source).tree)
        self.params  # noqa: B018  (validate PARAMS eagerly so a bad program fails on load)

    @classmethod
    def from_file(cls, path: str | Path) -> Program:
        path = Path(path)
        try:
            source = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ValidationError(f"no such program file: {path}") from None
        except (OSError, UnicodeDecodeError) as error:
            raise ValidationError(f"cannot read program {path}: {error}") from None
        return cls(source=source, name=path.stem, path=str(path))

    @cached_property
    def params(self) -> dict[str, ParamSpec]:
        """PARAMS as {name: (value, low, high)}, checked."""
        node = _module_assignment(self._tree, "PARAMS")
        try:
            raw = ast.literal_eval(node)
        except ValueError:
            raise ValidationError("PARAMS must be a dict literal of (value, low, high) numbers") from None
        if not isinstance(raw, dict):
            raise ValidationError("PARAMS must be a dict")
        params: dict[str, ParamSpec] = {}
        for name, spec in raw.items():
            if not isinstance(name, str):
                raise ValidationError(f"PARAMS key {name!r} must be a string")
            if not (isinstance(spec, tuple) and len(spec) == 3 and all(_is_number(v) for v in spec)):
                raise ValidationError(f"PARAMS[{name!r}] must be (value, low, high) numbers, got {spec!r}")
            value, low, high = (float(v) for v in spec)
            if not low <= value <= high:
                raise ValidationError(f"PARAMS[{name!r}] = {value} is outside its bounds [{low}, {high}]")
            params[name] = (value, low, high)
        return params

    @cached_property
    def integer_params(self) -> frozenset[str]:
        """PARAMS written with integer value and bounds; they stay integers when tuned."""
        node = _module_assignment(self._tree, "PARAMS")
        raw = ast.literal_eval(node)
        return frozenset(
            name for name, spec in raw.items() if all(isinstance(v, int) and not isinstance(v, bool) for v in spec)
        )

    @cached_property
    def strategy(self) -> str:
        node = _module_assignment(self._tree, "STRATEGY")
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str)):
            raise ValidationError("STRATEGY must be a string literal")
        return " ".join(node.value.split())

    @cached_property
    def code_hash(self) -> str:
        """Hash of the normalised code: the AST without comments, formatting, docstrings or STRATEGY."""
        return hashlib.sha256(normalised_code(self._tree).encode()).hexdigest()[:16]

    def with_params(self, values: dict[str, float]) -> Program:
        """The same program with new PARAMS values (bounds kept); used by the tune mutator."""
        unknown = set(values) - set(self.params)
        if unknown:
            raise KeyError(f"unknown PARAMS: {sorted(unknown)}")
        node = _module_assignment(self._tree, "PARAMS")
        lines = self.source.splitlines(keepends=True)
        replacements = []
        for key_node, value_node in zip(node.keys, node.values, strict=True):
            name = ast.literal_eval(key_node)
            if name in values:
                first = value_node.elts[0]
                text = _format_number(values[name], self.params[name], name in self.integer_params)
                replacements.append((first, text))
        # Replace from the end so earlier offsets stay valid.
        for element, text in sorted(replacements, key=lambda r: (r[0].lineno, r[0].col_offset), reverse=True):
            if element.lineno != element.end_lineno:
                raise ValidationError("a PARAMS value spans lines; cannot rewrite it")
            line = lines[element.lineno - 1]
            start, end = _char_offsets(line, element.col_offset, element.end_col_offset)
            lines[element.lineno - 1] = line[:start] + text + line[end:]
        return Program(source="".join(lines), name=self.name, path=None)


def normalised_code(tree: ast.Module) -> str:
    """A canonical text of a program's behaviour-relevant code, for duplicate detection."""
    tree = syntax.parse(ast.unparse(tree))  # a private copy
    tree.body = [node for node in tree.body if not _is_strategy_assignment(node)]
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and _is_docstring(body[0]):
            node.body = body[1:] or [ast.Pass()]
    return ast.unparse(tree)


def _is_docstring(node: ast.AST) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def _is_strategy_assignment(node: ast.AST) -> bool:
    return isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "STRATEGY" for t in node.targets)


def _module_assignment(tree: ast.Module, name: str) -> ast.expr:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return node.value
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == name:
            if node.value is None:
                break
            return node.value
    raise ValidationError(f"program must assign {name} at module level")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _format_number(value: float, spec: ParamSpec, integer: bool) -> str:
    value = min(max(float(value), spec[1]), spec[2])
    if integer:
        return str(round(value))
    return repr(round(value, 6))


def _char_offsets(line: str, start_byte: int, end_byte: int) -> tuple[int, int]:
    """AST column offsets are UTF-8 byte offsets; convert them to str indices."""
    encoded = line.encode("utf-8")
    return len(encoded[:start_byte].decode("utf-8")), len(encoded[:end_byte].decode("utf-8"))
