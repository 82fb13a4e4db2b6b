"""The dataset's layout (see ``rl.dataset``): its arrays, its format and version, and the
helpers that build and join episode arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from study.world.core import REWARD_TERMS

FORMAT = "node-repair-dataset"
# Version 2: the checksum covers the metadata too (version 1: the arrays only; still read).
VERSION = 2
READABLE_VERSIONS = (1, 2)

TERM_KEYS = tuple(f"reward_term/{name}" for name in REWARD_TERMS)


class DatasetError(ValueError):
    """A dataset file that cannot be used; the message is one line naming the file."""


@dataclass
class Dataset:
    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any]

    @property
    def n_episodes(self) -> int:
        return int(self.arrays["lengths"].shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.arrays["actions"].shape[2])

    def agent_transitions(self, agent: int) -> dict[str, np.ndarray]:
        """One agent's flat transitions (s, a, r, s', terminal), padding removed: what a
        decentralised offline learner trains on."""
        a = self.arrays
        valid = np.arange(a["actions"].shape[1])[None, :] < a["lengths"][:, None]  # (E, T)
        return {
            "observations": a["observations"][:, :-1, agent][valid],
            "actions": a["actions"][:, :, agent][valid],
            "rewards": a["rewards"][:, :, agent][valid],
            "next_observations": a["observations"][:, 1:, agent][valid],
            "terminals": a["terminations"][valid],
            "timeouts": a["truncations"][valid],
        }


def empty_episodes(E: int, T: int, N: int, D: int, terms_known: bool,
                   A: int = 2) -> dict[str, np.ndarray]:
    """Zeroed arrays of the dataset layout (A numbers an action); reward terms NaN and seeds
    −1 unless known."""
    fill = 0.0 if terms_known else np.nan
    return {
        "observations": np.zeros((E, T + 1, N, D), np.float32),
        "actions": np.zeros((E, T, N, A), np.float32),
        "rewards": np.zeros((E, T, N), np.float32),
        **{key: np.full((E, T, N), fill, np.float32) for key in TERM_KEYS},
        "terminations": np.zeros((E, T), bool),
        "truncations": np.zeros((E, T), bool),
        "lengths": np.zeros(E, np.int64),
        "episode_seeds": np.full(E, -1, np.int64),
    }


def pad_and_join(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate rollouts whose time axes differ (pad with zeros, NaN for reward terms)."""
    T = max(p["actions"].shape[1] for p in parts)
    joined = {}
    for key in parts[0]:
        pieces = []
        for p in parts:
            value = p[key]
            if value.ndim >= 2 and key != "episode_seeds":
                extra = T + (1 if key == "observations" else 0) - value.shape[1]
                if extra:
                    pad = [(0, 0), (0, extra)] + [(0, 0)] * (value.ndim - 2)
                    fill = np.nan if key in TERM_KEYS else 0
                    value = np.pad(value, pad, constant_values=fill)
            pieces.append(value)
        joined[key] = np.concatenate(pieces)
    return joined
