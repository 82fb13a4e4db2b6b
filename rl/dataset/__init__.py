"""The offline dataset: expert rollouts as joint arrays, validated on load, exportable to Minari.

Layout (OG-MARL style, E episodes, T = the scenario's step limit, N AUVs, D observation size):

    observations   (E, T+1, N, D) float32   o_0 … o_T (o_{len} is the last, final observation)
    actions        (E, T, N, 2)   float32
    rewards        (E, T, N)      float32   the weighted sum of the reward terms
    reward_term/K  (E, T, N)      float32   each term of Eqs. 15-19 (NaN where unknown: replay)
    terminations   (E, T)         bool      every damaged node repaired
    truncations    (E, T)         bool      the step limit
    lengths        (E,)           int64     steps ≥ length are padding (zeros)
    episode_seeds  (E,)           int64     −1 where unknown (replay)

plus ``metadata`` (JSON): the scenario config, the mixture and its parts, the expert's checkpoint
SHA-256, reference returns of the expert and of a random policy (for the normalised score
100·(R − R_random)/(R_expert − R_random)), and a SHA-256 checksum of every array and of the
metadata itself (format version 2; version 1 files, whose checksum covers the arrays only, are
still read). Files are
NumPy ``.npz``, written to a temporary file and renamed; ``load_dataset`` checks the format,
the shapes, the dtypes and the checksum, and raises ``DatasetError`` with one line naming the
file when anything is off — nothing is silently dropped.

``export_minari`` writes one Minari dataset per agent, all or nothing: it checks the ids first
(well formed, not taken: ``check_new_minari_ids``) and removes what it wrote if writing fails.

Mixtures (``MIXTURES``: D4RL's kinds, and ``expert-deterministic``): ``MIXTURE_NOTES`` says what
each one's episodes are, ``collection`` how they are made. Every dataset's own normalised
return is in its metadata (``normalised_return``).

The units: ``schema`` (the layout, ``Dataset``, ``DatasetError``), ``rollouts`` (recording the
batched core), ``replay`` (episodes cut out of SB3 replay buffers), ``collection`` (mixtures
from a trained expert), ``files`` (checksum, save, validated load), ``minari_export``. Every
public name is importable from ``rl.dataset`` itself.
"""

from __future__ import annotations

from rl.dataset.collection import (
    EXPERT_INFO_KEYS,
    MEDIUM_TARGET,
    MIXTURE_NOTES,
    MIXTURES,
    NOISE_STD,
    EpsilonRandomPolicy,
    bisect_epsilon,
    calibrate_medium,
    collect,
    data_normalised_return,
    normalised_score,
    read_expert,
    uses_medium,
)
from rl.dataset.files import REQUIRED, checksum, load_dataset, read_metadata, save_dataset
from rl.dataset.minari_export import (
    MINARI_ID,
    check_minari_id,
    check_minari_prefix,
    check_new_minari_ids,
    export_minari,
    minari_ids,
    minari_removed_on_failure,
    minari_root,
)
from rl.dataset.replay import replay_episodes
from rl.dataset.rollouts import rollout
from rl.dataset.schema import FORMAT, READABLE_VERSIONS, TERM_KEYS, VERSION, Dataset, DatasetError

__all__ = [
    "EXPERT_INFO_KEYS", "FORMAT", "MEDIUM_TARGET", "MINARI_ID", "MIXTURES", "MIXTURE_NOTES",
    "NOISE_STD", "READABLE_VERSIONS", "REQUIRED", "TERM_KEYS", "VERSION", "Dataset",
    "DatasetError", "EpsilonRandomPolicy", "bisect_epsilon", "calibrate_medium",
    "check_minari_id", "check_minari_prefix", "check_new_minari_ids", "checksum", "collect",
    "data_normalised_return", "export_minari", "load_dataset", "minari_ids",
    "minari_removed_on_failure", "minari_root", "normalised_score", "read_expert",
    "read_metadata", "replay_episodes", "rollout", "save_dataset", "uses_medium",
]
