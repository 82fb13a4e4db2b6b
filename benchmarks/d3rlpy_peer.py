"""The peer of ``nox -s bench -- offline``: d3rlpy 2.8.1's CQL or IQL with its defaults,
timed on a dataset file written by ``benchmarks/offline.py``. CQL: 2×256 encoders, batch 256,
10 action samples. IQL: ``IQLConfig(batch_size=256)`` and nothing else (2×256 encoders, twin
critics, expectile 0.7, β = 3, max weight 100). No action scaler: the bench's actions are
already in [−1, 1], which is what d3rlpy's recommended ``MinMaxActionScaler`` would map them
to. Runs in its own virtualenv (d3rlpy pins gymnasium 1.0.0), so it imports nothing from this
project.

    python benchmarks/d3rlpy_peer.py {cql,iql} DATASET.npz

It builds the learner, warms it up and prints ``ready``; then, for every line ``K`` it reads,
it runs K gradient steps and prints the seconds they took. The benchmark interleaves these
bursts with its own, so that the machine's slow spells hit every contestant alike.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def main() -> None:
    import d3rlpy

    algo, path = sys.argv[1], sys.argv[2]
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    dataset = d3rlpy.dataset.MDPDataset(
        observations=arrays["observations"], actions=arrays["actions"],
        rewards=arrays["rewards"], terminals=arrays["terminals"], timeouts=arrays["timeouts"],
        action_space=d3rlpy.ActionSpace.CONTINUOUS)
    d3rlpy.seed(0)
    if algo == "cql":
        config = d3rlpy.algos.CQLConfig(batch_size=256, n_action_samples=10)
    elif algo == "iql":
        config = d3rlpy.algos.IQLConfig(batch_size=256)
    else:
        raise SystemExit(f"unknown algorithm '{algo}' (cql or iql)")
    learner = config.create(device="cpu:0")
    learner.build_with_dataset(dataset)
    for _ in range(3):  # warm-up
        learner.update(dataset.sample_transition_batch(256))
    print("ready", flush=True)
    for line in sys.stdin:
        start = time.perf_counter()
        for _ in range(int(line)):  # what fit() does per step: sample a batch, update
            learner.update(dataset.sample_transition_batch(256))
        print(json.dumps(time.perf_counter() - start), flush=True)


if __name__ == "__main__":
    main()
