"""Search configuration: one frozen dataclass, loadable from TOML, saved resolved with every run."""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import tomli_w

from evo_aor.sandbox.layers import parse_layers

MUTATORS = ("tune", "llm")
PHYSICS = ("lean", "robosuite")  # how a control step runs: the lean step, or robosuite's env.step
SELECTIONS = ("boltzmann", "rank")
RESTART_MODES = ("reseed", "explore")
EVIDENCE_PRESETS = ("paper", "standard", "full")  # evo_aor.mutators.llm.evidence.PRESETS
# Keys of earlier releases still read from config files: old key -> (new key, value mapping).
LEGACY_KEYS = {"oracle_diagnostics": ("evidence", {True: "full", False: "standard"})}
DEFAULT_MODEL = "claude-sonnet-5-5"  # the newest Sonnet the installed anthropic SDK lists


# Settings of where and how a run executes, not of what it searches: a resume may change them (both
# physics give the same episodes).
MACHINE_SETTINGS = ("islands_dir", "prompts_dir", "scheduler", "backend", "workers", "allow_weaker_sandbox", "physics")


# The config's fields by what they set: `--help` lists flags under these headings and a run's
# config.toml is written as these tables. A file may use the tables or flat keys, as earlier releases did.
SECTIONS = {
    "run": ("task", "mutator", "islands", "single_lineage", "independent", "seed"),
    "budgets": ("budget", "max_episodes", "max_llm_calls", "max_cost_usd"),
    "seeds": ("search_seeds", "selection_seeds", "held_out_seeds", "cascade_seeds"),
    "sampling": ("selection", "temperature", "temperature_period", "archive_parent_probability"),
    "restarts": ("migration_every", "stagnation_generations", "restart_mode", "periodic_reset_every"),
    "limits": (
        "horizon",
        "step_budget_ms",
        "step_hard_limit_s",
        "policy_load_limit_s",
        "episode_wall_limit_s",
        "watchdog_s",
        "worker_memory_mb",
        "allow_weaker_sandbox",
    ),
    "language_model": ("llm", "model", "proposals_in_flight", "repair_rounds", "llm_backoff_s"),
    "prompt_evidence": ("evidence", "failure_episodes"),
    "machine": ("workers", "backend", "scheduler", "physics", "islands_dir", "prompts_dir"),
}
SECTION_OF = {name: section for section, names in SECTIONS.items() for name in names}


class ConfigError(ValueError):
    """A bad configuration value or file; str is one line."""


@dataclass(frozen=True)
class SearchConfig:
    """Everything that defines a search run. Two runs with equal configs search the same way."""

    task: str = "stack"
    islands: int = 4
    mutator: str = "tune"
    llm: str = "anthropic"  # anthropic | inbox | replay:RUN_DIR
    model: str = DEFAULT_MODEL
    budget: int = 40  # candidates (children proposed), founders not counted
    max_episodes: int | None = None  # search and selection episodes, founders included
    max_llm_calls: int | None = None
    max_cost_usd: float | None = None
    workers: int = 2
    backend: str = "loky"  # loky | dask | inline
    scheduler: str | None = None  # dask: an address or "local"
    seed: int = 0  # the run's seed: parent sampling, seed splits, Optuna
    search_seeds: int = 16
    selection_seeds: int = 16
    held_out_seeds: int = 100
    cascade_seeds: int = 4
    migration_every: int = 5  # generations
    stagnation_generations: int = 6
    restart_mode: str = "reseed"  # reseed: a seed program of another family; explore: ask the mutator
    periodic_reset_every: int | None = None  # FunSearch-style reset of the worse half, in generations
    selection: str = "boltzmann"  # boltzmann | rank
    temperature: float = 0.1
    temperature_period: int = 50  # programs on an island over which the temperature anneals
    archive_parent_probability: float = 0.3  # draw a parent from the diversity archive this often
    single_lineage: bool = False  # the paper's AOR loop: one island, always mutate the current best
    independent: bool = False  # best of N: one island, every child from the founder, no memory of the others
    horizon: int | None = None  # episode horizon override (None: the task's default)
    physics: str = "lean"  # lean: the lean control step; robosuite: robosuite's own env.step
    step_budget_ms: float = 100.0
    step_hard_limit_s: float = 2.0  # a policy step longer than this is killed (timeout)
    policy_load_limit_s: float = 30.0  # start-up, module body, __init__ and reset
    episode_wall_limit_s: float = 1800.0
    watchdog_s: float | None = None  # a worker silent this long is hung (None: max(300, load limit + 60) s)
    worker_memory_mb: int = 8192
    # Sandbox layers a run may go without, e.g. "netns,landlock" (None: every layer is required and a
    # machine that lacks one refuses the run).
    allow_weaker_sandbox: str | None = None
    proposals_in_flight: int = 2  # concurrent LLM proposals
    repair_rounds: int = 2
    llm_backoff_s: float = 2.0  # after failed LLM calls, wait 1x, 2x, 4x... this before the next proposal
    failure_episodes: int = 3  # failure episodes (with frames) shown to an LLM per proposal
    evidence: str = "full"  # what prompts show: paper | standard | full (evo_aor.mutators.llm.evidence.PRESETS)
    islands_dir: str | None = None
    prompts_dir: str | None = None

    def __post_init__(self) -> None:
        problems = list(_problems(self))
        if problems:
            raise ConfigError(problems[0])

    @property
    def arm(self) -> str:
        """The search's shape: `islands`, `single` (the AOR loop) or `independent` (best of N)."""
        return "single" if self.single_lineage else "independent" if self.independent else "islands"

    def effective(self) -> SearchConfig:
        """The AOR loop and best-of-N mean one island, no migration, no restarts, no archive."""
        if self.arm == "islands":
            return self
        return replace(self, islands=1, archive_parent_probability=0.0, periodic_reset_every=None)

    @property
    def weaker_sandbox(self) -> tuple[str, ...]:
        """The layers named by `allow_weaker_sandbox`."""
        return parse_layers(self.allow_weaker_sandbox)

    def to_toml(self) -> str:
        """The config as TOML tables, one per section; unset (None) settings left out."""
        data = asdict(self)
        tables = {
            section: {name: data[name] for name in names if data[name] is not None}
            for section, names in SECTIONS.items()
        }
        return tomli_w.dumps(tables)

    def comparable(self) -> dict:
        """What must match for a resume: everything but where files are found and how episodes are run
        (the lean step and robosuite's give the same episodes)."""
        data = asdict(self)
        for key in MACHINE_SETTINGS:
            data.pop(key)
        return data

    def differences(self, other: SearchConfig, ignore: tuple[str, ...] = ()) -> list[str]:
        """The comparable settings in which `other` differs from this config, sorted."""
        mine, theirs = self.comparable(), other.comparable()
        return sorted(k for k, v in mine.items() if theirs[k] != v and k not in ignore)


def load_config_file(path: str | Path) -> dict:
    """Settings from a TOML file; unknown keys are an error."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no such config file: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as error:
        raise ConfigError(f"cannot read config {path}: {error}") from None
    try:
        return flat_settings(data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def merged_sections(data: dict) -> dict:
    """A parsed config file's section tables and flat keys in one dict, as recorded (for reading runs)."""
    flat = {key: value for key, value in data.items() if not (key in SECTIONS and isinstance(value, dict))}
    for section in SECTIONS.keys() & data.keys():
        if isinstance(data[section], dict):
            flat.update(data[section])
    return flat


def flat_settings(data: dict) -> dict:
    """Settings by field name from a parsed config file: its section tables and flat keys merged,
    keys of earlier releases renamed; an unknown key, or a key in another section's table, is an error."""
    for section in SECTIONS.keys() & data.keys():
        table = data[section]
        if not isinstance(table, dict):
            raise ConfigError(f"[{section}] must be a table of settings, got {table!r}")
        misplaced = sorted(key for key in table if SECTION_OF.get(key, section) != section)
        if misplaced:
            raise ConfigError(", ".join(f"{key} belongs in [{SECTION_OF[key]}]" for key in misplaced))
    flat = merged_sections(data)
    for old, (new, values) in LEGACY_KEYS.items():
        if old in flat and new not in flat:
            flat[new] = values[flat.pop(old)]
    unknown = sorted(set(flat) - SECTION_OF.keys())
    if unknown:
        raise ConfigError(f"unknown key(s): {', '.join(unknown)}")
    return flat


def make_config(**settings) -> SearchConfig:
    """A SearchConfig from keyword settings, with type errors turned into ConfigError."""
    try:
        return SearchConfig(**settings)
    except TypeError as error:
        raise ConfigError(str(error)) from None


def _problems(config: SearchConfig):
    positive = (
        "islands",
        "budget",
        "workers",
        "search_seeds",
        "cascade_seeds",
        "migration_every",
        "stagnation_generations",
        "temperature_period",
        "proposals_in_flight",
    )
    for name in positive:
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            yield f"{name} must be a positive integer, got {value!r}"
    for name in ("selection_seeds", "held_out_seeds", "repair_rounds", "failure_episodes", "seed"):
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            yield f"{name} must be a non-negative integer, got {value!r}"
    for name in ("max_episodes", "max_llm_calls", "periodic_reset_every", "horizon", "worker_memory_mb"):
        value = getattr(config, name)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            yield f"{name} must be a positive integer, got {value!r}"
    if config.watchdog_s is not None and not config.watchdog_s > 0:
        yield f"watchdog_s must be positive, got {config.watchdog_s!r}"
    if config.max_cost_usd is not None and not config.max_cost_usd > 0:
        yield f"max_cost_usd must be positive, got {config.max_cost_usd!r}"
    if config.single_lineage and config.independent:
        yield "single_lineage and independent are two different arms: choose one"
    if config.cascade_seeds > config.search_seeds:
        yield f"cascade_seeds ({config.cascade_seeds}) cannot exceed search_seeds ({config.search_seeds})"
    if config.mutator not in MUTATORS:
        yield f"unknown mutator {config.mutator!r} (known: {', '.join(MUTATORS)})"
    if config.selection not in SELECTIONS:
        yield f"unknown selection {config.selection!r} (known: {', '.join(SELECTIONS)})"
    if config.evidence not in EVIDENCE_PRESETS:
        yield f"unknown evidence preset {config.evidence!r} (known: {', '.join(EVIDENCE_PRESETS)})"
    if config.physics not in PHYSICS:
        yield f"unknown physics {config.physics!r} (known: {', '.join(PHYSICS)})"
    if config.restart_mode not in RESTART_MODES:
        yield f"unknown restart_mode {config.restart_mode!r} (known: {', '.join(RESTART_MODES)})"
    if config.backend not in ("loky", "dask", "inline"):
        yield f"unknown backend {config.backend!r} (known: loky, dask, inline)"
    if config.allow_weaker_sandbox is not None:
        if not isinstance(config.allow_weaker_sandbox, str):
            yield f"allow_weaker_sandbox must be layer names separated by commas, got {config.allow_weaker_sandbox!r}"
        else:
            try:
                parse_layers(config.allow_weaker_sandbox)
            except ValueError as error:
                yield f"allow_weaker_sandbox: {error}"
    if config.backend == "dask" and not config.scheduler:
        yield "the dask backend needs --scheduler ADDRESS or --scheduler local"
    if not (config.llm in ("anthropic", "inbox") or config.llm.startswith("replay:")):
        yield f"unknown llm backend {config.llm!r} (known: anthropic, inbox, replay:RUN_DIR)"
    if not 0.0 <= config.archive_parent_probability <= 1.0:
        yield f"archive_parent_probability must be in [0, 1], got {config.archive_parent_probability!r}"
    if not config.temperature > 0:
        yield f"temperature must be positive, got {config.temperature!r}"
    for name in ("step_budget_ms", "step_hard_limit_s", "policy_load_limit_s", "episode_wall_limit_s", "llm_backoff_s"):
        if not getattr(config, name) > 0:
            yield f"{name} must be positive, got {getattr(config, name)!r}"
