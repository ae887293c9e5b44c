"""Program parsing: PARAMS, STRATEGY, normalised hashing and parameter rewriting."""

from __future__ import annotations

import gc
import sys
import threading
import time

import pytest
from support import ISLANDS, fixture_program

from evo_aor import syntax
from evo_aor.evolution.stats import wilson_interval
from evo_aor.program import Program
from evo_aor.sandbox.validate import ValidationError
from evo_aor.seeds import SeedRangeError, parse_seeds


def test_params_and_strategy_are_read_without_running_the_program():
    program = fixture_program("blind")
    assert program.params == {"down_steps": (8.0, 1.0, 50.0), "speed": (0.5, 0.0, 1.0)}
    assert program.integer_params == {"down_steps"}
    assert program.strategy == "move down blindly, then stop"


def test_code_hash_ignores_comments_formatting_docstrings_and_strategy_but_not_params():
    program = fixture_program("blind")
    cosmetic = program.source.replace('"""Never looks', '"""Another docstring. Never looks')
    cosmetic = cosmetic.replace("    def reset(self, camera):", "    # a comment\n    def reset(self, camera):  # more")
    cosmetic = cosmetic.replace('STRATEGY = "move down blindly, then stop"', "STRATEGY = 'renamed'")
    assert Program(cosmetic).code_hash == program.code_hash
    assert program.with_params({"speed": 0.25}).code_hash != program.code_hash


def test_with_params_rewrites_values_in_place_within_bounds():
    program = fixture_program("blind")
    child = program.with_params({"speed": 0.123456789, "down_steps": 12.7})
    assert child.params["speed"] == (0.123457, 0.0, 1.0)
    assert child.params["down_steps"] == (13.0, 1.0, 50.0)
    assert 'PARAMS = {"down_steps": (13, 1, 50), "speed": (0.123457, 0.0, 1.0)}' in child.source
    clamped = program.with_params({"speed": 7.0})
    assert clamped.params["speed"][0] == 1.0
    with pytest.raises(KeyError):
        program.with_params({"nope": 1.0})


def test_bad_params_are_rejected():
    source = fixture_program("blind").source
    with pytest.raises(ValidationError, match="must be \\(value, low, high\\)"):
        Program(source.replace('"speed": (0.5, 0.0, 1.0)', '"speed": 0.5'))
    with pytest.raises(ValidationError, match="dict literal"):
        Program(source.replace('PARAMS = {"down_steps"', 'PARAMS = dict(a=1) or {"down_steps"'))


def test_seed_ranges():
    assert parse_seeds("0:3") == [0, 1, 2]
    assert parse_seeds("7100000:7100002") == [7100000, 7100001]
    assert parse_seeds("4,2,9") == [4, 2, 9]
    assert parse_seeds("5") == [5]
    for bad in ("3:3", "5:1", "-1:4", "x", "", "1,1", "1:"):
        with pytest.raises(SeedRangeError):
            parse_seeds(bad)


def test_wilson_interval_matches_known_values():
    low, high = wilson_interval(14, 16)
    assert low == pytest.approx(0.6398, abs=1e-4) and high == pytest.approx(0.9650, abs=1e-4)
    assert wilson_interval(3, 3)[0] == pytest.approx(0.4385, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    # A lucky 3/3 must not outrank a measured 14/16 on the lower bound.
    assert wilson_interval(3, 3)[0] < wilson_interval(14, 16)[0]


class _Finaliser:
    """Cyclic garbage whose finaliser leaves more of itself and lets another thread run: every
    collection inside the AST constructor then switches threads mid-tree, as the engine's own
    garbage (futures, sockets) can."""

    renew = True

    def __init__(self):
        self.cycle = self

    def __del__(self):
        if _Finaliser.renew:
            _Finaliser()
        time.sleep(0)


@pytest.mark.slow
def test_programs_are_parsed_safely_from_several_threads_at_once():
    # CPython 3.11's AST constructor keeps one recursion counter per interpreter (cpython#106905):
    # unguarded, this fails with "SystemError: AST constructor recursion depth mismatch".
    program = (ISLANDS / "lift" / "grasp.py").read_text()
    large = "\n".join(f"def f{i}(x):\n    return [a + b * (c - d) for a, b, c, d in x if a > {i}]" for i in range(200))
    errors: list[BaseException] = []
    hashes: set[str] = set()

    def parse_many():
        for _ in range(20):
            try:
                syntax.parse(large)
                hashes.add(Program(program).code_hash)
            except BaseException as error:  # any failure of a thread is the finding
                errors.append(error)

    threshold, interval = gc.get_threshold(), sys.getswitchinterval()
    gc.set_threshold(10)
    sys.setswitchinterval(1e-6)
    _Finaliser.renew = True
    _Finaliser()
    try:
        threads = [threading.Thread(target=parse_many) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        _Finaliser.renew = False
        gc.set_threshold(*threshold)
        sys.setswitchinterval(interval)
        gc.collect()
    assert not errors, errors[:3]
    assert hashes == {Program(program).code_hash}
