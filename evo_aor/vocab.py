"""The words the run database and every module share, each defined once.

They are `StrEnum`s: a member is its string (`Status.EVALUATED == "evaluated"`), so rows written by
earlier releases read back unchanged and a member can be written wherever a string was.
"""

from __future__ import annotations

from enum import StrEnum


class Split(StrEnum):
    """Seed sets of a run (see evo_aor.evolution.splits)."""

    SEARCH = "search"  # every candidate runs them (the first ones are the cascade)
    SELECTION = "selection"  # fresh seeds a program runs before it may become an island best
    HELD_OUT = "held_out"  # scored once at the end, for the finals only
    EVIDENCE = "evidence"  # a parent re-run with key frames for a proposal's prompt (never stored)


class Role(StrEnum):
    """Why a program is being evaluated."""

    FOUNDER = "founder"
    CHILD = "child"
    FINAL = "final"


class Stage(StrEnum):
    """The seed set a candidate is running now."""

    CASCADE = "cascade"
    SEARCH = "search"
    SELECTION = "selection"
    HELD_OUT = "held_out"

    @property
    def split(self) -> Split:
        return Split.SEARCH if self is Stage.CASCADE else Split(self.value)


class Status(StrEnum):
    """A program's state in the run database."""

    EVALUATING = "evaluating"
    EVALUATED = "evaluated"
    STOPPED = "stopped"  # by the cascade, or by the episode budget
    DUPLICATE = "duplicate"  # the same normalised code as an earlier program: not evaluated
    REJECTED = "rejected"  # it could not start (its smoke step failed)


class Kind(StrEnum):
    """How a program came to be."""

    FOUNDER = "founder"  # a seed program from islands/<task>/
    TUNE = "tune"
    REFLECT = "reflect"
    CROSSOVER = "crossover"
    EXPLORE = "explore"
    MIGRATION = "migration"  # a copy of another island's best
    RESEED = "reseed"  # a copy of a founder, placed by a restart or a reset


# Copies share their original's episodes and were not proposed by a mutator.
COPY_KINDS = frozenset({Kind.MIGRATION, Kind.RESEED})


class CallKind(StrEnum):
    """What an LLM request asks for."""

    REFLECT = "reflect"
    CROSSOVER = "crossover"
    EXPLORE = "explore"
    REPAIR = "repair"


class Event(StrEnum):
    """Rows of the run's events table."""

    START = "start"
    RESUME = "resume"
    STOP = "stop"
    BUDGET = "budget"
    FAILED = "failed"
    NEW_BEST = "new_best"
    ARCHIVE = "archive"
    MIGRATION = "migration"
    MIGRATION_SKIPPED = "migration_skipped"
    RESTART = "restart"
    REJECTION = "rejection"
    DUPLICATE = "duplicate"
    DROPPED = "dropped"
    CASCADE_STOP = "cascade_stop"
    WORKER_LOST = "worker_lost"
    WATCHDOG = "watchdog"
    MUTATOR_ERROR = "mutator_error"


class FailureMode(StrEnum):
    """The category of a failed episode (evo_aor.sim.diagnostics and the sandbox name them)."""

    NO_STEPS = "no_steps"
    EXCEPTIONS = "exceptions"
    NEVER_REACHED = "never_reached"
    NO_CONTACT = "no_contact"
    INCOMPLETE = "incomplete"
    GRASP_MISS = "grasp_miss"
    PUSHED_TARGET = "pushed_target"
    LIFT_FAILED = "lift_failed"
    DROPPED = "dropped"
    NEVER_RELEASED = "never_released"
    FINGERS_HIT_TARGET = "fingers_hit_target"
    MISPLACED = "misplaced"
    ARM_COLLISION = "arm_collision"
    JOINT_LIMIT = "joint_limit"
    TIMEOUT = "timeout"
    CRASH = "crash"
    REJECTED = "rejected"
    PROTOCOL = "protocol"
    SANDBOX = "sandbox"  # the worker's policy process lacked a required sandbox layer: nothing ran
