"""One progress helper for every command: a bar with ETA on a terminal, sparse lines elsewhere.

On a terminal it is a tqdm bar. In a log (stderr not a terminal: CI, a pipe, a sweep's
nohup) a bar's carriage returns make a mess, so it writes one plain line at most every
``interval`` seconds and a last one when it closes. The ETA is the mean rate since the
start (tqdm's ``smoothing=0``): the first items of a study or sweep carry start-up costs,
and a moving average over them reads far off.

>>> with progress(total=40, desc="study", unit="run") as bar:   # doctest: +SKIP
...     for case in cases:
...         run(case)
...         bar.update(1, note=case.name)
"""

from __future__ import annotations

import sys
import time
from typing import IO

__all__ = ["Progress", "progress", "hms"]


def hms(seconds: float) -> str:
    """``seconds`` as ``H:MM:SS`` (rounded to the second)."""
    s = max(0, round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """Progress of ``total`` items of work; see :func:`progress`.

    Parameters
    ----------
    total : int
        Items in all (runs, frames, steps); 0 or less draws a counter without ETA.
    desc : str
        What is being done, the line's first word(s).
    unit : str
        The item's name ("run", "frame", "step").
    enabled : bool, optional
        ``False`` for silence; default: on.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    tty : bool, optional
        Draw a bar (default: whether ``stream`` is a terminal).
    interval : float
        Seconds between two plain lines when not drawing a bar.
    done : int
        Items already done before this start (a resumed sweep); they count toward the
        total but not toward the rate.
    """

    def __init__(self, total: int, desc: str, unit: str = "it", *, enabled: bool = True,
                 stream: IO[str] | None = None, tty: bool | None = None,
                 interval: float = 10.0, done: int = 0):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = bool(tty if tty is not None else getattr(self.stream, "isatty", bool)())
        self.interval = interval
        self.done, self.new = int(done), 0
        self.t0 = time.perf_counter()
        self._last = self.t0
        self._bar = None
        if self.enabled and self.tty:
            from tqdm import tqdm  # the bar only where someone watches it

            self._bar = tqdm(total=self.total or None, initial=self.done, desc=desc, unit=unit,
                             file=self.stream, smoothing=0, dynamic_ncols=True, leave=True)

    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self.t0

    def eta(self) -> float | None:
        """Seconds left at the mean rate since the start; None before the first item."""
        if self.new == 0 or self.total <= 0:
            return None
        return self.elapsed() / self.new * max(0, self.total - self.done)

    def update(self, n: int = 1, note: str | None = None) -> None:
        """``n`` more items done; ``note`` (e.g. the run just finished) goes on the line."""
        self.done += n
        self.new += n
        if not self.enabled:
            return
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(n)
            return
        now = time.perf_counter()
        if now - self._last >= self.interval or (self.total > 0 and self.done >= self.total):
            self._last = now
            self._line(note)

    def write(self, message: str) -> None:
        """A message on its own line, without breaking the bar."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(message, file=self.stream)
        else:
            self.stream.write(message + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the bar (or write the last line if the last update did not)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
        elif self._last != time.perf_counter() and not (self.total > 0 and
                                                         self.done >= self.total):
            self._line(None)
        self.enabled = False

    def _line(self, note: str | None) -> None:
        of = f"/{self.total}" if self.total > 0 else ""
        eta = self.eta()
        tail = f", ETA {hms(eta)}" if eta is not None and self.done < self.total else ""
        extra = f" ({note})" if note else ""
        self.stream.write(f"{self.desc}: {self.done}{of} {self.unit}s, "
                          f"{hms(self.elapsed())} elapsed{tail}{extra}\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(total: int, desc: str, unit: str = "it", **kwargs) -> Progress:
    """A :class:`Progress` to use as a context manager; keywords as its parameters."""
    return Progress(total, desc, unit, **kwargs)
