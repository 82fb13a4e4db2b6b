"""The CPU's model name and feature flags, as Linux lists them in ``/proc/cpuinfo``.

The one parser of that file: the machine record (``study.machine``) keeps the flags that
change which float kernels run, and the learners (``rl.networks``) warn when bf16 is asked of a
CPU that would emulate it. Elsewhere than Linux the file is absent and neither guesses.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

CPUINFO = Path("/proc/cpuinfo")


class CpuInfo(NamedTuple):
    """The first processor's model name ("unknown" if unlisted) and feature flags."""

    model: str
    flags: frozenset[str]


def parse_cpuinfo(text: str) -> CpuInfo:
    """The first ``model name`` and the first ``flags`` line of a ``/proc/cpuinfo`` text.

    Every core repeats both lines; the first processor's stand for all (the kernels a library
    picks at load time are picked once, for the whole process).
    """
    model, flags = "unknown", None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model == "unknown":
            model = value.strip()
        elif key == "flags" and flags is None:
            flags = frozenset(value.split())
    return CpuInfo(model, flags or frozenset())


def read_cpuinfo(path: Path = CPUINFO) -> CpuInfo | None:
    """This machine's ``CpuInfo``; None where the file cannot be read (not Linux)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    return parse_cpuinfo(text)


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags; empty where they cannot be read."""
    info = read_cpuinfo()
    return info.flags if info is not None else frozenset()
