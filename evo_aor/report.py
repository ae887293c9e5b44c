"""One self-contained HTML report of a run: `python -m evo_aor.report RUN_DIR [--out report.html]`.

The page itself is built by `evo_aor.analysis.report`.
"""

from __future__ import annotations

import sys

from evo_aor.analysis.report import write_report
from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.paths import existing_path


def _parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m evo_aor.report", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a run directory (results/<run-id>)")
    parser.add_argument("--out", help="the HTML file to write (default RUN_DIR/report.html)")
    parser.add_argument("--failures", type=int, default=2, help="failed episodes of the best to show (default 2)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not existing_path(args.run_dir).is_dir():
        raise UsageError(f"no such run directory: {args.run_dir}")
    if args.failures < 0:
        raise UsageError(f"--failures must be 0 or more, got {args.failures}")
    path = write_report(args.run_dir, args.out, args.failures)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
