"""The replay mixture: complete episodes cut out of the agents' SB3 replay buffers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rl.dataset.schema import DatasetError, empty_episodes


def replay_episodes(buffer_paths: list[Path], episodes: int) -> dict[str, np.ndarray]:
    """The most recent complete episodes of the agents' SB3 replay buffers, as joint arrays.

    The buffers of all agents were filled in lockstep (one row per batched step, one column
    per world), so row r, column w is the same joint transition in every agent's buffer. An
    episode is cut at its ``done``; the first one of a wrapped buffer may have lost its start
    and the last may be unfinished: both are dropped. Reward terms are not in a replay buffer:
    they are NaN.
    """
    from rl.sb3_adapter import load_replay_buffer, rows_oldest_first

    buffers = [load_replay_buffer(path) for path in buffer_paths]
    first = buffers[0]
    order = rows_oldest_first(first)
    found: list[tuple[int, int, np.ndarray]] = []  # (end row rank, world, rows of the episode)
    for w in range(first.n_envs):
        dones = first.dones[order, w] > 0.5
        ends = np.flatnonzero(dones)
        starts = np.concatenate([[0], ends[:-1] + 1])
        for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
            if k == 0 and first.full:
                continue  # may have started before the oldest row kept
            found.append((int(e), w, order[s:e + 1]))
    found.sort(key=lambda item: item[0])
    chosen = found[-episodes:] if episodes > 0 else []
    if not chosen:
        raise DatasetError(f"{buffer_paths[0]}: the replay buffer holds no complete episode")
    T = max(len(rows_) for _, _, rows_ in chosen)
    E, N, D = len(chosen), len(buffers), first.observations.shape[-1]
    out = empty_episodes(E, T, N, D, terms_known=False, A=first.actions.shape[-1])
    for e, (_, w, rows_) in enumerate(chosen):
        L = len(rows_)
        out["lengths"][e] = L
        for j, buf in enumerate(buffers):
            out["observations"][e, :L, j] = buf.observations[rows_, w]
            out["observations"][e, L, j] = buf.next_observations[rows_[-1], w]
            out["actions"][e, :L, j] = buf.actions[rows_, w]
            out["rewards"][e, :L, j] = buf.rewards[rows_, w]
        timeout = first.timeouts[rows_[-1], w] > 0.5
        out["truncations"][e, L - 1] = timeout
        out["terminations"][e, L - 1] = not timeout
    return out
