"""Atomic file writes: a reader never sees a half-written file, a failure leaves no debris.
And folder locks: one process at a time owns a folder it writes in (``hold_folder``)."""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w") -> Iterator[IO]:
    """A handle on a temporary file beside ``path``, renamed into place when the block ends
    without error (and removed when it fails). ``mode`` is "w" (text) or "wb"."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        text = {"encoding": "utf-8", "newline": ""} if "b" not in mode else {}
        with os.fdopen(fd, mode, **text) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_folder(path: Path) -> Iterator[Path]:
    """A temporary folder beside ``path`` (``NAME.tmp``) to fill in the block; it replaces
    ``path`` when the block ends without error and is removed when it fails (a full disk,
    Ctrl-C): the folder appears whole, or not at all."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)  # left by a process killed while writing it
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)


def copy_file_atomic(source: Path, target: Path) -> None:
    """Copy ``source`` to ``target`` through a temporary file (``atomic_file``)."""
    with Path(source).open("rb") as src, atomic_file(target, "wb") as dst:
        shutil.copyfileobj(src, dst, 1 << 20)


def os_error_line(err: OSError) -> str:
    """An OSError in one line: what failed where ('d/f.csv: No space left on device')."""
    what = err.strerror or str(err)
    return f"{err.filename}: {what}" if err.filename else what


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it into place."""
    with atomic_file(path) as handle:
        handle.write(text)


def csv_text(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows as CSV with the given columns; floats with 6 significant digits."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: f"{row[c]:.6g}" if isinstance(row[c], float) else row[c]
                         for c in columns})
    return buffer.getvalue()


def file_sha256(path: Path) -> str:
    """SHA-256 of one file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def folder_checksums(folder: Path, exclude: Sequence[str] = ()) -> dict[str, str]:
    """SHA-256 of every file under ``folder`` by its relative POSIX path, except the names in
    ``exclude`` and unfinished temporary files (``atomic_file``'s ``.NAME.*.tmp``)."""
    folder = Path(folder)
    return {path.relative_to(folder).as_posix(): file_sha256(path)
            for path in sorted(folder.rglob("*"))
            if path.is_file() and path.name not in exclude
            and not (path.name.startswith(".") and path.name.endswith(".tmp"))}


def check_output_folder(path: Path, what: str) -> Path:
    """``path`` if it is, or can become, a folder this process can write in; else ValueError
    with one line naming ``what`` (the option) and why. Nothing is left behind: the check
    writes one temporary file in the nearest existing folder and removes it."""
    path = Path(path)
    existing = path
    while not existing.exists():
        if existing.is_symlink():  # exists() follows links: this one points nowhere
            raise ValueError(f"{what} {path}: {existing} is a symbolic link to "
                             f"{os.readlink(existing)}, which does not exist")
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ValueError(f"{what} {path}: {existing} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-check.", dir=existing)
    except OSError as err:
        raise ValueError(f"{what} {path}: cannot write in {existing} ({err.strerror})") from None
    os.close(fd)
    os.unlink(probe)
    return path


# ------------------------------------------------------------------------------ folder locks

LOCK_FILE = ".lock"  # hidden: the checks that a folder is empty or finished skip it


class FolderInUse(ValueError):
    """Another process owns the folder (``hold_folder``); the message names it in one line."""


def _remove_if_empty(folders: Sequence[Path]) -> None:
    for folder in folders:  # deepest first
        try:
            folder.rmdir()
        except OSError:  # not empty (or gone): someone wrote there, keep it
            return


@contextlib.contextmanager
def hold_folder(folder: Path, what: str) -> Iterator[Path]:
    """Own ``folder`` for the block, one process at a time; another owner makes it raise
    ``FolderInUse`` naming that process (pid, host, since when) and ``what`` (the option).

    The lock is ``flock`` on ``folder/.lock``: the kernel releases it when its process ends,
    however it ends (Ctrl-C, SIGKILL, the OOM killer), so a lock left by a dead process is
    free and simply taken over; its file's text (the holder's pid) is never trusted. The file
    is removed on release, and so is every folder the lock had to create that is still empty:
    a command refused by its checks after taking the lock leaves nothing behind.
    """
    folder = Path(folder)
    created = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            _remove_if_empty(created)
            raise FolderInUse(f"{what} {folder}: in use by {holder}; wait for it to finish or "
                              "stop it") from None
        # The previous owner removes the file as it lets go: if it did so between our open and
        # our lock, we hold a file nobody else sees. Then open the new one.
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        with contextlib.suppress(OSError):  # only the message needs it (a full disk: no name)
            os.ftruncate(fd, 0)
            since = time.strftime("%Y-%m-%d %H:%M:%S")
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since {since}".encode())
        yield folder
    finally:
        path.unlink(missing_ok=True)  # while still held: a newcomer opens a fresh file
        os.close(fd)
        _remove_if_empty(created)
