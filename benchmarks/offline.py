"""``nox -s bench -- offline``: MAICQL's and IQL's gradient steps/s beside d3rlpy's CQL and
IQL, in one run.

All train on the same dataset (agent 0's transitions of 20 node-repair episodes of the
scripted controller, observations 18, actions 2, already in [−1, 1]) with the same sizes:
2×256 hidden layers, batch 256; CQL with 10 sampled actions. The peers run in their own
virtualenv (``D3RLPY_PYTHON``, which the nox session prepares), each a process that runs
bursts of gradient steps on request.

Timing protocol: every contestant is built and warmed up once; then, round after round, each
runs one short burst (a few gradient steps, about a third of a second) in turn. A shared
2-core machine drifts by ±20% over a minute; bursts this short and interleaved see the same
drift, so the ratios of the summed times are steady where the medians of minute-long runs were
not. Printed: gradient steps/s of d3rlpy CQL, MAICQL fp32 and MAICQL bf16 (CPU autocast) per
agent and their ratios; the same for d3rlpy IQL against IQL fp32 and bf16; N = 4 batched
agents against 4 separate single-agent learners (MAICQL); with each ratio the range of the
per-round ratios; the FLOP/s each MAICQL and IQL step achieves (counted by torch's FLOP
counter) against this machine's measured matmul peak in the same precision.
Targets: MAICQL fp32 ≥ 1× d3rlpy CQL, bf16 ≥ 2×; IQL fp32 ≥ 1× d3rlpy IQL (bf16: no
target); N = 4 batched ≥ 1.2× four separate learners.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from rl.iql import IQL, IQLConfig
from rl.maicql import MAICQL, MAICQLConfig
from rl.offline import OfflineData
from study.world.config import load_scenario
from study.world.policies import GreedyController
from study.world.seeding import episode_seeds

BATCH = 256
Burst = Callable[[int], float]  # runs K gradient steps, returns the seconds they took


def _dataset() -> dict[str, np.ndarray]:
    from rl.dataset import rollout

    config = load_scenario("turbulent", max_steps=250)
    data = rollout(config, GreedyController(config), episode_seeds(0, 20, "train"))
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


def _timed(step: Callable[[], None]) -> Burst:
    def burst(steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            step()
        return time.perf_counter() - start

    return burst


def _maicql_burst(arrays, n_agents: int, precision: str, hidden: int = 256) -> Burst:
    data = _offline_data(arrays, n_agents)
    learner = MAICQL(n_agents, data.observations.shape[2], data.actions.shape[2],
                     list(range(n_agents)),
                     MAICQLConfig(hidden=(hidden, hidden), precision=precision))
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        learner.update(data.sample(BATCH, generator))
    return _timed(lambda: learner.update(data.sample(BATCH, generator)))


def _iql_burst(arrays, precision: str) -> Burst:
    data = _offline_data(arrays, 1)
    learner = IQL(1, data.observations.shape[2], data.actions.shape[2], [0],
                  IQLConfig(precision=precision))
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        learner.update(data.sample(BATCH, generator))
    return _timed(lambda: learner.update(data.sample(BATCH, generator)))


def _separate_burst(arrays, n_agents: int, hidden: int = 256) -> Burst:
    """n_agents single-agent learners; one step updates each of them in turn."""
    data = _offline_data(arrays, 1)
    learners = [MAICQL(1, data.observations.shape[2], data.actions.shape[2], [j],
                       MAICQLConfig(hidden=(hidden, hidden))) for j in range(n_agents)]
    generator = torch.Generator().manual_seed(0)
    for learner in learners:
        learner.update(data.sample(BATCH, generator))

    def step() -> None:
        for learner in learners:
            learner.update(data.sample(BATCH, generator))

    return _timed(step)


@contextmanager
def _peer_burst(python: str, algo: str, path: Path) -> Iterator[Burst]:
    peer = Path(__file__).with_name("d3rlpy_peer.py")
    process = subprocess.Popen([python, str(peer), algo, str(path)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    try:
        for line in process.stdout:  # d3rlpy logs its set-up to stdout first
            if line.strip() == "ready":
                break
        else:
            raise RuntimeError(f"the d3rlpy peer failed to start (exit {process.wait()})")

        def burst(steps: int) -> float:
            process.stdin.write(f"{steps}\n")
            process.stdin.flush()
            return float(process.stdout.readline())

        yield burst
    finally:
        process.stdin.close()  # the peer's loop ends at end of input
        process.wait(timeout=60)


def _flops_per_step(arrays, precision: str, algo: str = "maicql") -> float:
    from torch.utils.flop_counter import FlopCounterMode

    data = _offline_data(arrays, 1)
    learner = (MAICQL(1, data.observations.shape[2], data.actions.shape[2], [0],
                      MAICQLConfig(precision=precision)) if algo == "maicql" else
               IQL(1, data.observations.shape[2], data.actions.shape[2], [0],
                   IQLConfig(precision=precision)))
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


def _interleave(contestants: dict[str, tuple[Burst, int, int]], rounds: int
                ) -> dict[str, list[float]]:
    """Seconds per round of each contestant ``(burst, steps per round, agents)``."""
    seconds: dict[str, list[float]] = {name: [] for name in contestants}
    for _ in range(rounds):
        for name, (burst, steps, _) in contestants.items():
            seconds[name].append(burst(steps))
    return seconds


def _compare(name: str, rate: float, rate_peer: float, mine: list[float], theirs: list[float],
             target: float | None) -> str:
    """One line: the rate, its ratio to the peer's (summed times) and the per-round range."""
    per_round = [t / m for m, t in zip(mine, theirs, strict=True)]
    ratio = rate / rate_peer
    verdict = ("no target" if target is None else
               f"target >= {target:g}x: {'met' if ratio >= target else 'NOT met'}")
    return (f"  {name:<30} {rate:8.2f}   ratio {ratio:5.2f}x (rounds {min(per_round):.2f}-"
            f"{max(per_round):.2f})   {verdict}")


def run(quick: bool = False) -> None:
    rounds, steps, steps_n = (4, 3, 1) if quick else (30, 5, 2)
    steps_iql = 8 * steps  # an IQL step is a small fraction of a CQL step's arithmetic
    python = os.environ.get("D3RLPY_PYTHON")
    arrays = _dataset()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "dataset.npz"
        np.savez(path, **arrays)
        contestants = {"fp32": (_maicql_burst(arrays, 1, "fp32"), steps, 1),
                       "bf16": (_maicql_burst(arrays, 1, "bf16"), steps, 1),
                       "iql-fp32": (_iql_burst(arrays, "fp32"), steps_iql, 1),
                       "iql-bf16": (_iql_burst(arrays, "bf16"), steps_iql, 1),
                       "batched": (_maicql_burst(arrays, 4, "fp32"), steps_n, 4),
                       "separate": (_separate_burst(arrays, 4), steps_n, 4),
                       # the quick study's network size, where per-call overheads weigh more
                       "batched-64": (_maicql_burst(arrays, 4, "fp32", 64), 8 * steps_n, 4),
                       "separate-64": (_separate_burst(arrays, 4, 64), 8 * steps_n, 4)}
        if python:
            with _peer_burst(python, "cql", path) as peer, \
                    _peer_burst(python, "iql", path) as peer_iql:
                contestants = {"d3rlpy": (peer, steps, 1),
                               "d3rlpy-iql": (peer_iql, steps_iql, 1), **contestants}
                seconds = _interleave(contestants, rounds)
        else:
            seconds = _interleave(contestants, rounds)
    # agent-steps/s of each contestant over all its rounds
    rate = {name: agents * steps_of * rounds / sum(seconds[name])
            for name, (_, steps_of, agents) in contestants.items()}
    print(f"== Offline gradient steps/s per agent (2×256, batch {BATCH}, 10 action samples, "
          f"{len(arrays['rewards'])} transitions; {rounds} interleaved rounds) ==")
    if python:
        print(f"  d3rlpy 2.8.1 CQL (defaults)      {rate['d3rlpy']:8.2f}")
        print(_compare("MAICQL fp32", rate["fp32"], rate["d3rlpy"], seconds["fp32"],
                       seconds["d3rlpy"], 1))
        print(_compare("MAICQL bf16 autocast", rate["bf16"], rate["d3rlpy"], seconds["bf16"],
                       seconds["d3rlpy"], 2))
        print(f"  d3rlpy 2.8.1 IQL (defaults)      {rate['d3rlpy-iql']:8.2f}")
        print(_compare("IQL fp32", rate["iql-fp32"], rate["d3rlpy-iql"], seconds["iql-fp32"],
                       seconds["d3rlpy-iql"], 1))
        print(_compare("IQL bf16 autocast", rate["iql-bf16"], rate["d3rlpy-iql"],
                       seconds["iql-bf16"], seconds["d3rlpy-iql"], None))
    else:
        print("  d3rlpy peers skipped: set D3RLPY_PYTHON (the nox session does)")
        print(f"  MAICQL fp32 {rate['fp32']:8.2f}, bf16 {rate['bf16']:8.2f}")
        print(f"  IQL fp32 {rate['iql-fp32']:8.2f}, bf16 {rate['iql-bf16']:8.2f}")
    print("== N = 4 agents, fp32: batched vs four separate learners (agent-steps/s) ==")
    print(f"  four separate learners           {rate['separate']:8.2f}")
    print(_compare("batched", rate["batched"], rate["separate"], seconds["batched"],
                   seconds["separate"], 1.2))
    print(f"  2×64 units (the quick study's): four separate {rate['separate-64']:8.2f}")
    print(_compare("batched, 2×64 units", rate["batched-64"], rate["separate-64"],
                   seconds["batched-64"], seconds["separate-64"], None))
    print("== Arithmetic: achieved FLOP/s of a step vs this machine's matmul peak ==")
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        peak = _matmul_peak(dtype)
        for algo, key in (("MAICQL", name), ("IQL", f"iql-{name}")):
            flops = _flops_per_step(arrays, name, algo.lower())
            achieved = rate[key] * flops
            print(f"  {algo} {name}: {flops / 1e9:6.2f} GFLOP per step, {achieved / 1e9:7.1f} "
                  f"GFLOP/s achieved, peak {peak / 1e9:7.1f} GFLOP/s "
                  f"({100 * achieved / peak:4.1f}%)")
