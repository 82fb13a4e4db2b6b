"""Progress with rate and ETA for long loops, and the channel through which a study's job
reports its steps to the study (``reporting_to``).

On a terminal the display is ``rich``'s live view: a summary row (done / total, elapsed, ETA,
a note such as the study's stage counts) over one row per running job, cropped to the
terminal's width and redrawn in place; when the loop ends it is replaced by one final summary
line. Anywhere else (CI, a log file, ``nohup``) it writes plain lines, at most one every
``PLAIN_EVERY_S`` seconds plus the first and the last, with no control characters."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.text import Text

Clock = Callable[[], float]  # seconds, monotonic; injected so that tests need not wait
# How far the ETA shown may move between two redraws: within a factor of the previous one
# less the time since (Progress.shown_eta); below ETA_FREE_S it may grow to that times the
# factor, since the factor of a few seconds is a few seconds.
ETA_JUMP = 1.5
ETA_FREE_S = 10.0
REDRAW_S = 0.2  # the live view redraws at most five times a second
PLAIN_EVERY_S = 10.0  # off a terminal: one line at most this often (a log stays readable)
PLAIN_WIDTH = 240  # off a terminal a line is cut here (no terminal wraps it, an editor might)

# Where every Progress of this process reports (done, total), set by ``reporting_to``.
_report: Callable[[int, int], None] | None = None


class Progress:
    """``with Progress(total, "evaluate") as bar: ... bar.advance()``."""

    def __init__(self, total: int, label: str, unit: str = "job", stream: TextIO | None = None,
                 start_at: int = 0, enabled: bool = True, clock: Clock = time.perf_counter,
                 remaining: Callable[[], float | None] | None = None,
                 rows: Callable[[], Sequence[str]] | None = None,
                 console: Console | None = None, plain_every_s: float = PLAIN_EVERY_S):
        """``start_at``: work already done before this run (a resumed job); the rate and the
        ETA count only what this run does. ``enabled=False`` draws nothing. ``remaining``:
        the seconds left, from a model of the work (the study's); without it the ETA
        extrapolates the rate of ``unit``s. Either way the ETA shown is smoothed between
        redraws (``shown_eta``). ``rows``: the lines under the summary (the running jobs).
        ``console``: where to draw (a test's recording console); else one on ``stream``
        (stderr by default), live if that is a terminal, plain lines if not."""
        self.enabled = enabled
        self.total = max(total, 1)
        self.label = label
        self.unit = unit
        self.done = start_at
        self._start_at = start_at
        self._clock = clock
        self._remaining = remaining
        self._rows = rows
        self._plain_every_s = plain_every_s
        self.console = console if console is not None else Console(
            file=stream if stream is not None else sys.stderr, highlight=False)
        self.live = self.console.is_terminal
        self._view: Live | None = None
        self.start = clock()
        self._last_draw = -float("inf")
        self._shown: tuple[float, float] | None = None  # (the ETA last drawn, when)
        self._note = ""  # the note last drawn (the final line keeps it)
        self._last_plain = ""  # the plain line last written (the end does not repeat it)

    def __enter__(self) -> Progress:
        if self.enabled and self.live:
            # Redrawn by hand (auto_refresh off): no thread, and a test sees every frame.
            self._view = Live(console=self.console, auto_refresh=False, transient=True,
                              redirect_stdout=False, redirect_stderr=False)
            self._view.start()
        self._draw(force=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.enabled:
            return
        if self._view is None:
            self._draw(force=True)
            return
        summary = self._summary(self._note)
        self._view.stop()  # transient: the live rows go, the final line stays
        self._view = None
        self.console.print(Text(summary), no_wrap=True, overflow="ellipsis", crop=True)

    def advance(self, n: int = 1, note: str = "") -> None:
        self.done += n
        if _report is not None:
            _report(self.done, self.total)
        self._draw(note=note)

    def refresh(self, note: str = "") -> None:
        """Draw again (at most five times a second; off a terminal, once in
        ``plain_every_s``) without advancing."""
        self._draw(note=note)

    def line(self, note: str = "") -> str:
        """The summary as it would be drawn now (without moving the ETA's smoothing)."""
        return self._format(note, self.shown_eta(self._estimate(), self._clock()))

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

    def _estimate(self) -> float | None:
        if self._remaining is not None:
            return self._remaining()
        rate = self._rate()
        return (self.total - self.done) / rate if rate > 0 else None

    def _rate(self) -> float:
        elapsed = self._clock() - self.start
        return (self.done - self._start_at) / elapsed if elapsed > 0 else 0.0

    def _format(self, note: str, left: float | None) -> str:
        elapsed = self._clock() - self.start
        speed = "" if self._remaining is not None else f", {self._rate():6.2f} {self.unit}/s"
        eta = "    ?" if left is None else f"{left:5.0f}s"
        return (f"{self.label}: {self.done}/{self.total} {self.unit}s "
                f"[{elapsed:5.0f}s elapsed{speed}, ETA {eta}] {note}").rstrip()

    def _summary(self, note: str) -> str:
        """The summary row with the ETA as last drawn (moved on by the time since)."""
        left = None
        if self._shown is not None:
            shown, at = self._shown
            left = max(shown - (self._clock() - at), 0.0) if self.done < self.total else 0.0
        return self._format(note, left)

    def _draw(self, force: bool = False, note: str = "") -> None:
        if not self.enabled:
            return
        now = self._clock()
        finished = self.done >= self.total
        every = REDRAW_S if self._view is not None else self._plain_every_s
        if not force and not finished and now - self._last_draw < every:
            return
        self._last_draw = now
        self._note = note
        left = self.shown_eta(self._estimate(), now)
        if left is not None:
            self._shown = (left, now)
        summary = self._format(note, left)
        rows = list(self._rows()) if self._rows is not None else []
        if self._view is not None:
            lines = [Text(summary, no_wrap=True, overflow="ellipsis")]
            lines += [Text(f"  {row}", no_wrap=True, overflow="ellipsis") for row in rows]
            self._view.update(Group(*lines), refresh=True)
            return
        text = _printable(summary + (f" | {', '.join(rows)}" if rows else ""))[:PLAIN_WIDTH]
        if text != self._last_plain:
            self._last_plain = text
            self.console.file.write(text + "\n")
            self.console.file.flush()


def _printable(text: str) -> str:
    """``text`` without control characters (a job's label could hold one)."""
    return "".join(c if c.isprintable() else " " for c in text)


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
