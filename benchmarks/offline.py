"""``nox -s bench -- offline``: MAICQL's gradient steps/s beside d3rlpy's CQL, in one run.

Both train on the same dataset (agent 0's transitions of 20 node-repair episodes of the scripted
controller, observations 18, actions 2) with the same sizes: 2×256 hidden layers, batch 256,
10 sampled actions. The peer runs in its own virtualenv (``D3RLPY_PYTHON``, which the nox
session prepares); every contestant is timed once per round, the rounds alternate, and the
medians are printed with their ranges. Printed: gradient steps/s of d3rlpy CQL,
MAICQL fp32 and MAICQL bf16 (CPU autocast) per agent, and their ratios; N = 4 batched agents
against 4 separate single-agent learners; the FLOP/s each MAICQL step achieves (counted by
torch's FLOP counter) against this machine's measured matmul peak in the same precision.
Targets: fp32 ≥ 1× d3rlpy, bf16 ≥ 2× d3rlpy, N = 4 batched ≥ 1.2× four separate learners.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from rl.maicql import MAICQL, MAICQLConfig
from rl.offline import OfflineData
from study.config import load_scenario
from study.evaluate import episode_seeds
from study.policies import GreedyController

BATCH = 256


def _dataset() -> dict[str, np.ndarray]:
    from rl.dataset import rollout

    config = load_scenario("turbulent", max_steps=250)
    data = rollout(config, GreedyController(config), episode_seeds(0, 20))
    valid = np.arange(data["actions"].shape[1])[None, :] < data["lengths"][:, None]
    return {"observations": data["observations"][:, :-1, 0][valid],
            "next_observations": data["observations"][:, 1:, 0][valid],
            "actions": data["actions"][:, :, 0][valid],
            "rewards": data["rewards"][:, :, 0][valid],
            "terminals": data["terminations"][valid].astype(np.float32),
            "timeouts": data["truncations"][valid].astype(np.float32)}


def _offline_data(arrays: dict[str, np.ndarray], n_agents: int) -> OfflineData:
    def stacked(key: str) -> torch.Tensor:
        return torch.as_tensor(arrays[key], dtype=torch.float32)[None].repeat(n_agents, 1, 1) \
            if arrays[key].ndim == 2 else torch.as_tensor(arrays[key])[None].repeat(n_agents, 1)

    return OfflineData(stacked("observations"), stacked("actions"), stacked("rewards"),
                       stacked("next_observations"), stacked("terminals"), "bench")


def _maicql_rate(arrays, n_agents: int, precision: str, steps: int) -> float:
    data = _offline_data(arrays, n_agents)
    learner = MAICQL(n_agents, data.observations.shape[2], data.actions.shape[2],
                     list(range(n_agents)), MAICQLConfig(precision=precision))
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        learner.update(data.sample(BATCH, generator))
    start = time.perf_counter()
    for _ in range(steps):
        learner.update(data.sample(BATCH, generator))
    return steps / (time.perf_counter() - start)


def _separate_rate(arrays, n_agents: int, steps: int) -> float:
    """n_agents single-agent learners, updated in turn: agent-steps/s."""
    data = _offline_data(arrays, 1)
    learners = [MAICQL(1, data.observations.shape[2], data.actions.shape[2], [j])
                for j in range(n_agents)]
    generator = torch.Generator().manual_seed(0)
    for learner in learners:
        learner.update(data.sample(BATCH, generator))
    start = time.perf_counter()
    for _ in range(steps):
        for learner in learners:
            learner.update(data.sample(BATCH, generator))
    return steps * n_agents / (time.perf_counter() - start)


def _flops_per_step(arrays, precision: str) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    data = _offline_data(arrays, 1)
    learner = MAICQL(1, data.observations.shape[2], data.actions.shape[2], [0],
                     MAICQLConfig(precision=precision))
    batch = data.sample(BATCH, torch.Generator().manual_seed(0))
    counter = FlopCounterMode(display=False)
    with counter:
        learner.update(batch)
    return float(counter.get_total_flops())


def _matmul_peak(dtype: torch.dtype) -> float:
    a = torch.randn(2048, 2048).to(dtype)
    for _ in range(2):
        a @ a
    times = []
    for _ in range(5):
        start = time.perf_counter()
        a @ a
        times.append(time.perf_counter() - start)
    return 2 * 2048**3 / min(times)


def _peer_rate(python: str, path: Path, steps: int) -> float:
    peer = Path(__file__).with_name("d3rlpy_peer.py")
    out = subprocess.run([python, str(peer), str(path), str(steps)], capture_output=True,
                         text=True, timeout=1800, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["steps_per_s"]


def _spread(rates: list[float]) -> str:
    return f"median of {len(rates)}, range {min(rates):.2f}-{max(rates):.2f}"


def run(quick: bool = False) -> None:
    steps = 20 if quick else 60
    rounds = 2 if quick else 5
    python = os.environ.get("D3RLPY_PYTHON")
    arrays = _dataset()
    peer, fp32, bf16, batched, separate = [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "dataset.npz"
        np.savez(path, **arrays)
        # Every contestant once per round, in turn, so that the machine's slow spells (a
        # shared 2-core machine drifts by ±20% over a minute) hit all of them alike; medians.
        for _ in range(rounds):
            if python:
                peer.append(_peer_rate(python, path, steps))
            fp32.append(_maicql_rate(arrays, 1, "fp32", steps))
            bf16.append(_maicql_rate(arrays, 1, "bf16", steps))
            batched.append(_maicql_rate(arrays, 4, "fp32", steps // 2) * 4)
            separate.append(_separate_rate(arrays, 4, steps // 2))
    fp32_rate, bf16_rate = statistics.median(fp32), statistics.median(bf16)
    print(f"== Offline gradient steps/s per agent (2×256, batch {BATCH}, 10 action samples, "
          f"{len(arrays['rewards'])} transitions; {rounds} alternating rounds) ==")
    if peer:
        peer_rate = statistics.median(peer)
        print(f"  d3rlpy 2.8.1 CQL (defaults)      {peer_rate:8.2f}   ({_spread(peer)})")
        fp32_ratio, bf16_ratio = fp32_rate / peer_rate, bf16_rate / peer_rate
        print(f"  MAICQL fp32                      {fp32_rate:8.2f}   ratio {fp32_ratio:5.2f}x"
              f"   (target >= 1x: {'met' if fp32_ratio >= 1 else 'NOT met'}; {_spread(fp32)})")
        print(f"  MAICQL bf16 autocast             {bf16_rate:8.2f}   ratio {bf16_ratio:5.2f}x"
              f"   (target >= 2x: {'met' if bf16_ratio >= 2 else 'NOT met'}; {_spread(bf16)})")
    else:
        print("  d3rlpy peer skipped: set D3RLPY_PYTHON (the nox session does)")
        print(f"  MAICQL fp32 {fp32_rate:8.2f}, bf16 {bf16_rate:8.2f}")
    batched_rate, separate_rate = statistics.median(batched), statistics.median(separate)
    ratio = batched_rate / separate_rate
    print("== N = 4 agents, fp32: batched vs four separate learners (agent-steps/s) ==")
    print(f"  batched {batched_rate:8.2f} ({_spread(batched)})")
    print(f"  separate {separate_rate:7.2f} ({_spread(separate)})")
    print(f"  ratio {ratio:5.2f}x   (target >= 1.2x: {'met' if ratio >= 1.2 else 'NOT met'})")
    print("== Arithmetic: achieved FLOP/s of a MAICQL step vs this machine's matmul peak ==")
    for name, rate, dtype in (("fp32", fp32_rate, torch.float32),
                              ("bf16", bf16_rate, torch.bfloat16)):
        flops = _flops_per_step(arrays, name)
        peak = _matmul_peak(dtype)
        print(f"  {name}: {flops / 1e9:6.2f} GFLOP per step, {rate * flops / 1e9:7.1f} GFLOP/s "
              f"achieved, peak {peak / 1e9:7.1f} GFLOP/s ({100 * rate * flops / peak:4.1f}%)")
