"""Instance files as untrusted input: every problem with one is a one-line ``SolverProblem``.

``python -m solvers`` prints a ``SolverProblem`` as ``error: FILE: problem`` and exits with
status 2. ``read_text`` opens only a regular file no larger than its format's limit, as UTF-8
text; each format's reader then bounds what the file declares (``check_at_most``) before
anything is allocated from it, so a hostile header cannot make the solvers ask for memory the
machine does not have.
"""

from __future__ import annotations

import stat
from pathlib import Path


class SolverProblem(ValueError):
    """An instance file or matrix that cannot be solved as given; one line naming the problem."""


def shown(text: object, limit: int = 40) -> str:
    """``text`` quoted for a one-line message: ASCII escapes, cut to about ``limit`` characters."""
    text = str(text)
    return ascii(text if len(text) <= limit else text[:limit] + "...")


def file_label(path: str | Path) -> str:
    """The file's name as given, or escaped where printing it would break the line."""
    text = str(path)
    return text if text.isprintable() and text.isascii() else ascii(text)


def read_text(path: str | Path, max_bytes: int) -> str:
    """The whole file as text: a regular file of at most ``max_bytes`` bytes, UTF-8 (a byte-order
    mark is dropped)."""
    label = file_label(path)
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise SolverProblem(f"{label}: no such file") from None
    except OSError as err:
        raise SolverProblem(f"{label}: cannot read: {err.strerror}") from None
    if stat.S_ISDIR(info.st_mode):
        raise SolverProblem(f"{label}: is a directory, not an instance file")
    if not stat.S_ISREG(info.st_mode):  # a device or a pipe may never end
        raise SolverProblem(f"{label}: not a regular file")
    try:
        with path.open("rb") as file:
            data = file.read(max_bytes + 1)  # bounded even if the file grows meanwhile
    except OSError as err:
        raise SolverProblem(f"{label}: cannot read: {err.strerror}") from None
    if len(data) > max_bytes:
        raise SolverProblem(f"{label}: the file is larger than the limit of {max_bytes} bytes "
                            "for this format")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise SolverProblem(f"{label}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset "
                            f"{err.start})") from None
    return text.removeprefix("\ufeff")


def check_at_most(label: str, field: str, value: float, limit: float, reason: str) -> None:
    """Refuse a declared size above its limit: ``FILE: field = value exceeds the limit L (why)``."""
    if value > limit:
        raise SolverProblem(f"{label}: {field} = {value} exceeds the limit {limit} ({reason})")
