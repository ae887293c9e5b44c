"""Print the reliability table of README: the sandbox layers this machine gives a policy process,
then every hostile program, what was expected and what happened."""

from __future__ import annotations

import os
import platform

from harness import check, programs

from evo_aor.sandbox.client import probe_layers


def layers_line() -> str:
    """The jail report of a real policy process here, with the kernel and the user it ran as."""
    report = ", ".join(f"{layer} {status}" for layer, status in probe_layers().items())
    user = "root" if os.geteuid() == 0 else "an unprivileged user"
    return (
        f"Sandbox layers of a policy process on the machine that produced this table (Linux "
        f"{platform.release()}, Python {platform.python_version()}, as {user}): {report}."
    )


def main() -> None:
    print(layers_line())
    print()
    print("| program | expected | observed | ok |")
    print("|---|---|---|---|")
    for path in programs():
        verdict = check(path)
        observed = verdict.observed.replace("|", "/")[:140]
        print(f"| {verdict.name} | {verdict.expected} | {observed} | {'yes' if verdict.ok else 'NO'} |")


if __name__ == "__main__":
    main()
