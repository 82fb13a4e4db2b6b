"""A small progress line with rate and ETA for long loops (stderr, one line, rewritten), and
the channel through which a study's job reports its steps to the study (``reporting_to``)."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

Clock = Callable[[], float]  # seconds, monotonic; injected so that tests need not wait
LINE_WIDTH = 200  # characters of the line drawn (a terminal wraps what is longer)
# How far the ETA shown may move between two redraws: within a factor of the previous one
# less the time since (Progress.shown_eta); below ETA_FREE_S it may grow to that times the
# factor, since the factor of a few seconds is a few seconds.
ETA_JUMP = 1.5
ETA_FREE_S = 10.0

# Where every Progress of this process reports (done, total), set by ``reporting_to``.
_report: Callable[[int, int], None] | None = None


class Progress:
    """``with Progress(total, "evaluate") as bar: ... bar.advance()``."""

    def __init__(self, total: int, label: str, unit: str = "job", stream: TextIO | None = None,
                 start_at: int = 0, enabled: bool = True, clock: Clock = time.perf_counter,
                 remaining: Callable[[], float | None] | None = None):
        """``start_at``: work already done before this run (a resumed job); the rate and the
        ETA count only what this run does. ``enabled=False`` draws nothing. ``remaining``:
        the seconds left, from a model of the work (the study's); without it the ETA
        extrapolates the rate of ``unit``s. Either way the ETA shown is smoothed between
        redraws (``shown_eta``)."""
        self.enabled = enabled
        self.total = max(total, 1)
        self.label = label
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.done = start_at
        self._start_at = start_at
        self._clock = clock
        self._remaining = remaining
        self.start = clock()
        self._last_draw = -float("inf")
        self._shown: tuple[float, float] | None = None  # (the ETA last drawn, when)

    def __enter__(self) -> Progress:
        self._draw(force=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.enabled:
            return
        self._draw(force=True)
        self.stream.write("\n")
        self.stream.flush()

    def advance(self, n: int = 1, note: str = "") -> None:
        self.done += n
        if _report is not None:
            _report(self.done, self.total)
        self._draw(note=note)

    def refresh(self, note: str = "") -> None:
        """Draw the line again (at most five times a second) without advancing."""
        self._draw(note=note)

    def line(self, note: str = "") -> str:
        """The line as it would be drawn now."""
        return self._line(note)[0]

    def shown_eta(self, left: float | None, now: float) -> float | None:
        """The ETA to show for the estimate ``left`` (None: unknown) at ``now``: ``left``
        itself at the first redraw, when it is unknown and when nothing is left (0), else
        ``left`` clipped to [p / ETA_JUMP, max(p, ETA_FREE_S) · ETA_JUMP], p being the ETA last
        drawn less the seconds since. So one poll's outlier (a job's first report, a job that
        ends far from its expected cost) moves the line by at most that factor, and a lasting
        change gets there within a few redraws."""
        if left is None or left <= 0 or self._shown is None:
            return left
        shown, at = self._shown
        projected = max(shown - (now - at), 0.0)
        return min(max(left, projected / ETA_JUMP), max(projected, ETA_FREE_S) * ETA_JUMP)

    def _line(self, note: str) -> tuple[str, float | None]:
        now = self._clock()
        elapsed = now - self.start
        rate = (self.done - self._start_at) / elapsed if elapsed > 0 else 0.0
        if self._remaining is not None:
            left = self._remaining()
            speed = ""
        else:
            left = (self.total - self.done) / rate if rate > 0 else None
            speed = f", {rate:6.2f} {self.unit}/s"
        left = self.shown_eta(left, now)
        eta = "    ?" if left is None else f"{left:5.0f}s"
        text = (f"{self.label}: {self.done}/{self.total} {self.unit}s "
                f"[{elapsed:5.0f}s elapsed{speed}, ETA {eta}] {note}")
        return text[:LINE_WIDTH], left

    def _draw(self, force: bool = False, note: str = "") -> None:
        if not self.enabled:
            return
        now = self._clock()
        if not force and now - self._last_draw < 0.2 and self.done < self.total:
            return
        self._last_draw = now
        text, left = self._line(note)
        if left is not None:
            self._shown = (left, now)
        self.stream.write("\r" + text)
        self.stream.flush()


@contextlib.contextmanager
def reporting_to(path: Path, every_s: float = 1.0,
                 clock: Clock = time.monotonic) -> Iterator[None]:
    """While inside, every ``Progress`` of this process (a trainer's steps) writes
    ``{"done": d, "total": t}`` to ``path`` — at most once per ``every_s`` and at its last
    step — for the study's progress line; the file is removed on leaving. Writing is best
    effort: a job never fails for its progress report (``read_progress`` skips a torn one)."""
    global _report
    path = Path(path)
    last = -float("inf")

    def report(done: int, total: int) -> None:
        nonlocal last
        now = clock()
        if now - last < every_s and done < total:
            return
        last = now
        with contextlib.suppress(OSError):
            path.write_text(json.dumps({"done": done, "total": total}), encoding="utf-8")

    previous, _report = _report, report
    try:
        yield
    finally:
        _report = previous
        with contextlib.suppress(OSError):
            path.unlink(missing_ok=True)


def read_progress(path: Path) -> tuple[int, int] | None:
    """(steps done, steps in all) that a job reported to ``path``, or None: no report yet, or
    one being written."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        done, total = int(data["done"]), int(data["total"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return (done, total) if total > 0 else None
