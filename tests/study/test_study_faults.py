"""What clusters and archives do to a study, short of a cluster (tests/study/test_ray_cluster.py
starts one): a node that sees another folder, an address where nothing listens, Ray's log
lines from its own threads, a corrupt or empty manifest, a read-only runs folder, a dangling
symbolic link, a manifest that names what the project does not know or another study."""

from __future__ import annotations

import errno
import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from io import StringIO
from pathlib import Path

import pytest

from study.cli import main
from study.executors import run_graph
from study.executors.ray_cluster import _answers, _host_port, _SplitStream
from study.pipeline import (
    NOT_SHARED,
    FolderNotShared,
    StudyMark,
    build_jobs,
    load_study,
    run_job,
)
from study.pipeline.running import missing_done

ROOT = Path(__file__).resolve().parents[2]


def _tiny(tmp: Path, *more: str) -> int:
    return main(["study", "--preset", "smoke", "--name", "tiny", "--methods", "random",
                 "--scenarios", "calm", "--seeds", "0", "--executor", "serial", "--quiet",
                 "--runs", str(tmp / "runs"), "--out", str(tmp / "reports"), *more])


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A study of one cheap method, run to the end: its root holds runs/ and reports/."""
    root = tmp_path_factory.mktemp("faults")
    assert _tiny(root) == 0
    return root


def _copy(finished: Path, tmp: Path) -> Path:
    shutil.copytree(finished, tmp / "copy", symlinks=True)
    return tmp / "copy"


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


# ------------------------------------------------------------ a folder every node shares


def test_a_job_on_a_node_that_sees_another_folder_fails_in_one_line_naming_node_and_path(
        tmp_path):
    config = load_study("smoke", name="tiny", methods=("random",), scenarios=("calm",),
                        seeds=(0,))
    job = build_jobs(config, tmp_path / "runs")[0]
    study_dir = tmp_path / "runs" / "tiny"
    study_dir.mkdir(parents=True)
    with pytest.raises(FolderNotShared, match="sees no study folder") as missing:
        run_job(job, mark=StudyMark(study_dir, "0" * 32))
    message = str(missing.value)
    assert socket.gethostname() in message and str(study_dir) in message
    assert NOT_SHARED in message
    mark = StudyMark.write(study_dir)
    StudyMark.write(study_dir)  # another driver's token in the folder this node sees
    with pytest.raises(FolderNotShared, match="sees another study's folder"):
        run_job(job, mark=mark)
    assert not job.out_dir.exists()  # refused on arrival: nothing written


def test_a_second_attempt_at_a_job_while_the_first_runs_is_refused(tmp_path):
    """A Ray retry beside an attempt that still runs on a node cut off from the driver (or a
    rerun beside the orphans of a lost head) must not write over the other's files."""
    from study.world.io import FolderInUse, hold_folder

    config = load_study("smoke", name="tiny", methods=("random",), scenarios=("calm",),
                        seeds=(0,))
    job = next(j for j in build_jobs(config, tmp_path / "runs") if j.stage == "evaluate")
    with hold_folder(job.out_dir, "the first attempt"), \
            pytest.raises(FolderInUse, match=f"job '{job.label}'.*in use by pid"):
        run_job(job)
    assert not (job.out_dir / "done.json").exists()
    run_job(job)  # the first attempt gone: this one runs, and its checksums skip the lock
    done = json.loads((job.out_dir / "done.json").read_text())
    assert ".lock" not in done["outputs"] and "episodes.csv" in done["outputs"]
    assert not (job.out_dir / ".lock").exists()


def test_a_job_its_node_finished_without_a_done_file_here_fails_naming_the_folder(tmp_path):
    config = load_study("smoke", name="tiny", methods=("random",), scenarios=("calm",),
                        seeds=(0,))
    jobs = [job for job in build_jobs(config, tmp_path / "runs") if job.stage == "evaluate"]
    said = missing_done(jobs[0], grace_s=0.0)
    assert "done.json" in said and NOT_SHARED in said

    class Backend:  # each job "finishes" on a node that writes where the driver cannot see
        slots = 1

        def submit(self, function, job):
            return job.key

        def wait_any(self, handles, timeout=None):
            return [(handle, None) for handle in handles]

    failures = run_graph(jobs, Backend(), lambda job: None, progress=False,
                         check_finished=lambda job: missing_done(job, grace_s=0.0))
    assert set(failures) == {job.key for job in jobs}
    (jobs[0].out_dir).mkdir(parents=True)
    (jobs[0].out_dir / "done.json").write_text("{}")
    assert missing_done(jobs[0], grace_s=0.0) is None


def test_the_driver_sends_absolute_paths_whatever_folder_it_runs_in(tmp_path, monkeypatch):
    """A relative --runs (the default) means the driver's folder, on every node: what is sent
    to a job names only absolute paths, and the manifest stays portable (relative folders)."""
    import study.pipeline

    sent = []
    real = study.pipeline.run_job

    def recording(job, mark=None):
        sent.append((job.out_dir, mark.folder, *job.context.inputs.values()))
        return real(job, mark=mark)

    monkeypatch.setattr(study.pipeline, "run_job", recording)
    monkeypatch.chdir(tmp_path)
    assert _tiny(Path("relative")) == 0
    assert sent and all(path.is_absolute() for paths in sent for path in paths)
    assert {paths[1] for paths in sent} == {tmp_path / "relative" / "runs" / "tiny"}
    manifest = json.loads((tmp_path / "relative/runs/tiny/manifest.json").read_text())
    assert all(not Path(j["folder"]).is_absolute() for j in manifest["jobs"])
    assert not (tmp_path / "relative/runs/tiny/.driver.json").exists()  # only while it runs


# ------------------------------------------------------------ Ray: connecting, its log lines


def test_host_port_reads_an_address_and_leaves_ray_s_own_forms_to_ray():
    from study.world.config import ConfigError

    with pytest.raises(ConfigError, match="port 70000 is not in 1-65535"):
        _host_port("head:70000")
    assert _answers("a..b", 6379, 1.0) is not None  # a name no resolver takes: a reason
    assert _host_port("10.0.0.1:6379") == ("10.0.0.1", 6379)
    assert _host_port("[::1]:6379") == ("::1", 6379)
    assert _host_port("auto") is None
    assert _host_port("ray://head:10001") is None
    assert _host_port("head") is None


def test_an_address_where_nothing_listens_is_one_line_exit_2_within_seconds(tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert _answers("127.0.0.1", port, 1.0) is not None
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "study", "study", "--preset", "smoke", "--quiet",
         "--executor", "ray", "--address", f"127.0.0.1:{port}",
         "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "reports")],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    took = time.monotonic() - started
    line = _one_error_line(done.stderr)
    assert done.returncode == 2 and "nothing answers there" in line, done.stderr
    assert f"127.0.0.1:{port}" in line
    assert took < 30, took  # the stated limit: it hung without one before
    assert not (tmp_path / "runs").exists() and not (tmp_path / "reports").exists()


def test_a_job_whose_node_was_lost_fails_alone_in_one_line_naming_the_node():
    """What ``wait_any`` reports for a task Ray gave up on (its retries spent), and for a job
    that raised: one line each, the first naming the node from Ray's own message."""
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    from study.executors.ray_cluster import NODE_RETRIES, RayBackend

    def failing(error):
        def get(ref):
            raise error
        return get

    backend = object.__new__(RayBackend)  # no cluster: only the error classification
    died = ray.exceptions.NodeDiedError(
        "Task failed because the node it was running on is dead or unavailable. Node IP: "
        "10.0.0.7, node ID: abc. This can happen if the node was preempted.")
    backend.ray = type("FakeRay", (), {"exceptions": ray.exceptions,
                                       "get": staticmethod(failing(died))})
    line = backend._error("ref")
    assert line == (f"NodeDiedError: the node running it was lost (node 10.0.0.7), and so "
                    f"were its {NODE_RETRIES} retries on other nodes")
    raised = ray.exceptions.RayTaskError("run_job", "Traceback ...", ValueError("bad seed"))
    backend.ray.get = staticmethod(failing(raised))
    assert backend._error("ref") == "ValueError: bad seed"


def test_ray_s_threads_write_to_the_log_and_every_other_thread_to_the_terminal():
    terminal, log = StringIO(), StringIO()
    split = _SplitStream(terminal, log)
    split.write("study line\n")
    ray_thread = threading.Thread(target=split.write, args=("raylet dump\n",),
                                  name="ray_listen_error_messages")
    ray_thread.start()
    ray_thread.join()
    other = threading.Thread(target=split.write, args=("worker line\n",), name="pool")
    other.start()
    other.join()
    assert terminal.getvalue() == "study line\nworker line\n"
    assert log.getvalue() == "raylet dump\n"
    split.log_only = True  # Ray's shutdown flushes its held-back lines from the main thread
    split.write("flushed at shutdown\n")
    assert "flushed" in log.getvalue() and "flushed" not in terminal.getvalue()


# ------------------------------------------------------------ the manifest


@pytest.mark.parametrize("content", [
    b"", b"\xff\xfe not json", b"[1, 2]", b'{"jobs": ', b'{"git_commits": 5}',
    b'{"git_commits": ["abc", 3]}', b'{"machines": null}', b'{"machines": ["x"]}',
    b"[" * 100000 + b"]" * 100000])
def test_a_corrupt_or_empty_manifest_is_set_aside_and_the_rerun_rebuilds_it(
        finished, tmp_path, capsys, content):
    root = _copy(finished, tmp_path)
    manifest = root / "runs" / "tiny" / "manifest.json"
    good = json.loads(manifest.read_text())
    results = (root / "reports" / "tiny" / "results.csv").read_bytes()
    manifest.write_bytes(content)
    assert _tiny(root) == 0
    err = capsys.readouterr().err
    note = [line for line in err.splitlines() if "manifest.json could not be read" in line]
    assert len(note) == 1 and "set aside as manifest.json.unreadable-" in note[0], err
    aside = list(manifest.parent.glob("manifest.json.unreadable-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == content  # kept, never deleted
    rebuilt = json.loads(manifest.read_text())
    assert rebuilt["jobs"] == good["jobs"] and rebuilt["study"] == good["study"]
    assert (root / "reports" / "tiny" / "results.csv").read_bytes() == results
    assert not list((root / "runs").rglob("error.txt"))


def test_report_on_a_corrupt_manifest_is_one_line_exit_2(finished, tmp_path, capsys):
    root = _copy(finished, tmp_path)
    (root / "runs" / "tiny" / "manifest.json").write_bytes(b"\x00\x01")
    assert main(["report", "--name", "tiny", "--runs", str(root / "runs"),
                 "--out", str(tmp_path / "out")]) == 2
    assert "not a study manifest" in _one_error_line(capsys.readouterr().err)


def _edit_manifest(root: Path, change) -> None:
    path = root / "runs" / "tiny" / "manifest.json"
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))


@pytest.mark.parametrize("field, value, expected", [
    ("method", "oracle", "names method 'oracle', which this project does not know"),
    ("stage", "telepathy", "names stage 'telepathy', which this project does not know"),
])
def test_report_refuses_a_manifest_naming_an_unknown_method_or_stage(
        finished, tmp_path, capsys, field, value, expected):
    root = _copy(finished, tmp_path)

    def change(manifest):
        job = next(j for j in manifest["jobs"] if j["stage"] == "evaluate")
        job[field] = value

    _edit_manifest(root, change)
    assert main(["report", "--name", "tiny", "--runs", str(root / "runs"),
                 "--out", str(tmp_path / "out")]) == 2
    assert expected in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_report_refuses_a_study_folder_copied_under_another_name(finished, tmp_path, capsys):
    root = _copy(finished, tmp_path)
    (root / "runs" / "tiny").rename(root / "runs" / "other")
    assert main(["report", "--name", "other", "--runs", str(root / "runs"),
                 "--out", str(tmp_path / "out")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "the manifest of study 'tiny', not of 'other'" in line
    assert not (tmp_path / "out" / "other").exists()


# ------------------------------------------------------------ read-only runs, odd paths


READ_ONLY_BIND = "mount --bind -o ro {0} {0} && ! touch {0}/.probe 2>/dev/null"


def _read_only_mount_works(folder: Path) -> str | None:
    """None if this process can bind ``folder`` over itself read-only in a mount namespace of
    its own (``unshare``; no root needed where user namespaces are allowed), else why not."""
    if shutil.which("unshare") is None:
        return "no unshare command"
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            READ_ONLY_BIND.format(folder)], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"unshare and mount: {(probe.stderr.strip() or 'no read-only mount')[:120]}"
    return None


def test_report_reads_a_read_only_runs_folder_without_a_lock(finished, tmp_path):
    root = _copy(finished, tmp_path)
    runs = root / "runs"
    why = _read_only_mount_works(runs)
    if why is not None:
        pytest.skip(f"cannot make a read-only bind mount here ({why})")
    script = (f"{READ_ONLY_BIND.format(runs)} || exit 9; "
              f"exec {sys.executable} -m study report --name tiny --runs {runs} "
              f"--out {tmp_path / 'out'}")
    done = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                           script], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]  # 9: the mount was not read-only
    assert (tmp_path / "out" / "tiny" / "results.csv").read_bytes() == (
        root / "reports" / "tiny" / "results.csv").read_bytes()
    assert not (runs / "tiny" / ".lock").exists()


def test_a_dangling_symbolic_link_as_runs_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "runs").symlink_to(tmp_path / "unmounted" / "share")
    assert _tiny(tmp_path) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "is a symbolic link to" in line and "which does not exist" in line
    assert "room" not in line
    assert not (tmp_path / "unmounted").exists()


@pytest.mark.parametrize("code, advice", [
    (errno.ENOSPC, "once there is room"),
    (errno.EROFS, "once that folder is writable"),
    (errno.EIO, "once that is fixed"),
])
def test_an_os_error_says_what_happened_and_room_only_for_a_full_disk(
        monkeypatch, capsys, code, advice):
    def fails(args):
        raise OSError(code, "what the system said", "/some/file")

    monkeypatch.setattr("study.cli._cmd_scenario", fails)
    assert main(["scenario"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("error: /some/file: what the system said; finished work is kept")
    assert line.endswith(advice)


def test_a_study_whose_node_sees_another_folder_ends_in_one_line_exit_2(
        tmp_path, monkeypatch, capsys):
    """The setup is wrong, not a job: exit 2, and the message says what --runs must be."""
    def elsewhere(mark):
        raise FolderNotShared(f"node far-away sees no study folder at {mark.folder}: "
                              f"{NOT_SHARED}")

    monkeypatch.setattr(StudyMark, "check", elsewhere)
    assert _tiny(tmp_path) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "node far-away sees no study folder" in line and line.endswith(NOT_SHARED)
    assert not list((tmp_path / "runs").rglob("done.json"))
