"""The submit_program tool: its schema file, and the checks a reply must pass."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evo_aor.mutators.llm.edits import Edit
from evo_aor.mutators.llm.schema import (
    INPUT_SCHEMA,
    MAX_PROGRAM_CHARS,
    SUBMIT_PROGRAM_TOOL,
    SubmissionError,
    parse_submission,
    reply_schema_text,
)

REPO = Path(__file__).resolve().parents[1]
BASE = {"diagnosis": ["grasp_missed"], "reasoning": "closes early", "strategy": "wait for contact", "confidence": 0.6}


def test_the_committed_schema_file_is_the_tools_schema():
    assert (REPO / "prompts" / "reply.schema.json").read_text(encoding="utf-8") == reply_schema_text()
    document = json.loads(reply_schema_text())
    assert document["properties"] == INPUT_SCHEMA["properties"]
    assert document["required"] == ["diagnosis", "reasoning", "strategy", "confidence"]


def test_the_tool_schema_has_no_top_level_combinators():
    # The Messages API refuses oneOf/anyOf/allOf at the top of a tool's input_schema.
    assert SUBMIT_PROGRAM_TOOL["name"] == "submit_program"
    assert INPUT_SCHEMA["type"] == "object"
    assert not {"oneOf", "anyOf", "allOf"} & set(INPUT_SCHEMA)


def test_edits_submission_is_typed():
    submission = parse_submission({**BASE, "edits": [{"search": "a = 1", "replace": "a = 2"}], "extra": 1})
    assert submission.edits == (Edit("a = 1", "a = 2"),)
    assert submission.code is None
    assert submission.diagnosis == ("grasp_missed",)
    assert submission.confidence == 0.6


def test_code_submission_and_integer_confidence():
    submission = parse_submission({**BASE, "confidence": 1, "code": "STRATEGY = 'x'\n"})
    assert submission.code == "STRATEGY = 'x'\n"
    assert submission.edits is None
    assert submission.confidence == 1.0


def test_edits_sent_as_json_text_or_as_blocks_are_accepted():
    as_json = json.dumps([{"search": "a", "replace": "b"}])
    assert parse_submission({**BASE, "edits": as_json}).edits == (Edit("a", "b"),)
    blocks = "<<<<<<< SEARCH\na = 1\n=======\na = 2\n>>>>>>> REPLACE\n"
    assert parse_submission({**BASE, "edits": blocks}).edits == (Edit("a = 1\n", "a = 2\n"),)


@pytest.mark.parametrize(
    ("tool_input", "reason"),
    [
        ("not an object", "the input must be an object, not a string"),
        ({k: v for k, v in BASE.items() if k != "strategy"} | {"code": "x"}, "missing field 'strategy'"),
        (BASE, "give exactly one of 'edits' and 'code'"),
        ({**BASE, "code": "x", "edits": [{"search": "a", "replace": "b"}]}, "not both"),
        ({**BASE, "edits": []}, "'edits' is empty"),
        ({**BASE, "edits": [{"search": "a"}]}, "edit 1 must be an object with exactly 'search' and 'replace'"),
        ({**BASE, "edits": [{"search": "a", "replace": 3}]}, "edit 1: 'search' and 'replace' must be strings"),
        ({**BASE, "edits": [{"search": " ", "replace": "b"}]}, "edit 1: 'search' is empty"),
        ({**BASE, "edits": {"search": "a", "replace": "b"}}, "'edits' must be an array"),
        ({**BASE, "edits": "lower the gain"}, "'edits' must be an array"),
        ({**BASE, "code": 42}, "'code' must be a string, not a number"),
        ({**BASE, "code": "   "}, "'code' is empty"),
        ({**BASE, "code": "x" * (MAX_PROGRAM_CHARS + 1)}, f"'code' has {MAX_PROGRAM_CHARS + 1} characters"),
        ({**BASE, "confidence": "high", "code": "x"}, "'confidence' must be a number, not a string"),
        ({**BASE, "confidence": True, "code": "x"}, "'confidence' must be a number, not a boolean"),
        ({**BASE, "confidence": 1.5, "code": "x"}, r"'confidence' is 1.5; it must lie in \[0, 1\]"),
        ({**BASE, "confidence": -0.1, "code": "x"}, "'confidence' is -0.1"),
        ({**BASE, "confidence": float("nan"), "code": "x"}, "'confidence' is nan"),
        ({**BASE, "diagnosis": "grasp_missed", "code": "x"}, "'diagnosis' must be an array of strings"),
        ({**BASE, "diagnosis": [], "code": "x"}, "'diagnosis' is empty"),
        ({**BASE, "diagnosis": ["ok", ""], "code": "x"}, "'diagnosis' label 2 is blank"),
        ({**BASE, "diagnosis": ["x" * 81], "code": "x"}, "'diagnosis' label 1 has 81 characters"),
        ({**BASE, "reasoning": None, "code": "x"}, "'reasoning' must be a string, not null"),
        ({**BASE, "strategy": "", "code": "x"}, "'strategy' is empty"),
    ],
)
def test_bad_submissions_are_refused_with_a_one_line_reason(tool_input, reason):
    with pytest.raises(SubmissionError, match=reason) as caught:
        parse_submission(tool_input)
    assert "\n" not in str(caught.value)
