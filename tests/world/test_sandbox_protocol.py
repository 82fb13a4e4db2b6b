"""The parent side of the reward sandbox trusts nothing that comes back from its worker.

A real worker never misbehaves in these ways, so each test starts a fake one in its place
(``sandbox.WORKER`` pointed at a small script that speaks the protocol, then breaks it one
way): a reply header too long or not JSON, more bytes than announced, a worker that exits or is
killed, a refusal, and the checks the parent makes before it sends anything."""

from __future__ import annotations

import math
import signal
import struct

import numpy as np
import pytest

from study.world.rewards import sandbox
from study.world.rewards.sandbox import HEADER_BYTES, SandboxedReward, SandboxError, SandboxLimits

FAST = SandboxLimits(call_timeout_s=5.0, cpu_s=20.0, memory_mb=256)

# The fake worker: does what START, LOAD and EVAL say for each request of the protocol.
FAKE = '''
import json, math, os, signal, struct, sys, time
read, write = sys.stdin.buffer, sys.stdout.buffer
def reply(header, payload=b""):
    write.write(json.dumps(header).encode() + b"\\n" + payload)
    write.flush()
START, LOAD, EVAL = {start!r}, {load!r}, {evaluate!r}
while True:
    line = read.readline()
    if not line:
        break
    request = json.loads(line)
    if request["op"] == "start":
        exec(START)
    elif request["op"] == "load":
        exec(LOAD)
    elif request["op"] == "eval":
        size = sum(8 * math.prod(shape) for _, shape in request["fields"])
        data = read.read(size)
        expect = request["expect"]
        rewards = b"\\0" * (8 * math.prod(expect))
        exec(EVAL)
    else:
        reply({{"ok": False, "error": "unknown op " + request["op"]}})
'''
OK_START = 'reply({"ok": True})'
OK_LOAD = 'reply({"ok": True, "stdout": "loaded"})'


def _state(steps: int = 3, auvs: int = 2) -> dict[str, np.ndarray]:
    return {"energy_j": np.ones((steps, auvs)), "repaired": np.zeros((steps, auvs))}


def _fake(monkeypatch, tmp_path, evaluate: str, load: str = OK_LOAD,
          start: str = OK_START) -> None:
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE.format(start=start, load=load, evaluate=evaluate), encoding="utf-8")
    monkeypatch.setattr(sandbox, "WORKER", script)


def test_a_well_behaved_fake_is_read_exactly(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, 'reply({"ok": True, "shape": expect, "stdout": "hi"}, '
                                 'b"".join(__import__("struct").pack("<d", i) '
                                 'for i in range(math.prod(expect))))')
    with SandboxedReward("ignored", FAST) as reward:
        assert reward.last_stdout == "loaded"
        np.testing.assert_array_equal(reward(_state()), np.arange(6.0).reshape(3, 2))
        assert reward.last_stdout == "hi" and reward.calls == 1
        np.testing.assert_array_equal(reward(_state(1, 2)), [[0.0, 1.0]])
        assert reward.calls == 2


@pytest.mark.parametrize(("evaluate", "reason"), [
    ('write.write(b"x" * (2 * HEADER)); write.flush()',
     f"the worker's reply header exceeds {HEADER_BYTES} bytes"),
    ('write.write(b"x" * (HEADER + 5) + b"\\n"); write.flush()',
     f"the worker's reply header exceeds {HEADER_BYTES} bytes"),
    ('write.write(b"{not json\\n"); write.flush()', "the worker sent a malformed reply"),
    ('write.write(b"[1, 2]\\n"); write.flush()', "the worker sent a malformed reply"),
    ('reply({"ok": True, "shape": expect}, rewards + b"extra")',
     "the worker sent more bytes than it announced"),
    ('reply({"ok": True, "shape": [expect[0]]}, rewards)',
     "reward returned shape [3], expected [3, 2]"),
    ('reply({"ok": False, "error": "ZeroDivisionError: x"})',
     "computing rewards: ZeroDivisionError: x"),
    ('reply({"ok": "yes", "shape": expect}, rewards)', "computing rewards: failed"),
    ("sys.exit(3)", "the worker exited with status 3"),
    ("os.kill(os.getpid(), signal.SIGTERM)",
     f"the worker was killed by signal {int(signal.SIGTERM)}"),
    ("os.kill(os.getpid(), signal.SIGKILL)",
     f"the worker was killed by signal {int(signal.SIGKILL)} (CPU limit 20 s)"),
    ("os.kill(os.getpid(), signal.SIGXCPU)",
     f"the worker was killed by signal {int(signal.SIGXCPU)} (CPU limit 20 s)"),
    ('reply({"ok": True, "shape": expect}, rewards[:8]); sys.exit(0)',
     "the worker exited with status 0"),
])
def test_a_broken_reply_is_refused_with_its_reason(monkeypatch, tmp_path, evaluate, reason):
    _fake(monkeypatch, tmp_path, evaluate.replace("HEADER", str(HEADER_BYTES)))
    reward = SandboxedReward("ignored", FAST)
    with pytest.raises(SandboxError) as err:
        reward(_state())
    assert str(err.value) == reason
    # Stopped, and not asked again.
    with pytest.raises(SandboxError, match=r"^the sandbox was stopped after an earlier failure$"):
        reward(_state())


def test_a_refusal_at_load_names_the_stage_and_keeps_the_message_short(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "pass", load='reply({"ok": False, "error": "E" * 5000})')
    with pytest.raises(SandboxError) as err:
        SandboxedReward("ignored", FAST)
    assert str(err.value) == "loading the code: " + "E" * 2000
    _fake(monkeypatch, tmp_path, "pass", load='reply({"ok": False})')
    with pytest.raises(SandboxError, match=r"^loading the code: failed$"):
        SandboxedReward("ignored", FAST)


def test_a_silent_worker_times_out_on_the_wall_clock(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "import time; time.sleep(60)")
    reward = SandboxedReward("ignored", SandboxLimits(call_timeout_s=0.5, cpu_s=20.0))
    with pytest.raises(SandboxError, match=r"^timed out after 0\.5 s of wall clock \(killed\)$"):
        reward(_state())


def test_a_batch_beyond_the_output_cap_is_refused_before_it_is_sent(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "sys.exit(7)")  # were it sent, the worker would exit
    limits = SandboxLimits(call_timeout_s=5.0, cpu_s=20.0, output_bytes=1024)
    with SandboxedReward("ignored", limits) as reward:
        assert 8 * math.prod((64, 2)) == 1024  # exactly the cap: allowed
        with pytest.raises(SandboxError, match=r"^the worker exited with status 7$"):
            reward(_state(64, 2))
    too_large = r"^a batch of \(65, 2\) rewards exceeds the output cap$"
    with SandboxedReward("ignored", limits) as reward, pytest.raises(SandboxError,
                                                                      match=too_large):
        reward(_state(65, 2))


def test_closing_stops_the_worker_and_removes_its_folder(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, 'reply({"ok": True, "shape": expect}, rewards)')
    reward = SandboxedReward("ignored", FAST)
    process, folder = reward._proc, reward._workdir
    assert folder.is_dir() and process.poll() is None
    reward.close()
    assert process.poll() is not None and not folder.exists()
    reward.close()  # a second close is harmless
    with SandboxedReward("ignored", FAST) as reward:
        process = reward._proc
    assert process.poll() is not None


def test_the_worker_starts_alone_in_an_empty_folder_with_nothing_inherited(monkeypatch,
                                                                           tmp_path):
    """What the worker finds (reported back by the fake as its stdout): an environment with
    nothing of the parent's, an empty working folder of its own, only the three standard
    descriptors, stderr on /dev/null, and a session of its own."""
    import json
    import os

    monkeypatch.setenv("REWARD_SANDBOX_TEST_SECRET", "hunter2")
    leaked_read, leaked_write = os.pipe()
    os.set_inheritable(leaked_write, True)  # one the parent would pass on if it did not close
    try:
        _fake(monkeypatch, tmp_path, "pass", load=(
            'reply({"ok": True, "stdout": json.dumps({"env": dict(os.environ), '
            '"cwd": os.getcwd(), "files": os.listdir("."), '
            '"fds": sorted(int(fd) for fd in os.listdir("/proc/self/fd")), '
            '"stderr": os.readlink("/proc/self/fd/2"), '
            '"session": os.getsid(0) == os.getpid()})})'))
        with SandboxedReward("ignored", FAST) as reward:
            seen = json.loads(reward.last_stdout)
            folder = reward._workdir
    finally:
        os.close(leaked_read)
        os.close(leaked_write)
    assert set(seen["env"]) <= {"LC_CTYPE"}  # Python's locale coercion may add this one
    assert seen["cwd"] == str(folder) and folder.name.startswith("reward-sandbox-")
    assert seen["files"] == []
    # The three standard descriptors, and the one listdir held open while it listed them.
    assert seen["fds"][:3] == [0, 1, 2] and len(seen["fds"]) <= 4
    assert seen["stderr"] == "/dev/null" and seen["session"] is True


def test_a_refusal_at_start_names_the_stage(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "pass", start='reply({"ok": False, "error": "no limits"})')
    with pytest.raises(SandboxError, match=r"^start: no limits$"):
        SandboxedReward("ignored", FAST)


def test_large_batches_cross_the_pipes_whole_both_ways(monkeypatch, tmp_path):
    """A batch of 50,000 × 4 transitions (1.6 MB each way, many pipe buffers): every byte
    written, and the reply read in chunks, here the doubled fields sent in as the rewards."""
    _fake(monkeypatch, tmp_path, 'values = struct.unpack("<%dd" % (len(data) // 8), data); '
                                 'half = len(values) // 2; '
                                 'reply({"ok": True, "shape": expect}, struct.pack('
                                 '"<%dd" % half, *(2 * v for v in values[:half])))')
    steps, auvs = 50_000, 4
    energy = np.arange(steps * auvs, dtype=float).reshape(steps, auvs)
    with SandboxedReward("ignored", FAST) as reward:
        out = reward({"energy_j": energy, "repaired": np.zeros((steps, auvs))})
    np.testing.assert_array_equal(out, 2 * energy)
    assert reward.last_stdout == ""  # a reply without stdout leaves none


def test_the_fields_are_sent_as_little_endian_float64_whatever_their_type(monkeypatch,
                                                                          tmp_path):
    _fake(monkeypatch, tmp_path, 'reply({"ok": True, "shape": expect}, data[:len(rewards)])')
    with SandboxedReward("ignored", FAST) as reward:
        as_ints = reward({"energy_j": np.array([[1, 2], [3, 4]], dtype=np.int32),
                          "repaired": np.zeros((2, 2), dtype=np.float32)})
    np.testing.assert_array_equal(as_ints, [[1.0, 2.0], [3.0, 4.0]])
    assert as_ints.dtype == np.float64


def test_reward_bytes_that_look_like_newlines_are_data(monkeypatch, tmp_path):
    newline_float = struct.unpack("<d", b"\n" * 8)[0]  # every byte 0x0A, and finite
    _fake(monkeypatch, tmp_path, 'reply({"ok": True, "shape": expect}, b"\\n" * len(rewards))')
    with SandboxedReward("ignored", FAST) as reward:
        np.testing.assert_array_equal(reward(_state()), np.full((3, 2), newline_float))


def test_a_header_of_exactly_the_cap_is_read(monkeypatch, tmp_path):
    # {"ok": true, "shape": [3, 2], "pad": "xxx…"}: padded to HEADER_BYTES exactly.
    _fake(monkeypatch, tmp_path, 'head = {"ok": True, "shape": expect, "pad": ""}; '
                                 'head["pad"] = "x" * (HEADER - len(json.dumps(head))); '
                                 'assert len(json.dumps(head)) == HEADER; reply(head, rewards)'
          .replace("HEADER", str(HEADER_BYTES)))
    with SandboxedReward("ignored", FAST) as reward:
        np.testing.assert_array_equal(reward(_state()), np.zeros((3, 2)))


def test_the_first_non_finite_reward_is_named(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, 'reply({"ok": True, "shape": expect}, struct.pack("<6d", '
                                 '0.0, 1.0, 2.0, float("inf"), 4.0, float("nan")))')
    reward = SandboxedReward("ignored", FAST)
    with pytest.raises(SandboxError) as err:
        reward(_state())
    assert str(err.value) == "reward is not finite (inf) at transition 1, AUV 1; 2 of 6 values"


def test_a_worker_that_stops_reading_cannot_hold_the_parent_past_the_wall_clock(
        monkeypatch, tmp_path):
    # It sleeps for an hour: were the parent's writes blocking, or its waits without a limit,
    # the call would hang with it.
    _fake(monkeypatch, tmp_path, "pass", load=f"{OK_LOAD}; time.sleep(3600)")
    reward = SandboxedReward("ignored", SandboxLimits(call_timeout_s=0.5, cpu_s=20.0))
    with pytest.raises(SandboxError, match=r"^timed out after 0\.5 s of wall clock \(killed\)$"):
        reward(_state(200_000, 2))  # 3.2 MB: far more than a pipe holds


def test_a_worker_gone_before_the_request_is_named(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "pass", load=f"{OK_LOAD}; sys.exit(4)")
    reward = SandboxedReward("ignored", FAST)
    reward._proc.wait(timeout=10)  # it has exited: the request meets a closed pipe
    with pytest.raises(SandboxError, match=r"^the worker exited with status 4$"):
        reward(_state(200_000, 2))


def test_a_worker_that_closes_its_output_but_lives_on_is_killed(monkeypatch, tmp_path):
    _fake(monkeypatch, tmp_path, "write.close(); os.close(1); time.sleep(60)")
    reward = SandboxedReward("ignored", FAST)
    process = reward._proc
    with pytest.raises(SandboxError, match=r"^the worker stopped answering \(killed\)$"):
        reward(_state())
    assert process.poll() is not None


def test_a_sandbox_dropped_without_closing_stops_its_worker(monkeypatch, tmp_path):
    import gc

    _fake(monkeypatch, tmp_path, "pass")
    reward = SandboxedReward("ignored", FAST)
    process, folder = reward._proc, reward._workdir
    del reward
    gc.collect()
    assert process.poll() is not None and not folder.exists()


def test_trusted_code_runs_in_this_process():
    from study.world.rewards.sandbox import run_trusted

    reward = run_trusted("import numpy as np\nSCALE = 3.0\n"
                         "def reward(state):\n    return SCALE * state['energy_j']\n")
    np.testing.assert_array_equal(reward({"energy_j": np.ones((2, 2))}), np.full((2, 2), 3.0))
    with pytest.raises(KeyError):
        run_trusted("def not_reward(state):\n    return 0\n")
    with pytest.raises(SyntaxError) as err:
        run_trusted("def reward(state)\n    return 0\n")
    assert err.value.filename == "<designed reward>"
