"""The `submit_program` tool through which a model answers, and the checks its input must pass."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from evo_aor.mutators.llm.edits import Edit, EditError, parse_search_replace_blocks
from evo_aor.sandbox.validate import MAX_SOURCE_BYTES

TOOL_NAME = "submit_program"
MAX_PROGRAM_CHARS = MAX_SOURCE_BYTES  # the sandbox refuses anything longer anyway
MAX_LABEL_CHARS = 80

# No oneOf/anyOf at the top: the Messages API refuses them in a tool's input_schema, so "exactly one
# of edits or code" is stated in the descriptions and enforced by parse_submission.
INPUT_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "diagnosis": {
            "type": "array",
            "items": {"type": "string", "minLength": 1, "maxLength": MAX_LABEL_CHARS},
            "minItems": 1,
            "description": "Short labels for what went wrong, dominant failure first "
            "(e.g. 'grasp_missed', 'vision_depth_offset').",
        },
        "reasoning": {
            "type": "string",
            "description": "The dominant failure mode; whether its root cause is in vision, controller logic or "
            "parameters; and the single most impactful change.",
        },
        "strategy": {"type": "string", "description": "One sentence naming the approach of the new program."},
        "confidence": {
            "type": "number",
            "minimum": 0,
            "maximum": 1,
            "description": "Probability that the change raises the success rate.",
        },
        "edits": {
            "type": "array",
            "minItems": 1,
            "items": {
                "type": "object",
                "properties": {
                    "search": {"type": "string", "description": "Exact lines of the parent, unique in it."},
                    "replace": {"type": "string", "description": "The lines that take their place."},
                },
                "required": ["search", "replace"],
                "additionalProperties": False,
            },
            "description": "SEARCH/REPLACE edits against the parent, applied in order (preferred). "
            "Give either edits or code, not both.",
        },
        "code": {
            "type": "string",
            "maxLength": MAX_PROGRAM_CHARS,
            "description": "The whole new program, only when edits would not do. Give either edits or code, not both.",
        },
    },
    "required": ["diagnosis", "reasoning", "strategy", "confidence"],
}

SUBMIT_PROGRAM_TOOL: dict[str, Any] = {
    "name": TOOL_NAME,
    "description": "Submit the diagnosis of the parent's failures and the rewritten policy program, "
    "as edits against the parent or as a whole file.",
    "input_schema": INPUT_SCHEMA,
}


def reply_schema_document() -> dict[str, Any]:
    """The schema as a standalone JSON Schema file (prompts/reply.schema.json, inbox requests)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "reply.json",
        "description": SUBMIT_PROGRAM_TOOL["description"] + " Exactly one of edits or code.",
        **INPUT_SCHEMA,
    }


def reply_schema_text() -> str:
    return json.dumps(reply_schema_document(), indent=2) + "\n"


class SubmissionError(ValueError):
    """A `submit_program` input is unusable; `str()` is one line naming the field and the fault."""


@dataclass(frozen=True)
class Submission:
    """A checked `submit_program` input: exactly one of `edits` and `code` is set."""

    diagnosis: tuple[str, ...]
    reasoning: str
    strategy: str
    confidence: float
    edits: tuple[Edit, ...] | None
    code: str | None


def parse_submission(tool_input: Any) -> Submission:
    """Check a tool input against the schema's rules and return it typed; raises SubmissionError."""
    if not isinstance(tool_input, dict):
        raise SubmissionError(f"the input must be an object, not {_type_name(tool_input)}")
    for name in INPUT_SCHEMA["required"]:
        if name not in tool_input:
            raise SubmissionError(f"missing field {name!r}")
    has_edits, has_code = tool_input.get("edits") is not None, tool_input.get("code") is not None
    if has_edits == has_code:
        raise SubmissionError("give exactly one of 'edits' and 'code'" + (", not both" if has_edits else ""))
    return Submission(
        diagnosis=_diagnosis(tool_input["diagnosis"]),
        reasoning=_text(tool_input, "reasoning"),
        strategy=_text(tool_input, "strategy"),
        confidence=_confidence(tool_input["confidence"]),
        edits=_edits(tool_input["edits"]) if has_edits else None,
        code=_code(tool_input["code"]) if has_code else None,
    )


def _diagnosis(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(label, str) for label in value):
        raise SubmissionError(f"'diagnosis' must be an array of strings, not {_type_name(value)}")
    if not value:
        raise SubmissionError("'diagnosis' is empty; name at least one failure mode")
    for number, label in enumerate(value, start=1):
        if not label.strip():
            raise SubmissionError(f"'diagnosis' label {number} is blank")
        if len(label) > MAX_LABEL_CHARS:
            raise SubmissionError(f"'diagnosis' label {number} has {len(label)} characters; at most {MAX_LABEL_CHARS}")
    return tuple(label.strip() for label in value)


def _text(tool_input: dict[str, Any], name: str) -> str:
    value = tool_input[name]
    if not isinstance(value, str):
        raise SubmissionError(f"{name!r} must be a string, not {_type_name(value)}")
    if not value.strip():
        raise SubmissionError(f"{name!r} is empty")
    return value.strip()


def _confidence(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SubmissionError(f"'confidence' must be a number, not {_type_name(value)}")
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise SubmissionError(f"'confidence' is {value}; it must lie in [0, 1]")
    return float(value)


def _edits(value: Any) -> tuple[Edit, ...]:
    if isinstance(value, str):
        value = _edits_from_text(value)
    if not isinstance(value, list):
        raise SubmissionError(f"'edits' must be an array of {{search, replace}} objects, not {_type_name(value)}")
    if not value:
        raise SubmissionError("'edits' is empty; give at least one edit, or 'code'")
    edits = []
    for number, item in enumerate(value, start=1):
        if not isinstance(item, dict) or set(item) != {"search", "replace"}:
            raise SubmissionError(f"edit {number} must be an object with exactly 'search' and 'replace'")
        if not isinstance(item["search"], str) or not isinstance(item["replace"], str):
            raise SubmissionError(f"edit {number}: 'search' and 'replace' must be strings")
        if not item["search"].strip():
            raise SubmissionError(f"edit {number}: 'search' is empty")
        edits.append(Edit(item["search"], item["replace"]))
    return tuple(edits)


def _edits_from_text(text: str) -> Any:
    """Models sometimes send an array as its JSON text, or as SEARCH/REPLACE blocks; accept both."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    try:
        blocks = parse_search_replace_blocks(text)
    except EditError as error:
        raise SubmissionError(f"'edits' is text but not valid SEARCH/REPLACE blocks: {error}") from None
    if not blocks:
        raise SubmissionError("'edits' must be an array of {search, replace} objects, not a string")
    return [{"search": edit.search, "replace": edit.replace} for edit in blocks]


def _code(value: Any) -> str:
    if not isinstance(value, str):
        raise SubmissionError(f"'code' must be a string, not {_type_name(value)}")
    if not value.strip():
        raise SubmissionError("'code' is empty")
    if len(value) > MAX_PROGRAM_CHARS:
        raise SubmissionError(f"'code' has {len(value)} characters; the limit is {MAX_PROGRAM_CHARS}")
    return value


def _type_name(value: Any) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number" if isinstance(value, int | float) else type(value).__name__
    )
