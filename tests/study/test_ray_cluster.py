"""Ray as a user starts it (docs/usage.md, "A Ray cluster"): a head and a second raylet on loopback,
with token authentication (Ray 2.61 refuses a cluster without), run the smoke study through
``--executor ray --address``, and its results.csv equals the serial run's byte for byte.

(A study driver SIGKILLed while it runs a local Ray instance leaves that instance's
DashboardAgent and RuntimeEnvAgent running — tried the way tests/study/test_executors.py tests
the pool, they were still there after 20 s — so docs/usage.md says to run ``ray stop``.)"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.study.test_executors import _descendants, _kill

pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")

ROOT = Path(__file__).resolve().parents[2]
RAY = Path(sys.executable).parent / "ray"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith("linux"),
                                 reason="finds a process's children in /proc")]


def _free_ports(count: int) -> list[int]:
    """``count`` distinct free ports: the probes stay bound until all are chosen."""
    with contextlib.ExitStack() as stack:
        probes = [stack.enter_context(socket.socket()) for _ in range(count)]
        for probe in probes:
            probe.bind(("127.0.0.1", 0))
        return [probe.getsockname()[1] for probe in probes]


def _study(runs: Path, *executor: str, env: dict[str, str]) -> bytes:
    command = [sys.executable, "-m", "study", "study", "--preset", "smoke", "--quiet",
               "--runs", str(runs / "runs"), "--out", str(runs / "reports"), *executor]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=1200)  # a guard against a hang, not a timing
    assert done.returncode == 0, done.stderr[-3000:]
    return (runs / "reports" / "smoke" / "results.csv").read_bytes()


@contextlib.contextmanager
def _cluster(env: dict[str, str]):
    """A head and a second raylet on 127.0.0.1, one CPU each; yields the address. Stopped
    by their process groups (``ray stop`` would stop every Ray instance of the machine)."""
    # Every fixed port chosen here, none left at Ray's defaults: a random port for the head
    # once came out as 52365, the dashboard agent's default, and Ray refused to start.
    port, client, head_agent, raylet_agent = _free_ports(4)
    # A short folder: Ray's socket paths must fit in 107 characters.
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    common = ["--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats"]
    starts = [[str(RAY), "start", "--head", f"--port={port}", "--include-dashboard=false",
               f"--ray-client-server-port={client}", f"--temp-dir={temp}",
               f"--dashboard-agent-listen-port={head_agent}", *common],
              [str(RAY), "start", f"--address=127.0.0.1:{port}",
               f"--dashboard-agent-listen-port={raylet_agent}", *common]]
    groups: list[int] = []
    try:
        for start in starts:
            # Its own session: the daemons it leaves running share its process group.
            process = subprocess.Popen(start, env=env, cwd=ROOT, start_new_session=True,
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True)
            groups.append(process.pid)
            out, _ = process.communicate(timeout=300)
            assert process.returncode == 0, out[-3000:]
        yield f"127.0.0.1:{port}"
    finally:
        ours: dict[int, int] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                with contextlib.suppress(OSError, IndexError, ValueError):
                    fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
                    if int(fields[2]) in groups:  # field 5: the process group
                        ours[int(entry)] = int(fields[19])
                        ours.update(_descendants(int(entry)))  # workers: groups of their own
        _kill(ours)
        shutil.rmtree(temp, ignore_errors=True)


def test_the_smoke_study_on_a_two_raylet_cluster_with_a_token_equals_the_serial_run(tmp_path):
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    serial = _study(tmp_path / "serial", "--executor", "serial", env=env)
    with _cluster(env) as address:
        on_ray = _study(tmp_path / "ray", "--executor", "ray", "--address", address, env=env)
    assert on_ray == serial
