"""The study's live progress display (study.world.progress.Progress through rich) as a
terminal of 80 and of 250 columns shows it: a small terminal emulator replays what the
display wrote, frame by frame, and checks that no row is wider than the terminal, that no
stale text is left behind when notes shrink, and that one summary line remains at the end.
On a fake clock: nothing waits."""

from __future__ import annotations

import io
import re

import pytest
from rich.console import Console

from study.executors import run_graph
from study.world.progress import Progress
from tests.study.fakes import FakeClock, FakeJob

CSI = re.compile(r"\x1b\[(\??)(\d*)([A-Za-z])")


class Terminal:
    """The screen a VT100-like terminal shows for the text written to it: printable
    characters, ``\\r``, ``\\n``, cursor up (CSI n A), erase line (CSI 2 K); colours and the
    cursor's visibility are ignored. A character past the last column is recorded as an
    overflow (a real terminal would wrap it onto a new row and leave it there)."""

    def __init__(self, width: int) -> None:
        self.width = width
        self.rows: list[list[str]] = [[]]
        self.row = self.col = 0
        self.overflows: list[str] = []

    def feed(self, text: str) -> None:
        at = 0
        while at < len(text):
            control = CSI.match(text, at)
            if control:
                private, number, command = control.groups()
                if not private and command == "A":
                    self.row = max(self.row - int(number or 1), 0)
                elif not private and command == "K":
                    self.rows[self.row] = []
                at = control.end()
                continue
            char = text[at]
            at += 1
            if char == "\r":
                self.col = 0
            elif char == "\n":
                self.row, self.col = self.row + 1, 0
                while len(self.rows) <= self.row:
                    self.rows.append([])
            elif self.col >= self.width:
                self.overflows.append("".join(self.rows[self.row]) + char)
            else:
                line = self.rows[self.row]
                line.extend(" " * (self.col + 1 - len(line)))
                line[self.col] = char
                self.col += 1

    def screen(self) -> list[str]:
        """The non-empty rows, trailing blanks removed."""
        return [text for text in ("".join(r).rstrip() for r in self.rows) if text]


class FrameByFrame(io.StringIO):
    """A terminal's file: every flush is a frame the emulator replays and the test checks."""

    def __init__(self, terminal: Terminal, check) -> None:
        super().__init__()
        self.terminal, self.check = terminal, check
        self.sent = 0

    def isatty(self) -> bool:
        return True

    def flush(self) -> None:
        text = self.getvalue()
        self.terminal.feed(text[self.sent:])
        self.sent = len(text)
        self.check(self.terminal.screen())


class StepBackend:
    """Jobs end one per wait, ``step`` fake seconds apart; each running job reports a step
    count that grows and then vanishes, so the rows' notes grow and shrink."""

    def __init__(self, clock: FakeClock, slots: int) -> None:
        self.clock, self.slots = clock, slots
        self.running: list[str] = []
        self.polls = 0

    def submit(self, function, job: FakeJob) -> str:
        self.running.append(job.key)
        return job.key

    def wait_any(self, handles, timeout=None):
        self.clock.now += 1.0
        self.polls += 1
        if self.polls % 3:
            return []  # a poll with no end: the rows redraw with new notes
        return [(self.running.pop(0), None)]

    def progress_of(self, job: FakeJob) -> tuple[int, int] | None:
        phase = self.polls % 3
        return None if phase == 0 else (10 ** (2 * phase), 10 ** 5)  # "100/100000", "10000/…"


def jobs() -> list[FakeJob]:
    """Labels short and long (one longer than either terminal), so rows grow and shrink."""
    labels = ["expert / calm / seed 0", "dataset / calm / seed 0",
              "evaluate MAICQL / turbulent / seed 2 " + "x" * 300, "bc / calm / seed 1"]
    graph = [FakeJob(label, label.split(" ")[0], 10, 1.0) for label in labels]
    return graph + [FakeJob(f"evaluate random / calm / seed {i}", "evaluate", 5, 0.5)
                    for i in range(4)]


SUMMARY = re.compile(r"study x: \d+/8 jobs \[ +\d+s elapsed, ETA +(\d+s|\?)\]"
                     r"( expert \d/1 · dataset \d/1 · evaluate \d/5 · bc \d/1)?")
JOB_ROW = re.compile(r"  \S.*( \d+/100000| \d+s)")


@pytest.mark.parametrize("width", [80, 250])
def test_the_live_display_fits_the_terminal_and_leaves_one_clean_line(width):
    terminal = Terminal(width)
    frames: list[list[str]] = []

    def check(screen: list[str]) -> None:
        frames.append(screen)
        for row in screen:
            cropped = row.endswith("…") and len(row) == width
            assert SUMMARY.fullmatch(row) or JOB_ROW.fullmatch(row) or cropped, row

    console = Console(file=FrameByFrame(terminal, check), width=width, force_terminal=True,
                      color_system=None, highlight=False)
    clock = FakeClock()
    backend = StepBackend(clock, slots=2)
    failed = run_graph(jobs(), backend, lambda job: None, progress=True, label="study x",
                       clock=clock, progress_of=backend.progress_of, console=console)
    assert failed == {}
    assert terminal.overflows == []
    # While jobs ran the summary sat over one row per running job.
    assert any(len(frame) == 3 and frame[0].startswith("study x: ") for frame in frames)
    final = terminal.screen()
    assert len(final) == 1 and final[0].startswith("study x: 8/8 jobs [")
    assert "ETA     0s]" in final[0]


def test_off_a_terminal_the_lines_are_plain_and_at_most_one_in_ten_seconds():
    stream = io.StringIO()
    clock = FakeClock()
    with Progress(1000, "MAICQL", unit="step", stream=stream, clock=clock) as bar:
        for _ in range(1000):
            clock.now += 0.1  # 100 s in all
            bar.advance(note="loss\x1b[2K\r 0.1")  # a note with control characters
    lines = stream.getvalue().split("\n")
    assert lines[-1] == ""  # ends with a newline
    assert 10 <= len(lines[:-1]) <= 12  # the first, one per 10 s, the last
    assert all(c.isprintable() for line in lines for c in line)
    assert lines[-2].startswith("MAICQL: 1000/1000 steps [  100s elapsed,")
