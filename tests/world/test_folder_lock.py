"""One owner per folder (study.world.io.hold_folder): a second one is refused in one line naming
the first, a lock left by a killed process is taken over, nothing stays behind."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from study.world.io import LOCK_FILE, FolderInUse, hold_folder

ROOT = Path(__file__).resolve().parents[2]


def test_a_second_owner_is_refused_naming_the_first(tmp_path):
    with hold_folder(tmp_path / "runs", "--runs"), pytest.raises(FolderInUse) as refused, \
            hold_folder(tmp_path / "runs", "--runs"):
        pass
    message = str(refused.value)
    assert message.startswith(f"--runs {tmp_path / 'runs'}: in use by pid {os.getpid()} on "
                              f"{socket.gethostname()} since ")
    assert "\n" not in message
    with hold_folder(tmp_path / "runs", "--runs"):  # released: free again
        pass


def test_nothing_stays_behind(tmp_path):
    with hold_folder(tmp_path / "new" / "deeper", "--out") as folder:
        assert (folder / LOCK_FILE).exists()
    assert not (tmp_path / "new").exists()  # the folders it made, still empty, are gone
    with hold_folder(tmp_path / "kept", "--out") as folder:
        (folder / "result.txt").write_text("x")
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == ["result.txt"]


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
    script = ("import sys\nfrom study.world.io import hold_folder\n"
              f"with hold_folder({str(tmp_path)!r}, '--out'):\n"
              "    print('held', flush=True)\n    sys.stdin.read()\n")
    with subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True) as holder:
        try:
            assert holder.stdout.readline() == "held\n"
            with pytest.raises(FolderInUse, match=f"in use by pid {holder.pid} "), \
                    hold_folder(tmp_path, "--out"):
                pass
        finally:
            holder.send_signal(signal.SIGKILL)  # no clean-up: its lock file stays
            holder.wait()
    assert (tmp_path / LOCK_FILE).exists()
    with hold_folder(tmp_path, "--out"):  # the kernel released its lock: ours now
        assert str(os.getpid()) in (tmp_path / LOCK_FILE).read_text()


def test_a_study_on_a_held_runs_folder_is_refused(tmp_path, capsys):
    from study.cli import main

    with hold_folder(tmp_path / "runs" / "smoke", "--runs"):
        status = main(["study", "--preset", "smoke", "--methods", "random", "--executor",
                       "serial", "--quiet", "--runs", str(tmp_path / "runs"), "--out",
                       str(tmp_path / "reports")])
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"error: --runs {tmp_path / 'runs' / 'smoke'}: in use by pid "
                              f"{os.getpid()}"), err
        assert sorted(p.name for p in (tmp_path / "runs" / "smoke").iterdir()) == [LOCK_FILE]
    assert not (tmp_path / "reports").exists()


def test_a_training_command_on_a_held_out_folder_is_refused(tmp_path, capsys):
    from rl.__main__ import main

    with hold_folder(tmp_path / "o", "--out"):
        status = main(["train-offline", "--dataset", str(tmp_path / "missing.npz"), "--out",
                       str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"error: --out {tmp_path / 'o'}: in use by pid {os.getpid()}"), err
    assert not (tmp_path / "o").exists()
