"""Ctrl-C for the command lines: one line, exit status 130, no traceback, nothing half-written.

A command runs inside ``interruptible()``: the first SIGINT raises ``KeyboardInterrupt`` where
the program is, and every later one is ignored, so that the first one's unwinding — temporary
files removed (``study.world.io.atomic_file``), worker processes stopped
(``study.executors``), folder locks released — cannot itself be interrupted into a traceback.
The command catches the ``KeyboardInterrupt``, prints ``interrupted_line`` and returns
``INTERRUPTED``; ``exit_process`` then ends the process at once. Everything a command writes
is either whole or absent, so rerunning it (``--resume`` for a training run) continues from
what was finished, to the same results.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import NoReturn

INTERRUPTED = 130  # the shell's status of a command ended by SIGINT (128 + 2)


def _first_interrupt(signum: int, frame: object) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the clean-up of this one runs undisturbed
    raise KeyboardInterrupt


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """The block's first Ctrl-C raises KeyboardInterrupt, later ones are ignored. The previous
    handler is restored when the block ends uninterrupted; after an interrupt SIGINT stays
    ignored, since the process is ending. (Outside the main thread: nothing changes, Python
    delivers signals to the main thread only.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _first_interrupt)
    try:
        yield
    finally:
        if signal.getsignal(signal.SIGINT) is _first_interrupt:
            signal.signal(signal.SIGINT, previous)


def interrupted_line(command: str, resume: str) -> str:
    """The one line an interrupted command prints: what stopped and how to go on."""
    return f"interrupted: {command} stopped; {resume}"


def exit_process(status: int) -> NoReturn:
    """End the process with ``status``. After an interrupt, at once (``os._exit``, output
    flushed first): the interpreter's own exit would wait for the threads of a process pool
    whose workers are already stopped, and a slow exit is what Ctrl-C is meant to avoid."""
    if status != INTERRUPTED:
        sys.exit(status)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


@contextlib.contextmanager
def children_ignore_interrupts() -> Iterator[None]:
    """Processes started in the block ignore SIGINT from their first instruction on (a
    disposition of SIG_IGN survives exec), so that a Ctrl-C while one is still importing does
    not kill it with a traceback; the parent stops them itself.

    A Ctrl-C that reaches this process during the block is not lost: SIGINT is blocked first,
    and a blocked signal stays pending even while it is ignored (Linux), to be delivered to
    the previous handler once the block ends. (Threads started in the block, a process pool's,
    inherit the blocked mask and keep it, so the signal is never theirs to discard.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
