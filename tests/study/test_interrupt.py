"""Ctrl-C (SIGINT to the whole process group) ends a study or a training command with one line
and exit status 130, no traceback and nothing half-written; the rerun gives the results of a
run never interrupted. The signal is sent at a known point: when the command prints a marker
line, which a wrapper around one of its functions adds (nothing is timed)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.worlds import synthetic_dataset

ROOT = Path(__file__).resolve().parents[2]

# Runs ``python -m <package>`` with <module>.<attribute> wrapped to print MARK after each call.
MARKED = """
import sys
import {module} as target
from study.world.interrupts import exit_process

owner = target
for part in filter(None, "{owner}".split(".")):
    owner = getattr(owner, part)
real = getattr(owner, "{name}")

def marked(*args, **kwargs):
    result = real(*args, **kwargs)
    print("MARK", flush=True)
    return result

setattr(owner, "{name}", marked)
from {package}.{cli} import main
exit_process(main(sys.argv[1:]))
"""


def _interrupted(package: str, cli: str, marked: str, args: list[str]) -> tuple[int, str]:
    """Run the command, SIGINT its process group at the first MARK; (status, stderr)."""
    module, _, rest = marked.partition(":")
    owner, _, name = rest.rpartition(".")
    script = MARKED.format(module=module, owner=owner, name=name, package=package, cli=cli)
    with subprocess.Popen([sys.executable, "-c", script, *args], cwd=ROOT, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          start_new_session=True) as process:
        for line in process.stdout:
            if line == "MARK\n":
                os.killpg(process.pid, signal.SIGINT)
                break
        _, err = process.communicate(timeout=300)  # a guard against a hang, not a timing
    return process.returncode, err


def _run(package: str, args: list[str]) -> None:
    done = subprocess.run([sys.executable, "-m", package, *args], cwd=ROOT, text=True,
                          capture_output=True, timeout=600)
    assert done.returncode == 0, done.stderr


def _assert_one_interrupted_line(status: int, err: str, command: str) -> None:
    assert status == 130, err
    assert "Traceback" not in err, err
    assert err.count("\n") == 1 and err.startswith(f"interrupted: {command} stopped; "), err


def _half_written(folder: Path) -> list[str]:
    """Temporary files, error reports and locks left behind."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.name.endswith(".tmp") or p.name in ("error.txt", ".lock"))


STUDY = """name = "ctrl-c"
scenarios = ["calm", "turbulent"]
methods = ["greedy controller", "random"]
seeds = [0, 1]
episodes = 3
recorded_episodes = 1
overrides = {max_steps = 60}
"""


@pytest.mark.parametrize("marked", [
    "study.pipeline:write_manifest",  # before any job: the workers are starting
    "study.world.progress:Progress.advance",  # a job finished, others run
])
def test_ctrl_c_ends_a_study_at_once_and_the_rerun_gives_the_same_results(tmp_path, marked):
    config = tmp_path / "study.toml"
    config.write_text(STUDY)

    def args(where: str) -> list[str]:
        return ["study", "--config", str(config), "--runs", str(tmp_path / where / "runs"),
                "--out", str(tmp_path / where / "reports"), "--workers", "2", "--quiet"]

    status, err = _interrupted("study", "cli", marked, args("stopped"))
    _assert_one_interrupted_line(status, err, "python -m study study")
    assert _half_written(tmp_path / "stopped") == []
    assert not (tmp_path / "stopped" / "reports").exists()
    _run("study", args("stopped"))  # resumes
    _run("study", args("straight"))  # never interrupted
    for name in ("results.csv", "episodes.csv"):
        resumed = (tmp_path / "stopped" / "reports" / "ctrl-c" / name).read_bytes()
        assert resumed == (tmp_path / "straight" / "reports" / "ctrl-c" / name).read_bytes()
    assert _half_written(tmp_path / "stopped") == []


def test_ctrl_c_ends_a_training_command_and_resume_gives_the_same_results(tmp_path):
    data = tmp_path / "data.npz"
    synthetic_dataset(data)

    def args(out: str) -> list[str]:
        return ["train-offline", "--algo", "bc", "--dataset", str(data), "--steps", "400",
                "--checkpoint-every", "100", "--batch-size", "16", "--hidden", "16",
                "--eval-episodes", "1", "--quiet", "--out", str(tmp_path / out)]

    status, err = _interrupted("rl", "__main__", "rl.offline:OfflineTrainer.save_checkpoint",
                               args("stopped"))
    _assert_one_interrupted_line(status, err, "python -m rl train-offline")
    assert _half_written(tmp_path / "stopped") == []
    assert not (tmp_path / "stopped" / "metrics.json").exists()
    _run("rl", [*args("stopped"), "--resume"])
    _run("rl", args("straight"))
    resumed = json.loads((tmp_path / "stopped" / "metrics.json").read_text())
    straight = json.loads((tmp_path / "straight" / "metrics.json").read_text())
    assert resumed == straight
    assert (tmp_path / "stopped" / "learner.pt").read_bytes() == (
        tmp_path / "straight" / "learner.pt").read_bytes()
