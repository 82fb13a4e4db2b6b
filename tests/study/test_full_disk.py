"""A full disk during any write: one line, exit status 1, no traceback, nothing that looks
finished, no temporary file left; the rerun completes. The disk fills at the k-th file the
command makes durable (``os.fsync`` raises ENOSPC, as it does when the data does not fit), for
every k up to the number of files the command writes."""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.worlds import synthetic_dataset

FULL = "No space left on device"


class FullDisk:
    """``os.fsync`` that fails from its ``at``-th call on (0: never), counting the calls."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.real, self.at, self.calls = os.fsync, 0, 0
        monkeypatch.setattr(os, "fsync", self)

    def __call__(self, fd: int) -> None:
        self.calls += 1
        if self.at and self.calls >= self.at:
            raise OSError(errno.ENOSPC, FULL)
        self.real(fd)

    def fill_at(self, at: int) -> None:
        self.at, self.calls = at, 0


def _leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.name.endswith(".tmp") or p.name == ".lock")


def _each_write_fails_then_the_rerun_completes(
        disk: FullDisk, capsys, run: Callable[[], int], rerun: Callable[[], int],
        finished: Callable[[], bool], where: Path) -> int:
    """Count the writes of a clean ``run``, then fail each in turn; returns the count."""
    assert run() == 0
    writes = disk.calls
    assert writes > 0
    for at in range(1, writes + 1):
        for path in sorted(where.iterdir(), reverse=True):  # start afresh (files, folders)
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
        disk.fill_at(at)
        capsys.readouterr()
        status = run()
        err = capsys.readouterr().err
        assert status == 1, (at, err)
        assert err.count("\n") == 1 and err.startswith("error: ") and FULL in err, (at, err)
        assert not finished(), at
        assert _leftovers(where) == [], at
        disk.fill_at(0)
        assert rerun() == 0, (at, capsys.readouterr().err)
        assert finished()
    return writes


def test_train_offline_on_a_full_disk(tmp_path, monkeypatch, capsys):
    from rl.__main__ import main

    data = synthetic_dataset(tmp_path / "data.npz")
    where = tmp_path / "work"
    where.mkdir()
    out = where / "run"
    args = ["train-offline", "--algo", "bc", "--dataset", str(data), "--steps", "20",
            "--checkpoint-every", "10", "--batch-size", "8", "--hidden", "8",
            "--eval-episodes", "1", "--quiet", "--out", str(out)]
    disk = FullDisk(monkeypatch)

    def rerun() -> int:
        return main([*args, "--resume"] if (out / "config.json").exists() else args)

    writes = _each_write_fails_then_the_rerun_completes(
        disk, capsys, lambda: main(args), rerun, lambda: (out / "metrics.json").exists(),
        where)
    assert writes >= 6  # config.json, three checkpoints, curve.csv, learner.pt, metrics.json


def test_study_report_on_a_full_disk(tmp_path, monkeypatch, capsys):
    from study.cli import main

    runs, reports = tmp_path / "runs", tmp_path / "reports"
    assert main(["study", "--preset", "smoke", "--name", "tiny", "--methods", "random",
                 "--scenarios", "calm", "--seeds", "0", "--executor", "serial", "--quiet",
                 "--runs", str(runs), "--out", str(reports)]) == 0
    first = (reports / "tiny" / "results.csv").read_bytes()
    disk = FullDisk(monkeypatch)

    def report() -> int:
        return main(["report", "--name", "tiny", "--runs", str(runs), "--out", str(reports)])

    _each_write_fails_then_the_rerun_completes(
        disk, capsys, report, report, lambda: (reports / "tiny" / "report.html").exists(),
        reports)
    assert (reports / "tiny" / "results.csv").read_bytes() == first
    assert len(list((reports / "tiny" / "recordings").glob("*.rrd"))) == 1


def test_a_study_on_a_full_disk(tmp_path, monkeypatch, capsys):
    """The disk fills during the first job: one line, no error.txt named that was not written;
    the rerun gives the results of a study that never met a full disk."""
    from study.cli import main

    def study(where: str) -> int:
        return main(["study", "--preset", "smoke", "--name", "tiny", "--methods", "random",
                     "--scenarios", "calm", "--seeds", "0", "--executor", "serial", "--quiet",
                     "--runs", str(tmp_path / where / "runs"),
                     "--out", str(tmp_path / where / "reports")])

    disk = FullDisk(monkeypatch)
    disk.fill_at(4)  # the manifest, study.toml and the driver's mark fit; the job's does not
    status = study("full")
    err = capsys.readouterr().err
    assert status == 1 and err.count("\n") == 1 and FULL in err, err
    assert "error.txt" not in err
    assert not list((tmp_path / "full" / "runs").rglob("done.json"))
    assert _leftovers(tmp_path / "full") == []
    disk.fill_at(0)
    assert study("full") == 0 and study("room") == 0
    assert (tmp_path / "full" / "reports" / "tiny" / "results.csv").read_bytes() == (
        tmp_path / "room" / "reports" / "tiny" / "results.csv").read_bytes()
