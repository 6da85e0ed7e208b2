"""The ``hycosim`` command line: one sub-command per module in ``_COMMANDS``,
each with a ``register(subparsers)`` that sets ``func``. Only the module of the
command given is imported (``hycosim run`` never loads the sweep, the study or
their dependencies); ``hycosim --help``, no command or an unknown one registers
them all, so the help lists every command and an error names the choices."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import sys

__all__ = ["main", "positive_int"]

#: Sub-command -> the module whose ``register`` adds it (in the order of ``--help``).
_COMMANDS = {"run": "hycosim.studies.run", "sweep": "hycosim.studies.sweep",
             "study": "hycosim.studies.paper.study",
             "stability": "hycosim.studies.stability_report", "fmu": "hycosim.studies.fmu_cli",
             "animate": "hycosim.studies.animate", "run-ssp": "hycosim.studies.ssp_cli"}


def _parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser for ``argv``: with the module of its command alone if ``argv`` starts
    with one (the top level has no option but ``-h`` and ``--version``), else with every
    command."""
    from hycosim.studies import version

    ap = argparse.ArgumentParser(prog="hycosim", description="Hybrid-automaton and FMI "
                                 "co-simulation control studies.",
                                 epilog="`hycosim COMMAND --help` describes a command.")
    ap.add_argument("--version", action="version", version=f"hycosim {version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in argv[:1] if argv[:1] and argv[0] in _COMMANDS else _COMMANDS:
        module = importlib.import_module(_COMMANDS[name])
        module.register(sub)
        # the description is the module docstring's whole first paragraph (its first line
        # alone stops mid-sentence where the paragraph wraps)
        for parser in {id(p): p for p in sub.choices.values()}.values():
            if parser.description and parser.description.startswith(
                    _plain((module.__doc__ or "").splitlines()[0])):
                parser.description = _plain((module.__doc__ or "").split("\n\n")[0])
    return ap


def _plain(text: str) -> str:
    """reStructuredText of a docstring as plain text on one line."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text).replace("``", "")
    return " ".join(text.split())


def positive_int(*words: str):
    """An argparse ``type`` for an int >= 1 or one of ``words`` (returned as given): the
    option's error then reads ``must be an int >= 1 (or 'auto'); got '0'``.

    >>> positive_int("auto")("auto"), positive_int()("3")
    ('auto', 3)
    """
    def parse(text: str) -> int | str:
        if text in words:
            return text
        try:
            v = int(text)
        except ValueError:
            v = 0
        if v < 1:
            alt = "".join(f" or {w!r}" for w in words)
            raise argparse.ArgumentTypeError(f"must be an int >= 1{alt}; got {text!r}")
        return v

    parse.__name__ = "positive int"  # argparse names the type in some errors
    return parse


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that output folders are left as they were."""


def _terminate(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hycosim`` console script.

    Exit status: 0 success, 1 a run failed or the system refused a file
    operation, 2 bad input, 3 (``run``) an agent lost control, 130 / 143
    interrupted by SIGINT / SIGTERM. Errors are one line on stderr.

    Called with ``argv`` None (the process's own command line, as the console script
    does), a run in this process may hook the C library's ``exit()``
    (:mod:`studies.simulation`: an FMU's ``exit(3)`` becomes a failed run, exit 1); the
    process then ends here, after Python's ``atexit`` functions, with ``os._exit``, since
    the hook cannot be called once the interpreter is finalised.
    """
    _quiet_blas_threads()
    from . import simulation

    own = argv is None
    simulation.C_EXIT_HOOK_ALLOWED = own
    try:
        rc = _main(argv)
    except BaseException:
        if not (own and simulation.c_exit_hooked()):
            raise
        import traceback

        traceback.print_exc()
        rc = 1
    if own and (simulation.c_exit_hooked() or _native_work_abandoned()):
        _end_process(rc)
    return rc


#: OpenBLAS's idle worker threads wait for work this long (2**20 cycles, some 0.4 ms)
#: before they sleep, instead of its default 2**28 (some 0.1 s), unless the environment
#: says otherwise.
BLAS_THREAD_TIMEOUT = "20"


def _quiet_blas_threads() -> None:
    """Shorten OpenBLAS's busy wait after a threaded call, for this process and its
    children (it reads the variable when numpy loads it, so only if numpy is not loaded
    yet). An MPC design's products run on two threads here, after which the idle thread
    spun about 0.09 s of CPU at each command's start (a core the run could use); the
    threads and their results are the same (the numbers are those of before, bit for
    bit); a later threaded call wakes them."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", BLAS_THREAD_TIMEOUT)


def _native_work_abandoned() -> bool:
    """Whether work interrupted in native code still runs (a stability report's LAPACK
    call, :data:`studies.stability_report.ABANDONED`): finalising the interpreter beside it
    can crash the process, so it ends with :func:`_end_process`."""
    mod = sys.modules.get("hycosim.studies.stability_report")
    return bool(mod is not None and any(not done.is_set() for done in mod.ABANDONED))


def _end_process(rc: int) -> None:
    """End the process with ``rc`` after Python's ``atexit`` functions, without the C
    library's exit handlers."""
    import atexit

    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    atexit._run_exitfuncs()
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(rc)


def _where(exc: OSError, args) -> str:
    """Where a file operation that names no file failed (a full disk's ``write``): the
    command's output folder, if it has one and the message does not already name a file in
    it (the sweep's row store says which file)."""
    out = getattr(args, "out", None)
    if exc.filename is not None or not out or str(out) in str(exc):
        return ""
    from .output import shown

    return f" (writing into {shown(out)})"


def _main(argv: list[str] | None) -> int:
    from hycosim.automaton.exceptions import HycosimError, SimulationError

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--version"]:  # without importing every command
        from hycosim.studies import version

        print(f"hycosim {version()}")
        return 0
    args = _parser(argv).parse_args(argv)
    args.argv = argv  # recorded in what the command writes (studies.output.provenance)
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
        print(f"hycosim {args.command}: error: {exc}{_where(exc, args)}", file=sys.stderr)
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
