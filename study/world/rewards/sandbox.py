"""Run untrusted reward code in a separate, confined process, a batch of transitions at a time.

``SandboxedReward(source, limits)`` starts one worker process (``_worker.py``, run by this
Python with ``-I``) with an **empty environment** (``env={}``: the API key and every other
variable stay behind), in an **empty temporary directory**, with every inherited descriptor
but its pipes closed. The worker confines itself before it sees the candidate (its docstring
lists the layers: resource limits on CPU time, address space, file size 0, no new process and
no new file descriptor — so no file, socket or pipe can be opened — and an audit hook) and the
parent adds what a confined process cannot do for itself:

- a **wall-clock timeout** on every exchange; past it the worker is killed;
- a **cap on the bytes read back**: the header line is at most ``HEADER_BYTES`` and the
  payload exactly T·N·8 bytes, announced in the header and checked against the expected shape
  before it is read;
- **checks of the rewards**: shape [T, N] and every value finite.

Any failure raises ``SandboxError`` (with the reason: a timeout, a limit hit, the candidate's
exception, a wrong shape, a non-finite value) and stops the worker: a candidate that failed
once is not asked again. The static checks (``checks.py``) come first in the design loop;
this module does not rely on them, which the tests show by calling it directly.

``call`` sends one batch (any T) and gets the rewards back; the cost per call is a pipe round
trip (≈ 0.1-0.3 ms for a few worlds), so the trainer calls it once per batched step and the
probes once per rollout.
"""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydantic import Field

from study.world.config import StrictModel

WORKER = Path(__file__).with_name("_worker.py")
HEADER_BYTES = 8192
STARTUP_TIMEOUT_S = 60.0  # importing numpy on a busy machine; no candidate code runs yet


class SandboxLimits(StrictModel):
    """Limits of one sandboxed worker (one candidate)."""

    cpu_s: float = Field(120.0, gt=0, le=86_400, description="CPU seconds over the worker's "
                         "whole life (all its calls)")
    memory_mb: int = Field(512, ge=16, le=1_000_000, description="address space beyond what "
                           "Python and numpy take at start")
    call_timeout_s: float = Field(10.0, gt=0, le=3_600, description="wall clock for loading "
                                  "the code and for each call")
    output_bytes: int = Field(64 * 1024 * 1024, ge=1024, description="most payload bytes one "
                              "reply may carry")
    stdout_chars: int = Field(10_000, ge=0, description="most characters a candidate may "
                              "print per call")


class SandboxError(RuntimeError):
    """The candidate failed in the sandbox; ``str(err)`` is the reason, one line."""


class SandboxedReward:
    """``reward(state)`` of an untrusted candidate, run in a confined worker process."""

    def __init__(self, source: str, limits: SandboxLimits | None = None) -> None:
        self.limits = limits or SandboxLimits()
        self.last_stdout = ""
        self.calls = 0
        self._workdir = Path(tempfile.mkdtemp(prefix="reward-sandbox-"))
        self._proc: subprocess.Popen | None = subprocess.Popen(
            [sys.executable, "-I", str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, env={}, cwd=self._workdir, close_fds=True,
            start_new_session=True,  # a stray signal to our group never reaches it, nor back
        )
        self._buffer = b""
        os.set_blocking(self._proc.stdin.fileno(), False)
        os.set_blocking(self._proc.stdout.fileno(), False)
        try:
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            self._send({"op": "start", "cpu_s": self.limits.cpu_s,
                        "memory_mb": self.limits.memory_mb}, b"", deadline)
            self._expect_ok(self._read_header(deadline), "start")
            deadline = time.monotonic() + self.limits.call_timeout_s
            self._send({"op": "load", "source": source,
                        "stdout_chars": self.limits.stdout_chars}, b"", deadline)
            self._expect_ok(self._read_header(deadline), "loading the code")
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------------------- calls

    def __call__(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """The candidate's rewards [T, N] for a batch of transitions (``state.STATE_FIELDS``)."""
        if self._proc is None:
            raise SandboxError("the sandbox was stopped after an earlier failure")
        expect = tuple(state["energy_j"].shape)
        fields, chunks = [], []
        for name, value in state.items():
            array = np.ascontiguousarray(value, dtype="<f8")
            fields.append([name, list(array.shape)])
            chunks.append(array.tobytes())
        size = 8 * math.prod(expect)
        if size > self.limits.output_bytes:
            raise SandboxError(f"a batch of {expect} rewards exceeds the output cap")
        try:
            deadline = time.monotonic() + self.limits.call_timeout_s
            self._send({"op": "eval", "fields": fields, "expect": list(expect)},
                       b"".join(chunks), deadline)
            header = self._read_header(deadline)
            self._expect_ok(header, "computing rewards")
            if header.get("shape") != list(expect):
                raise SandboxError(f"reward returned shape {header.get('shape')}, expected "
                                   f"{list(expect)}")
            payload = self._read_exact(size, deadline)
        except BaseException:
            self.close()
            raise
        rewards = np.frombuffer(payload, dtype="<f8").reshape(expect).astype(np.float64)
        self.calls += 1
        bad = ~np.isfinite(rewards)
        if bad.any():
            t, j = np.argwhere(bad)[0]
            self.close()
            raise SandboxError(f"reward is not finite ({rewards[t, j]}) at transition {t}, "
                               f"AUV {j}; {int(bad.sum())} of {rewards.size} values")
        return rewards

    def close(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            proc.stdin.close()
            proc.stdout.close()
        shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self) -> SandboxedReward:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_proc", None) is not None:
            self.close()

    # ---------------------------------------------------------------------------- the pipes

    def _expect_ok(self, header: dict, stage: str) -> None:
        self.last_stdout = str(header.get("stdout", ""))[:2000]
        if header.get("ok") is not True:
            raise SandboxError(f"{stage}: {str(header.get('error', 'failed'))[:2000]}")

    def _send(self, header: dict, payload: bytes, deadline: float) -> None:
        data = json.dumps(header).encode("utf-8") + b"\n" + payload
        fd = self._proc.stdin.fileno()
        view = memoryview(data)
        while view:
            self._wait(fd, deadline, write=True)
            try:
                written = os.write(fd, view)
            except BrokenPipeError:
                raise SandboxError(self._death_reason()) from None
            view = view[written:]

    def _read_header(self, deadline: float) -> dict:
        while b"\n" not in self._buffer:
            if len(self._buffer) > HEADER_BYTES:
                raise SandboxError(f"the worker's reply header exceeds {HEADER_BYTES} bytes")
            self._fill(HEADER_BYTES + 1 - len(self._buffer), deadline)
        # The buffer never holds more than HEADER_BYTES + 1 bytes here, so the line fits.
        line, self._buffer = self._buffer.split(b"\n", 1)
        try:
            header = json.loads(line)
        except ValueError:
            raise SandboxError("the worker sent a malformed reply") from None
        if not isinstance(header, dict):
            raise SandboxError("the worker sent a malformed reply")
        return header

    def _read_exact(self, size: int, deadline: float) -> bytes:
        while len(self._buffer) < size:
            self._fill(size - len(self._buffer), deadline)
        data, self._buffer = self._buffer[:size], self._buffer[size:]
        if self._buffer:
            raise SandboxError("the worker sent more bytes than it announced")
        return data

    def _fill(self, most: int, deadline: float) -> None:
        fd = self._proc.stdout.fileno()
        self._wait(fd, deadline, write=False)
        chunk = os.read(fd, min(most, 1 << 20))
        if not chunk:
            raise SandboxError(self._death_reason())
        self._buffer += chunk

    def _wait(self, fd: int, deadline: float, write: bool) -> None:
        left = deadline - time.monotonic()
        ready = select.select([], [fd], [], max(left, 0))[1] if write else \
            select.select([fd], [], [], max(left, 0))[0]
        if not ready:
            self._proc.kill()
            raise SandboxError(f"timed out after {self.limits.call_timeout_s:g} s of wall "
                               "clock (killed)")

    def _death_reason(self) -> str:
        try:
            code = self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            return "the worker stopped answering (killed)"
        if code in (-9, -24):  # SIGKILL past the hard CPU limit, SIGXCPU at the soft one
            return f"the worker was killed by signal {-code} (CPU limit {self.limits.cpu_s:g} s)"
        if code < 0:
            return f"the worker was killed by signal {-code}"
        return f"the worker exited with status {code}"


def run_trusted(source: str):
    """The ``reward`` function of trusted project code (a built-in designed reward), compiled
    in this process for speed. Never call this on generated code."""
    namespace: dict = {}
    exec(compile(source, "<designed reward>", "exec"), namespace)  # project code only
    return namespace["reward"]
