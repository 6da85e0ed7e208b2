"""The ``hycosim`` command line: one sub-command per module in ``_COMMANDS``,
each with a ``register(subparsers)`` that sets ``func``; heavy imports happen
inside the commands, so ``hycosim --help`` stays fast."""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main"]

_COMMANDS = ["studies.run", "studies.sweep", "studies.paper.study", "studies.stability_report",
             "studies.fmu_cli"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hycosim", description="Hybrid-automaton and FMI "
                                 "co-simulation control studies.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hycosim`` console script."""
    from automaton.exceptions import HycosimError

    args = _parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HycosimError as exc:
        print(f"hycosim {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
