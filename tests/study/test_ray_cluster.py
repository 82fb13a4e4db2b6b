"""Ray as a user starts it (docs/usage.md, "A Ray cluster"): a head and a second raylet on
loopback, with token authentication (Ray 2.61 refuses a cluster without), and what clusters do
to a study run on it through ``--executor ray --address``:

- the study's default, relative ``--runs`` from another folder than where ``ray start`` ran:
  its results.csv equals the serial run's byte for byte;
- a raylet SIGKILLed while it holds a job: the job runs again on the other nodes, the study
  finishes, its results.csv equals the serial run's, and Ray's log dumps stay off the terminal;
- a wrong or a missing token: one line, exit 2, nothing written;
- the head lost while jobs run: one line, exit 1, within the stated time; what finished is
  kept, and a rerun finishes the study with the serial run's results.

(A study driver SIGKILLed while it runs a local Ray instance leaves that instance's
DashboardAgent and RuntimeEnvAgent running — tried the way tests/study/test_executors.py tests
the pool, they were still there after 20 s — so docs/usage.md says to run ``ray stop``.)"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from study.executors import HEAD_LOST_S
from tests.study.test_executors import _cmdline, _descendants, _kill

pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")

ROOT = Path(__file__).resolve().parents[2]
RAY = Path(sys.executable).parent / "ray"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith("linux"),
                                 reason="finds a process's children in /proc")]

DUMP = "Raylet is terminated"  # the first line of the log dump Ray prints after a lost node


def _free_ports(count: int) -> list[int]:
    """``count`` distinct free ports: the probes stay bound until all are chosen."""
    with contextlib.ExitStack() as stack:
        probes = [stack.enter_context(socket.socket()) for _ in range(count)]
        for probe in probes:
            probe.bind(("127.0.0.1", 0))
        return [probe.getsockname()[1] for probe in probes]


def _study_command(*more: str) -> list[str]:
    return [sys.executable, "-m", "study", "study", "--preset", "smoke", "--quiet", *more]


def _run(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=1200)  # a guard against a hang, not a timing


def _environment(token: str | None) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items()
           if key not in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN")}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    if token is not None:
        env.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token)
    return env


class Cluster:
    """A head and raylets on 127.0.0.1, one CPU each, each ``ray start`` in its own session
    (so its daemons share its process group), run in ``folder``. Stopped by their process
    groups (``ray stop`` would stop every Ray instance of the machine)."""

    def __init__(self, folder: Path, env: dict[str, str]) -> None:
        self.folder, self.env = folder, env
        # A short folder: Ray's socket paths must fit in 107 characters.
        self.temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
        self.groups: list[int] = []
        # Every fixed port chosen here, none left at Ray's defaults: a random port for the
        # head once came out as 52365, the dashboard agent's default, and Ray refused to start.
        self.port, client, agent = _free_ports(3)
        self.address = f"127.0.0.1:{self.port}"
        self._start(["--head", f"--port={self.port}", "--include-dashboard=false",
                     f"--ray-client-server-port={client}", f"--temp-dir={self.temp}",
                     f"--dashboard-agent-listen-port={agent}"])

    def add_raylet(self) -> int:
        """Start one more raylet; its process group."""
        (agent,) = _free_ports(1)
        return self._start([f"--address={self.address}", f"--dashboard-agent-listen-port={agent}"])

    def _start(self, options: list[str]) -> int:
        process = subprocess.Popen(
            [str(RAY), "start", *options, "--node-ip-address=127.0.0.1", "--num-cpus=1",
             "--disable-usage-stats"], env=self.env, cwd=self.folder, start_new_session=True,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.groups.append(process.pid)
        out, _ = process.communicate(timeout=300)
        assert process.returncode == 0, out[-3000:]
        return process.pid

    def processes(self, group: int | None = None) -> dict[int, int]:
        """{pid: start time} of every process of the cluster (of one ``ray start``'s group),
        their workers (sessions of their own) included."""
        found: dict[int, int] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                with contextlib.suppress(OSError, IndexError, ValueError):
                    fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
                    if int(fields[2]) in (self.groups if group is None else [group]):
                        found[int(entry)] = int(fields[19])  # field 5: the process group
                        found.update(_descendants(int(entry)))
        return found

    def find(self, needle: str, group: int | None = None) -> int | None:
        """The pid of a process of the cluster whose command line holds ``needle``."""
        return next((pid for pid in self.processes(group) if needle in _cmdline(pid)), None)

    def stop(self) -> None:
        _kill(self.processes())
        shutil.rmtree(self.temp, ignore_errors=True)


@contextlib.contextmanager
def _cluster(folder: Path, env: dict[str, str], raylets: int = 1):
    folder.mkdir(parents=True, exist_ok=True)
    cluster = Cluster(folder, env)
    try:
        for _ in range(raylets):
            cluster.add_raylet()
        yield cluster
    finally:
        cluster.stop()


def _wait_for(find, what: str, limit_s: float = 600.0):
    end = time.monotonic() + limit_s
    while (found := find()) is None:
        assert time.monotonic() < end, f"no {what} within {limit_s:.0f} s"
        time.sleep(0.2)
    return found


@pytest.fixture(scope="module")
def token() -> str:
    return secrets.token_hex(32)


@pytest.fixture(scope="module")
def serial_results(tmp_path_factory, token) -> bytes:
    """The smoke study's results.csv from the serial executor: every run here must equal it."""
    root = tmp_path_factory.mktemp("serial")
    done = _run(_study_command("--executor", "serial", "--runs", str(root / "runs"),
                               "--out", str(root / "reports")), ROOT, _environment(token))
    assert done.returncode == 0, done.stderr[-3000:]
    return (root / "reports" / "smoke" / "results.csv").read_bytes()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, token):
    """A head and a second raylet, started in a folder of their own."""
    with _cluster(tmp_path_factory.mktemp("ray-started-here"), _environment(token)) as running:
        yield running


def test_the_relative_default_runs_from_another_folder_equals_the_serial_run(
        cluster, serial_results, tmp_path, token):
    """``ray start`` ran in one folder, the study in another with the default ``--runs`` and
    ``--out``: the jobs write where the driver looks, and nothing of Ray reaches stderr."""
    done = _run(_study_command("--executor", "ray", "--address", cluster.address), tmp_path,
                _environment(token))
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "reports" / "smoke" / "results.csv").read_bytes() == serial_results
    assert done.stderr == "", done.stderr[-3000:]
    assert not list(cluster.folder.rglob("done.json"))  # nothing in the raylets' folder
    assert "Connected to Ray cluster" in (tmp_path / "runs" / "smoke" / "ray.log").read_text()


def test_a_raylet_killed_while_it_holds_a_job_loses_nothing(cluster, serial_results,
                                                             tmp_path, token):
    """SIGKILL a third raylet as soon as a job runs on it: Ray runs the job again on the
    other nodes, the study finishes with the serial run's results, and the log dumps Ray
    prints about the lost node go to the study's ray.log, not to the terminal."""
    doomed = cluster.add_raylet()
    study = subprocess.Popen(
        _study_command("--executor", "ray", "--address", cluster.address, "--runs",
                       str(tmp_path / "runs"), "--out", str(tmp_path / "reports")),
        cwd=ROOT, env=_environment(token), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        _wait_for(lambda: cluster.find("ray::_call", doomed), "job on the third raylet")
        raylet = cluster.find("raylet/raylet", doomed)
        assert raylet is not None
        os.kill(raylet, signal.SIGKILL)
        out, err = study.communicate(timeout=1200)
    finally:
        study.kill()
    assert study.returncode == 0, err[-3000:]
    assert (tmp_path / "reports" / "smoke" / "results.csv").read_bytes() == serial_results
    assert DUMP not in out + err, (out + err)[-3000:]
    assert err == "", err[-3000:]
    assert DUMP in (tmp_path / "runs" / "smoke" / "ray.log").read_text()


@pytest.mark.parametrize("given", ["wrong", "missing"])
def test_a_wrong_or_missing_token_is_one_line_exit_2_and_writes_nothing(cluster, tmp_path,
                                                                        given):
    env = _environment(secrets.token_hex(32) if given == "wrong" else None)
    started = time.monotonic()
    done = _run(_study_command("--executor", "ray", "--address", cluster.address, "--runs",
                               str(tmp_path / "runs"), "--out", str(tmp_path / "reports")),
                ROOT, env)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr[-3000:]
    assert lines[0].startswith("error: --address") and "authentication token" in lines[0]
    assert "room" not in lines[0]
    assert time.monotonic() - started < 30
    assert not list(tmp_path.rglob("*.json"))  # no manifest, no job


def test_a_lost_head_ends_the_study_in_one_line_and_the_rerun_finishes_it(tmp_path, token):
    """The head's GCS SIGKILLed once a job runs. The raylets go on for a while without it,
    so the study has two seeds' work: far more left than ``HEAD_LOST_S`` when the head goes."""
    env = _environment(token)
    study_args = ("--seeds", "0,1", "--runs", str(tmp_path / "runs"),
                  "--out", str(tmp_path / "reports"))
    with _cluster(tmp_path / "ray-started-here", env) as own:
        study = subprocess.Popen(
            _study_command("--executor", "ray", "--address", own.address, *study_args),
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_for(lambda: own.find("ray::_call"), "job on the cluster")
            os.kill(_wait_for(lambda: own.find("gcs_server"), "GCS server"), signal.SIGKILL)
            lost = time.monotonic()
            _, err = study.communicate(timeout=300)
            took = time.monotonic() - lost
        finally:
            study.kill()
    lines = err.strip().splitlines()
    assert study.returncode == 1 and len(lines) == 1, err[-3000:]
    assert lines[0].startswith("error: the Ray head at") and "has not answered" in lines[0]
    assert took < HEAD_LOST_S + 15, took  # Ray alone waited 60 s, then aborted
    # What finished is kept and trusted: the rerun (here without a cluster) runs the rest.
    finished = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").rglob("done.json")}
    done = _run(_study_command("--executor", "serial", *study_args), ROOT, env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert all(p.stat().st_mtime_ns == mtime for p, mtime in finished.items())
    assert len(list((tmp_path / "runs").rglob("done.json"))) > len(finished)
