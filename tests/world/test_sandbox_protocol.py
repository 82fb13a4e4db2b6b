"""The parent side of the reward sandbox trusts nothing that comes back from its worker.

A real worker never misbehaves in these ways, so each test starts a fake one in its place
(``sandbox.WORKER`` pointed at a small script that speaks the protocol, then breaks it one
way): a reply header too long or not JSON, more bytes than announced, a worker that exits or is
killed, a refusal, and the checks the parent makes before it sends anything."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from study.world.rewards import sandbox
from study.world.rewards.sandbox import HEADER_BYTES, SandboxedReward, SandboxError, SandboxLimits

FAST = SandboxLimits(call_timeout_s=5.0, cpu_s=20.0, memory_mb=256)

# The fake worker: answers start and load, then does what EVAL says for each eval request.
FAKE = '''
import json, math, os, signal, sys
read, write = sys.stdin.buffer, sys.stdout.buffer
def reply(header, payload=b""):
    write.write(json.dumps(header).encode() + b"\\n" + payload)
    write.flush()
LOAD = {load!r}
EVAL = {evaluate!r}
while True:
    line = read.readline()
    if not line:
        break
    request = json.loads(line)
    if request["op"] == "start":
        reply({{"ok": True}})
    elif request["op"] == "load":
        exec(LOAD)
    else:
        size = sum(8 * math.prod(shape) for _, shape in request["fields"])
        read.read(size)
        expect = request["expect"]
        rewards = b"\\0" * (8 * math.prod(expect))
        exec(EVAL)
'''
OK_LOAD = 'reply({"ok": True, "stdout": "loaded"})'


def _state(steps: int = 3, auvs: int = 2) -> dict[str, np.ndarray]:
    return {"energy_j": np.ones((steps, auvs)), "repaired": np.zeros((steps, auvs))}


def _fake(monkeypatch, tmp_path, evaluate: str, load: str = OK_LOAD) -> None:
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE.format(load=load, evaluate=evaluate), encoding="utf-8")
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
