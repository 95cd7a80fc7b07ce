"""Progress on stderr for long work: a live line on a terminal, a plain line every ``EVERY`` seconds
otherwise, so that CI logs show that a 100 s fit is still going (and nothing else in them changes)."""

from __future__ import annotations

import os
import sys
import threading
import time

#: seconds between plain progress lines when stderr is not a terminal
EVERY = float(os.environ.get("DSBENCH_PROGRESS_EVERY", "30"))


def _is_tty(stream) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


class Ticker:
    """``with Ticker("fitting il2s on lasa/GShape"):`` says on stderr, with the seconds elapsed, that
    the work goes on. ``what`` may be a callable (re-read at each tick, e.g. a job count). On a
    terminal the line is a tqdm bar, so that it stacks with the bars learners draw themselves."""

    def __init__(self, what, *, enabled: bool = True, stream=None, tty: bool | None = None):
        self.what = what
        self.stream = stream or sys.stderr
        self.tty = _is_tty(self.stream) if tty is None else tty
        self.enabled = enabled
        self._stop = threading.Event()
        self._thread = None
        self._bar = None
        self._t0 = 0.0

    def _text(self) -> str:
        return self.what() if callable(self.what) else self.what

    def _say(self) -> None:
        try:
            if self._bar is not None:
                self._bar.set_description_str(self._text(), refresh=True)
            else:
                self.stream.write(f"{self._text()} ... {time.monotonic() - self._t0:.0f} s\n")
                self.stream.flush()
        except (OSError, ValueError):  # stderr closed or a broken pipe: progress is not worth an error
            self._stop.set()

    def _loop(self) -> None:
        interval = 1.0 if self.tty else EVERY
        while not self._stop.wait(interval):
            self._say()

    def __enter__(self) -> "Ticker":
        self._t0 = time.monotonic()
        if self.enabled:
            if self.tty:
                from tqdm import tqdm

                self._bar = tqdm(desc=self._text(), bar_format="{desc} ... {elapsed}", leave=False, file=self.stream)
            self._thread = threading.Thread(target=self._loop, name="dsbench-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self._bar.close()  # leave=False: the live line goes, what the command prints stays


class _PlainBar:
    """tqdm's interface as ``run_jobs`` uses it, for a log file: a ticker line with the job count."""

    def __init__(self, total: int, unit: str, enabled: bool):
        self.n, self.total, self.unit = 0, total, unit
        self._ticker = Ticker(lambda: f"{self.n}/{self.total} {self.unit}s done", enabled=enabled and total > 0,
                              tty=False).__enter__()

    def update(self, n: int = 1) -> None:
        self.n += n

    def write(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        self._ticker.__exit__(None, None, None)


def job_bar(total: int, *, enabled: bool = True, unit: str = "job"):
    """A tqdm bar on a terminal; elsewhere a plain line every ``EVERY`` s. ``enabled=False`` (``-q``)
    shows no progress, only the lines written through ``write``."""
    if _is_tty(sys.stderr):
        from tqdm import tqdm

        return tqdm(total=total, disable=not enabled, unit=unit, dynamic_ncols=True)
    return _PlainBar(total, unit, enabled)
