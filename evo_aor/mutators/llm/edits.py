"""Bounded rewrites: SEARCH/REPLACE edits applied to a parent program."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass


class EditError(ValueError):
    """An edit could not be applied or parsed; `str()` is one line naming the edit and the reason."""


@dataclass(frozen=True)
class Edit:
    """Replace the one occurrence of `search` in the program with `replace`."""

    search: str
    replace: str


def apply_edits(source: str, edits: Sequence[Edit]) -> str:
    """Apply `edits` in order, each to the result of the ones before it.

    Each search text must occur exactly once. An exact match is tried first; failing that, a match
    that ignores trailing whitespace and a uniform indentation difference (the replacement is then
    re-indented to the program's indentation), which forgives the usual slips of a model quoting code.
    """
    for number, edit in enumerate(edits, start=1):
        label = f"edit {number} of {len(edits)}"
        search = _normalize_newlines(edit.search)
        replace = _normalize_newlines(edit.replace)
        if not search.strip():
            raise EditError(f"{label}: the search text is empty")
        count = source.count(search)
        if count == 1:
            source = source.replace(search, replace, 1)
        elif count > 1:
            raise EditError(f"{label}: the search text occurs {count} times; include more lines to make it unique")
        else:
            source = _apply_loose(source, search, replace, label)
    return source


def _apply_loose(source: str, search: str, replace: str, label: str) -> str:
    lines = source.splitlines(keepends=True)
    wanted = _trim_blank_ends(search.splitlines())
    matches = [
        start for start in range(len(lines) - len(wanted) + 1) if _same_code(lines[start : start + len(wanted)], wanted)
    ]
    if not matches:
        first = wanted[0].strip()
        raise EditError(f"{label}: the search text was not found (it begins {first[:60]!r})")
    if len(matches) > 1:
        raise EditError(
            f"{label}: the search text matches {len(matches)} places when indentation is ignored; "
            "include more lines to make it unique"
        )
    start = matches[0]
    found = lines[start : start + len(wanted)]
    old_indent, new_indent = _indent(wanted), _indent([line.rstrip("\n") for line in found])
    reindented = [
        new_indent + line[len(old_indent) :] if line.startswith(old_indent) and line.strip() else line
        for line in _trim_blank_ends(replace.splitlines())
    ]
    ending = "\n" if found[-1].endswith("\n") else ""
    text = "\n".join(reindented) + ending if reindented else ""
    return "".join(lines[:start]) + text + "".join(lines[start + len(found) :])


def _same_code(found: list[str], wanted: list[str]) -> bool:
    """Equal once trailing whitespace is dropped and both blocks are shifted to a common margin."""
    found = [line.rstrip() for line in found]
    wanted = [line.rstrip() for line in wanted]
    found_indent, wanted_indent = _indent(found), _indent(wanted)
    return all(
        (not a and not b) or (a[len(found_indent) :] == b[len(wanted_indent) :] and bool(a) == bool(b))
        for a, b in zip(found, wanted, strict=True)
    )


def _indent(lines: list[str]) -> str:
    """The whitespace prefix shared by the non-blank lines."""
    prefixes = [line[: len(line) - len(line.lstrip())] for line in lines if line.strip()]
    if not prefixes:
        return ""
    shortest = min(prefixes, key=len)
    common = 0
    while common < len(shortest) and all(prefix[common] == shortest[common] for prefix in prefixes):
        common += 1
    return shortest[:common]


def _trim_blank_ends(lines: list[str]) -> list[str]:
    while lines and not lines[0].strip():
        lines = lines[1:]
    while lines and not lines[-1].strip():
        lines = lines[:-1]
    return lines


def _normalize_newlines(text: str) -> str:
    return text.replace("\r\n", "\n")


_SEARCH = re.compile(r"^\s*<{5,9} ?SEARCH\s*$")
_DIVIDER = re.compile(r"^\s*={5,9}\s*$")
_REPLACE = re.compile(r"^\s*>{5,9} ?REPLACE\s*$")


def parse_search_replace_blocks(text: str) -> list[Edit]:
    """Edits written as aider/OpenEvolve text blocks; anything outside the blocks is ignored.

    <<<<<<< SEARCH
    old lines
    =======
    new lines
    >>>>>>> REPLACE
    """
    edits: list[Edit] = []
    search: list[str] | None = None
    replace: list[str] | None = None
    for number, line in enumerate(_normalize_newlines(text).split("\n"), start=1):
        if search is None:
            if _SEARCH.match(line):
                search = []
            elif _DIVIDER.match(line) or _REPLACE.match(line):
                raise EditError(f"line {number}: {line.strip()!r} outside a SEARCH/REPLACE block")
        elif replace is None:
            if _DIVIDER.match(line):
                replace = []
            elif _SEARCH.match(line) or _REPLACE.match(line):
                raise EditError(f"line {number}: expected ======= before {line.strip()!r}")
            else:
                search.append(line)
        elif _REPLACE.match(line):
            edits.append(Edit(_block_text(search), _block_text(replace)))
            search = replace = None
        elif _SEARCH.match(line) or _DIVIDER.match(line):
            raise EditError(f"line {number}: expected >>>>>>> REPLACE before {line.strip()!r}")
        else:
            replace.append(line)
    if search is not None:
        raise EditError(f"block {len(edits) + 1} is not closed with >>>>>>> REPLACE")
    return edits


def _block_text(lines: list[str]) -> str:
    return "".join(line + "\n" for line in lines)
