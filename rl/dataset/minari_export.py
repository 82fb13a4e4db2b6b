"""Minari export: one dataset per agent, all or nothing, with the id checks it needs first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shutil
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from rl.dataset.schema import Dataset, DatasetError

# What Minari accepts as a dataset id, (namespace/)name-v<version> (minari.dataset's pattern,
# with the version required): letters, digits, '_' and '-', namespaces separated by '/'.
MINARI_ID = re.compile(r"(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+")


def minari_root() -> Path:
    """Where Minari keeps local datasets (``MINARI_DATASETS_PATH``, else ~/.minari/datasets);
    unlike ``minari.storage.get_dataset_path`` this creates nothing."""
    configured = os.environ.get("MINARI_DATASETS_PATH")
    return Path(configured) if configured else Path.home() / ".minari" / "datasets"


def minari_ids(prefix: str, n_agents: int) -> list[str]:
    """The ids ``export_minari`` writes: ``{prefix}-agent{j}-v0``."""
    return [f"{prefix}-agent{j}-v0" for j in range(n_agents)]


def check_minari_prefix(prefix: str, option: str = "--minari-id") -> str:
    """``prefix`` if ``minari_ids`` makes well-formed ids of it; else ``DatasetError``."""
    if re.search(r"-v\d+$", prefix):
        raise DatasetError(f"{option} '{prefix}': give a prefix without a version (the "
                           f"datasets are PREFIX-agent{{j}}-v0, here '{prefix}-agent0-v0', ...)")
    if not MINARI_ID.fullmatch(f"{prefix}-v0"):
        raise DatasetError(f"{option} '{prefix}': not a Minari id prefix (namespace/name: "
                           "letters, digits, '_' and '-')")
    return prefix


def check_minari_id(dataset_id: str, option: str) -> str:
    """``dataset_id`` if it is a well-formed Minari id; else ``DatasetError`` (one line)."""
    if not MINARI_ID.fullmatch(dataset_id):
        raise DatasetError(f"{option} '{dataset_id}': not a Minari dataset id (namespace/"
                           "name-v0: letters, digits, '_' and '-', then a version)")
    return dataset_id


def check_new_minari_ids(ids: Sequence[str], option: str = "--minari-id") -> None:
    """Every id well formed and not yet a local dataset, and the datasets folder writable;
    else ``DatasetError`` (one line). Minari itself would fail only after creating folders."""
    from study.world.io import check_output_folder

    root = minari_root()
    for dataset_id in ids:
        check_minari_id(dataset_id, option)
        if (root / dataset_id).exists():
            raise DatasetError(f"{option}: a Minari dataset '{dataset_id}' exists already under "
                               f"{root}; choose another id (Minari never overwrites one)")
    try:
        check_output_folder(root, "MINARI_DATASETS_PATH")
    except ValueError as err:
        raise DatasetError(str(err)) from None


@contextlib.contextmanager
def minari_removed_on_failure(ids: Sequence[str]) -> Iterator[None]:
    """If the block fails, remove every folder it created for the Minari datasets ``ids``
    (the datasets, and namespaces or the datasets folder that did not exist before)."""
    created = []
    for dataset_id in ids:
        path = minari_root() / dataset_id
        if path.exists():
            continue  # not this block's to remove
        while not path.parent.exists():
            path = path.parent
        created.append(path)  # the topmost folder that does not exist yet
    try:
        yield
    except BaseException:
        for path in created:
            shutil.rmtree(path, ignore_errors=True)
        raise


def export_minari(dataset: Dataset, prefix: str) -> list[str]:
    """One Minari dataset per agent, ``{prefix}-agent{j}-v0`` (``data_format="arrow"``), under
    ``MINARI_DATASETS_PATH``. Its evaluation environment is the single-agent view
    ``NodeRepair-v1`` of the same scenario with that agent learning. All or nothing: the ids
    are checked first (``check_new_minari_ids``), and if writing fails, what was written is
    removed."""
    ids = minari_ids(prefix, dataset.n_agents)
    check_new_minari_ids(ids)
    with minari_removed_on_failure(ids):
        _write_minari(dataset, ids)
    return ids


def _write_minari(dataset: Dataset, ids: list[str]) -> None:
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    import study.world.gym_env  # noqa: F401  (registers NodeRepair-v1)

    a = dataset.arrays
    D = a["observations"].shape[-1]
    obs_space = gym.spaces.Box(-1.0, 1.0, (D,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (a["actions"].shape[-1],), np.float32)
    for j, dataset_id in enumerate(ids):
        episodes = []
        for e in range(dataset.n_episodes):
            L = int(a["lengths"][e])
            seed = int(a["episode_seeds"][e])
            episodes.append(EpisodeBuffer(
                id=e, seed=seed if seed >= 0 else None,
                observations=a["observations"][e, :L + 1, j].copy(),
                actions=a["actions"][e, :L, j].copy(),
                rewards=a["rewards"][e, :L, j].astype(np.float64).tolist(),
                terminations=a["terminations"][e, :L].tolist(),
                truncations=a["truncations"][e, :L].tolist(),
                infos={},
            ))
        eval_env = dataclasses.replace(gym.spec("NodeRepair-v1"), kwargs={
            "scenario": dataset.metadata["scenario_name"], "agent": j,
            **dataset.metadata["scenario_overrides"]})
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="`author_email` is set to None")
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id, buffer=episodes, env=eval_env, eval_env=eval_env,
                algorithm_name=f"MAISAC ({dataset.metadata['mixture']} mixture), agent {j}",
                author="auv-node-repair", code_permalink=_code_version(),
                observation_space=obs_space, action_space=act_space,
                description=f"Agent {j} of a {dataset.n_agents}-AUV node-repair dataset "
                            "(rl.dataset), collected in the multi-agent world; the other "
                            "AUVs' data is in the sibling datasets. The environment is the "
                            "single-agent view NodeRepair-v1 (the other AUVs scripted).",
                data_format="arrow",
            )


def _code_version() -> str:
    from importlib import metadata

    try:
        return f"auv-node-repair {metadata.version('auv-node-repair')}"
    except metadata.PackageNotFoundError:
        return "auv-node-repair (not installed)"
