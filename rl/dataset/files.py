"""Dataset files: checksum, atomic save, validated load, metadata alone.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from rl.dataset.schema import FORMAT, READABLE_VERSIONS, TERM_KEYS, VERSION, Dataset, DatasetError
from study.world.core import SPACE_BOUNDS, spaces_mismatch
from study.world.io import atomic_file


def checksum(arrays: dict[str, np.ndarray], metadata: dict[str, Any] | None = None) -> str:
    """SHA-256 of every array (name, dtype, shape, bytes) and, from version 2 on, of the
    metadata (canonical JSON, without its own checksum entry)."""
    digest = hashlib.sha256()
    for key in sorted(arrays):
        value = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}|{value.dtype.str}|{value.shape}|".encode())
        digest.update(value.tobytes())
    if metadata is not None:
        described = {k: v for k, v in metadata.items() if k != "checksum"}
        digest.update(b"metadata|" + json.dumps(described, sort_keys=True,
                                                 separators=(",", ":")).encode())
    return digest.hexdigest()


def save_dataset(dataset: Dataset, path: Path) -> Path:
    """Write the dataset atomically (temporary file, then rename)."""
    path = Path(path)
    metadata = {**dataset.metadata, "version": VERSION}
    metadata["checksum"] = checksum(dataset.arrays, metadata)
    with atomic_file(path, "wb") as handle:
        np.savez(handle, metadata=np.array(json.dumps(metadata)), **dataset.arrays)
    dataset.metadata = metadata
    return path


REQUIRED = {
    "observations": (np.float32, 4), "actions": (np.float32, 4), "rewards": (np.float32, 3),
    **{key: (np.float32, 3) for key in TERM_KEYS},
    "terminations": (np.bool_, 2), "truncations": (np.bool_, 2), "lengths": (np.int64, 1),
    "episode_seeds": (np.int64, 1),
}


def _parse_metadata(path: Path, entry: np.ndarray | None) -> dict[str, Any]:
    if entry is None:
        raise DatasetError(f"{path}: no metadata entry: not a {FORMAT} file")
    try:
        metadata = json.loads(str(entry))
    except json.JSONDecodeError:
        raise DatasetError(f"{path}: the metadata entry is not valid JSON") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT or metadata.get(
            "version") not in READABLE_VERSIONS:
        found = metadata if isinstance(metadata, dict) else {}
        raise DatasetError(f"{path}: format {found.get('format')!r} version "
                           f"{found.get('version')!r}, expected {FORMAT!r} "
                           f"{' or '.join(map(str, READABLE_VERSIONS))}")
    return metadata


def read_metadata(path: Path) -> dict[str, Any]:
    """A dataset file's metadata alone (its arrays are neither read nor checked)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with path.open("rb") as handle, np.load(handle, allow_pickle=False) as data:
            entry = data["metadata"] if "metadata" in data.files else None
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as err:
        raise DatasetError(f"{path}: not a readable dataset (truncated or corrupted?): "
                           f"{type(err).__name__}") from None
    return _parse_metadata(path, entry)


def _check_contents(path: Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    """What the shapes and dtypes alone do not say: at least one episode, the sizes of the
    world the metadata names, finite numbers within the agents' spaces. Checked before the
    checksum, so a file edited on purpose (its checksum recomputed) is refused all the same:
    a NaN or an action of 10⁶ would otherwise train to a NaN score, and a wrong size fail
    only at the first evaluation."""
    E, _, N, A = arrays["actions"].shape
    D = arrays["observations"].shape[3]
    if E == 0:
        raise DatasetError(f"{path}: holds no episodes")
    agents = metadata.get("n_agents", N)
    if agents != N:
        raise DatasetError(f"{path}: arrays of {N} agents, the metadata says {agents}")
    mismatch = spaces_mismatch(N, D, A)
    if mismatch:
        raise DatasetError(f"{path}: {mismatch}")
    low, high = SPACE_BOUNDS
    for key in ("observations", "actions", "rewards", *TERM_KEYS):
        value = arrays[key]
        # A reward term is NaN where it is unknown (the replay mixture); never infinite.
        bad = np.isinf(value) if key in TERM_KEYS else ~np.isfinite(value)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise DatasetError(f"{path}: array '{key}' holds {value[where]} at {where}: every "
                               "value must be finite")
    for key in ("observations", "actions"):
        outside = (arrays[key] < low) | (arrays[key] > high)
        if outside.any():
            where = tuple(int(i) for i in np.argwhere(outside)[0])
            raise DatasetError(f"{path}: array '{key}' holds {arrays[key][where]} at {where}, "
                               f"outside its space [{low:g}, {high:g}]")


def load_dataset(path: Path) -> Dataset:
    """Read and validate a dataset; ``DatasetError`` (one line, naming the file) if unusable."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        # Our own handle: np.load leaks its file when the archive is broken.
        with path.open("rb") as handle, np.load(handle, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as err:
        raise DatasetError(f"{path}: not a readable dataset (truncated or corrupted?): "
                           f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
                           ) from None
    metadata = _parse_metadata(path, arrays.pop("metadata", None))
    for key, (dtype, ndim) in REQUIRED.items():
        if key not in arrays:
            raise DatasetError(f"{path}: missing array '{key}'")
        if arrays[key].dtype != dtype or arrays[key].ndim != ndim:
            raise DatasetError(f"{path}: array '{key}' is {arrays[key].dtype}[{arrays[key].ndim}-D]"
                               f", expected {np.dtype(dtype)}[{ndim}-D]")
    unexpected = set(arrays) - set(REQUIRED)
    if unexpected:
        raise DatasetError(f"{path}: unexpected arrays {sorted(unexpected)}")
    E, T, N, _ = arrays["actions"].shape
    expected_shapes = {"observations": (E, T + 1, N), "rewards": (E, T, N),
                       "terminations": (E, T), "truncations": (E, T), "lengths": (E,),
                       "episode_seeds": (E,), **{key: (E, T, N) for key in TERM_KEYS}}
    for key, prefix in expected_shapes.items():
        if arrays[key].shape[: len(prefix)] != prefix:
            raise DatasetError(f"{path}: array '{key}' has shape {arrays[key].shape}, expected "
                               f"{prefix} first")
    if np.any(arrays["lengths"] < 1) or np.any(arrays["lengths"] > T):
        raise DatasetError(f"{path}: episode lengths outside 1..{T}")
    _check_contents(path, arrays, metadata)
    covered = metadata if metadata["version"] >= 2 else None  # version 1: arrays only
    if metadata.get("checksum") != checksum(arrays, covered):
        raise DatasetError(f"{path}: checksum mismatch: the file was modified or corrupted")
    return Dataset(arrays, metadata)
