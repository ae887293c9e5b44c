"""SEARCH/REPLACE edits: exact and forgiving matches, clear refusals, and the text block format."""

from __future__ import annotations

import pytest

from evo_aor.mutators.llm.edits import Edit, EditError, apply_edits, parse_search_replace_blocks

PARENT = """STRATEGY = "top-down grasp"
PARAMS = {"gain": (8.0, 2.0, 15.0)}


class Controller:
    phase = "reach"

    def get_action(self, features):
        if self.phase == "reach":
            return [0, 0, -1, 0, 0, 0, -1]
        return [0, 0, 0, 0, 0, 0, 1]
"""


def test_exact_edits_apply_in_order():
    edits = [Edit('phase = "reach"\n', 'phase = "approach"\n'), Edit('== "reach":', '== "approach":')]
    result = apply_edits(PARENT, edits)
    assert result == PARENT.replace('"reach"', '"approach"')


def test_a_later_edit_sees_the_text_an_earlier_one_wrote():
    result = apply_edits(PARENT, [Edit("(8.0, 2.0, 15.0)", "(9.0, 2.0, 15.0)"), Edit("(9.0, 2.0", "(9.5, 2.0")])
    assert '"gain": (9.5, 2.0, 15.0)' in result


def test_search_quoted_without_indentation_is_matched_and_the_replacement_reindented():
    search = 'if self.phase == "reach":\n    return [0, 0, -1, 0, 0, 0, -1]\n'
    replace = 'if self.phase == "reach":\n    z = -0.5\n    return [0, 0, z, 0, 0, 0, -1]\n'
    result = apply_edits(PARENT, [Edit(search, replace)])
    assert (
        '        if self.phase == "reach":\n            z = -0.5\n            return [0, 0, z, 0, 0, 0, -1]\n' in result
    )
    assert result.endswith("        return [0, 0, 0, 0, 0, 0, 1]\n")


def test_trailing_whitespace_and_over_indentation_are_forgiven():
    search = '            if self.phase == "reach":   \n                return [0, 0, -1, 0, 0, 0, -1]\t\n'
    replace = '            if self.phase == "reach":\n                return [0, 0, -0.5, 0, 0, 0, -1]\n'
    result = apply_edits(PARENT, [Edit(search, replace)])
    assert '        if self.phase == "reach":\n            return [0, 0, -0.5, 0, 0, 0, -1]\n' in result


def test_a_loose_match_can_delete_lines():
    result = apply_edits(PARENT, [Edit('  phase = "reach"  \n', "")])  # indentation and trailing spaces differ
    assert result == PARENT.replace('    phase = "reach"\n', "")


def test_the_last_line_without_a_newline_can_be_replaced():
    result = apply_edits("a = 1\nb = 2", [Edit("b = 2\n", "b = 3\n")])
    assert result == "a = 1\nb = 3"


def test_crlf_in_edits_is_read_as_lf():
    result = apply_edits(PARENT, [Edit('phase = "reach"\r\n', 'phase = "grasp"\r\n')])
    assert 'phase = "grasp"\n' in result
    assert "\r" not in result


def test_missing_search_text_names_the_edit_and_its_first_line():
    with pytest.raises(EditError) as caught:
        apply_edits(PARENT, [Edit("STRATEGY", "STRATEGY"), Edit("    def reset(self):\n        pass\n", "")])
    message = str(caught.value)
    assert message.startswith("edit 2 of 2: the search text was not found")
    assert "def reset(self):" in message
    assert "\n" not in message


def test_ambiguous_exact_search_is_refused_with_the_count():
    with pytest.raises(EditError, match=r"^edit 1 of 1: the search text occurs 2 times"):
        apply_edits(PARENT, [Edit("return [0, 0, ", "return [1, 1, ")])


def test_ambiguous_loose_search_is_refused():
    source = "def f():\n    x = 1\n\ndef g():\n        x = 1\n"
    with pytest.raises(EditError, match=r"matches 2 places when indentation is ignored"):
        apply_edits(source, [Edit("x = 1  \n", "x = 2\n")])


def test_empty_search_is_refused():
    with pytest.raises(EditError, match=r"^edit 1 of 1: the search text is empty"):
        apply_edits(PARENT, [Edit("  \n", "x = 1\n")])


BLOCKS = """I will lower the approach.

```python
<<<<<<< SEARCH
            return [0, 0, -1, 0, 0, 0, -1]
=======
            return [0, 0, -0.5, 0, 0, 0, -1]
>>>>>>> REPLACE
```

<<<<<<< SEARCH
STRATEGY = "top-down grasp"
=======
STRATEGY = "slow top-down grasp"
>>>>>>> REPLACE
"""


def test_text_blocks_parse_into_edits_that_apply():
    edits = parse_search_replace_blocks(BLOCKS)
    assert edits == [
        Edit("            return [0, 0, -1, 0, 0, 0, -1]\n", "            return [0, 0, -0.5, 0, 0, 0, -1]\n"),
        Edit('STRATEGY = "top-down grasp"\n', 'STRATEGY = "slow top-down grasp"\n'),
    ]
    result = apply_edits(PARENT, edits)
    assert 'STRATEGY = "slow top-down grasp"' in result
    assert "-0.5" in result


def test_a_block_with_an_empty_replacement_deletes():
    (edit,) = parse_search_replace_blocks("<<<<<<< SEARCH\nx = 1\n=======\n>>>>>>> REPLACE\n")
    assert edit == Edit("x = 1\n", "")


def test_text_without_blocks_gives_no_edits():
    assert parse_search_replace_blocks("just prose, no edits") == []


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("<<<<<<< SEARCH\nx = 1\n=======\nx = 2\n", "block 1 is not closed"),
        ("<<<<<<< SEARCH\nx = 1\n>>>>>>> REPLACE\n", "line 3: expected ======= before"),
        ("=======\n", "line 1: '=======' outside a SEARCH/REPLACE block"),
        ("<<<<<<< SEARCH\na\n=======\nb\n<<<<<<< SEARCH\n", "line 5: expected >>>>>>> REPLACE before"),
    ],
)
def test_malformed_blocks_are_refused_with_the_line(text, reason):
    with pytest.raises(EditError, match=reason):
        parse_search_replace_blocks(text)
