"""The ``hycosim`` command line: one sub-command per module in ``_COMMANDS``,
each with a ``register(subparsers)`` that sets ``func``; heavy imports happen
inside the commands, so ``hycosim --help`` stays fast."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

__all__ = ["main"]

_COMMANDS = ["studies.run", "studies.sweep", "studies.paper.study", "studies.stability_report",
             "studies.fmu_cli", "studies.animate", "studies.ssp_cli"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hycosim", description="Hybrid-automaton and FMI "
                                 "co-simulation control studies.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return ap


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that output folders are left as they were."""


def _terminate(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hycosim`` console script.

    Exit status: 0 success, 1 a run failed or the system refused a file
    operation, 2 bad input, 3 (``run``) an agent lost control, 130 / 143
    interrupted by SIGINT / SIGTERM. Errors are one line on stderr.
    """
    from automaton.exceptions import HycosimError, SimulationError

    args = _parser().parse_args(argv)
    try:
        old = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread
        old = None
    try:
        return int(args.func(args) or 0)
    except SimulationError as exc:  # a run failed part-way (hycosim run reports its own)
        print(f"hycosim {args.command}: failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    except HycosimError as exc:
        print(f"hycosim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"hycosim {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        term = isinstance(exc, _Terminated)
        print(f"hycosim {args.command}: interrupted by {'SIGTERM' if term else 'SIGINT'}; "
              f"nothing written", file=sys.stderr)
        return 143 if term else 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
