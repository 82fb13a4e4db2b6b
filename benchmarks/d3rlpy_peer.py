"""The peer of ``nox -s bench -- offline``: d3rlpy 2.8.1's CQL with its defaults (2×256
encoders, batch 256, 10 action samples), timed on a dataset file written by
``benchmarks/offline.py``. Runs in its own virtualenv (d3rlpy pins gymnasium 1.0.0), so it
imports nothing from this project.

    python benchmarks/d3rlpy_peer.py DATASET.npz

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

    path = sys.argv[1]
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    dataset = d3rlpy.dataset.MDPDataset(
        observations=arrays["observations"], actions=arrays["actions"],
        rewards=arrays["rewards"], terminals=arrays["terminals"], timeouts=arrays["timeouts"],
        action_space=d3rlpy.ActionSpace.CONTINUOUS)
    d3rlpy.seed(0)
    cql = d3rlpy.algos.CQLConfig(batch_size=256, n_action_samples=10).create(device="cpu:0")
    cql.build_with_dataset(dataset)
    for _ in range(3):  # warm-up
        cql.update(dataset.sample_transition_batch(256))
    print("ready", flush=True)
    for line in sys.stdin:
        start = time.perf_counter()
        for _ in range(int(line)):  # what fit() does per step: sample a batch, update
            cql.update(dataset.sample_transition_batch(256))
        print(json.dumps(time.perf_counter() - start), flush=True)


if __name__ == "__main__":
    main()
