"""Which sandbox layers a run requires, and the lines that say which are missing.

Every layer of the policy process's jail is required: a layer a machine cannot provide (no Landlock
in its kernel, no permission for a network namespace) refuses the run, unless the user accepts that
weaker isolation by name (`--allow-weaker-sandbox netns,landlock`). Light on purpose: the config and
the commands import it before any simulator or native library is loaded.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping

from evo_aor.errors import SandboxRefused

# The jail's layers, in the order the policy process applies them, with what each one is.
LAYERS = {
    "rlimits": "resource limits",
    "netns": "empty network namespace",
    "landlock": "Landlock file-system rules",
    "seccomp": "seccomp system-call filter",
    "env": "empty environment",
}
FLAG = "--allow-weaker-sandbox"


def parse_layers(text: str | None) -> tuple[str, ...]:
    """Layer names from `netns,landlock` (None or empty: none); an unknown name is a ValueError."""
    names = tuple(dict.fromkeys(part.strip() for part in (text or "").split(",") if part.strip()))
    unknown = [name for name in names if name not in LAYERS]
    if unknown:
        raise ValueError(f"unknown sandbox layer(s) {', '.join(unknown)} (known: {', '.join(LAYERS)})")
    return names


def missing_layers(report: Mapping[str, str]) -> dict[str, str]:
    """Every required layer that a policy process's jail report does not show as on, with its status."""
    return {layer: str(report.get(layer, "not reported")) for layer in LAYERS if report.get(layer) != "on"}


def describe(missing: Mapping[str, str]) -> str:
    """`netns (unavailable: ...), landlock (off)`: missing layers on one line."""
    return ", ".join(f"{layer} ({status})" for layer, status in missing.items())


def refusal(missing: Mapping[str, str]) -> str:
    """Why a policy process may not run a program: the layers missing and how to accept them."""
    return (
        f"sandbox layer(s) missing in the policy process: {describe(missing)}; "
        f"{FLAG} {','.join(missing)} accepts weaker isolation"
    )


def check_reports(
    reports: Mapping[str, Mapping[str, str]], accepted: Iterable[str], say: Callable[[str], None] | None = None
) -> dict[str, str]:
    """The layers missing in the policy processes of `reports` ({where: jail report}) that the user
    accepted, {layer: status}, each said as one line (on stderr by default); raises SandboxRefused,
    whose `lines` say which, when a layer is missing that was not accepted."""
    accepted = set(accepted)
    lines, refused, weaker = [], [], {}
    for where, report in reports.items():
        place = f" on {where}" if len(reports) > 1 else ""
        for layer, status in missing_layers(report).items():
            verdict = f"accepted by {FLAG}" if layer in accepted else "not accepted"
            lines.append(f"sandbox: {layer} ({LAYERS[layer]}) is missing{place}: {status}; {verdict}")
            if layer in accepted:
                weaker.setdefault(layer, status)
            elif layer not in refused:
                refused.append(layer)
    if refused:
        raise SandboxRefused(
            lines,
            f"refusing to run programs with weaker isolation ({', '.join(refused)} missing); "
            f"pass {FLAG} {','.join(refused)} to accept it",
        )
    for line in lines:
        (say or _to_stderr)(line)
    return weaker


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def weaker_text(weaker: Mapping[str, str]) -> str:
    """One line for summaries and reports: which layers a run went without, by the user's choice."""
    return f"weaker isolation accepted: {describe(weaker)}" if weaker else "every layer on"
