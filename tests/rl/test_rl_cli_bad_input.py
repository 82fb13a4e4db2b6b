"""Every bad input of ``python -m rl`` gives one line ``error: ...`` on stderr, exit status 2, no
traceback, and writes nothing — nor changes anything in a run it was asked to resume: one row
per case (docs/usage.md's promise, kept from regressing)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rl.__main__ import main

ROOT = Path(__file__).resolve().parents[2]
WORLD = ["--scenario", "calm", "--set", "max_steps=40", "--set", "n_nodes=8"]


@dataclass(frozen=True)
class Runs:
    """Finished tiny runs of every kind, made once for the module (never modified)."""

    root: Path
    expert: Path
    dataset: Path
    offline: Path
    gail: Path
    minari: Path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Iterator[Runs]:
    from rl.config import ExpertConfig, SACConfig
    from rl.dataset import collect, export_minari, save_dataset
    from rl.gail import GAILConfig, GAILTrainer
    from rl.maisac import MAISACTrainer
    from rl.offline import OfflineConfig, build

    root = tmp_path_factory.mktemp("runs")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root / "minari")

    def tiny(steps: int) -> ExpertConfig:
        return ExpertConfig(scenario="calm", overrides={"max_steps": 40, "n_nodes": 8},
                            steps=steps, seed=2, n_worlds=4, checkpoint_every=160,
                            eval_episodes=1, sac=SACConfig(learning_starts=80, batch_size=32,
                                                           buffer_size=2000, hidden=(32, 32)))

    MAISACTrainer(tiny(320), root / "expert").train(progress=False)
    dataset = collect(root / "expert", episodes=4, mixture="expert")
    save_dataset(dataset, root / "data.npz")
    export_minari(dataset, "node-repair/taken")  # ids that exist already
    build(OfflineConfig(algo="bc", steps=4, batch_size=8, hidden=(8,), eval_episodes=1,
                        checkpoint_every=2), root / "offline",
          dataset=str(root / "data.npz")).train(progress=False)
    GAILTrainer(tiny(160), root / "gail", GAILConfig(dataset=str(root / "data.npz"),
                                                     hidden=(8,), batch_size=16,
                                                     update_every=2)).train(progress=False)
    yield Runs(root, root / "expert", root / "data.npz", root / "offline", root / "gail",
               root / "minari")
    if previous is None:
        os.environ.pop("MINARI_DATASETS_PATH")
    else:
        os.environ["MINARI_DATASETS_PATH"] = previous


# ------------------------------------------------------------------------------ damage

Damage = Callable[[Path, dict[str, str]], None]  # (the case's folder, the input names)


def _resolve(tmp: Path, relative: str) -> Path:
    """``relative`` under ``tmp``; ``LATEST`` stands for a run's latest checkpoint folder."""
    if "/LATEST/" in relative:
        run, rest = relative.split("/LATEST/")
        name = (tmp / run / "checkpoints" / "latest").read_text().strip()
        return tmp / run / "checkpoints" / name / rest
    return tmp / relative


def truncate(relative: str) -> Damage:
    def damage(tmp: Path, names: dict[str, str]) -> None:
        path = _resolve(tmp, relative)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return damage


def write(relative: str, content: str | bytes) -> Damage:
    def damage(tmp: Path, names: dict[str, str]) -> None:
        data = content.encode() if isinstance(content, str) else content
        _resolve(tmp, relative).write_bytes(data)
    return damage


def edit_json(relative: str, **changes: object) -> Damage:
    """Set (or, with ``DELETE``, remove) top-level keys; '{DATA}' in the new values stands
    for the module's dataset."""
    def damage(tmp: Path, names: dict[str, str]) -> None:
        path = _resolve(tmp, relative)
        data = json.loads(path.read_text())
        for key, value in changes.items():
            if value is DELETE:
                data.pop(key)
            else:
                data[key] = json.loads(json.dumps(value).replace("{DATA}", names["DATA"]))
        path.write_text(json.dumps(data))
    return damage


def delete(relative: str) -> Damage:
    def damage(tmp: Path, names: dict[str, str]) -> None:
        _resolve(tmp, relative).unlink()
    return damage


DELETE = object()


def tampered_dataset(change: Callable[[dict], dict]) -> Damage:
    """A copy of the module's dataset whose arrays ``change`` rewrites, saved with a fresh
    checksum (so only the contents can give it away); ``{DATA}`` then names the copy."""
    def damage(tmp: Path, names: dict[str, str]) -> None:
        from rl.dataset import Dataset, load_dataset, save_dataset

        dataset = load_dataset(Path(names["DATA"]))
        arrays = change({k: v.copy() for k, v in dataset.arrays.items()})
        path = save_dataset(Dataset(arrays, dataset.metadata), tmp / "tampered.npz")
        names["DATA"] = str(path)
    return damage


def _set(key: str, index: tuple, value: float) -> Callable[[dict], dict]:
    def change(arrays: dict) -> dict:
        arrays[key][index] = value
        return arrays
    return change


def _actions_of_size(size: int) -> Callable[[dict], dict]:
    def change(arrays: dict) -> dict:
        arrays["actions"] = arrays["actions"][..., :1].repeat(size, axis=-1)
        return arrays
    return change


def _no_episodes(arrays: dict) -> dict:
    return {k: v[:0] for k, v in arrays.items()}


def _inputs(tmp: Path, runs: Runs, argv: list[str]) -> dict[str, str]:
    """The files a case refers to, made before the run (and so not counted as its output):
    copies of the runs it names, so that a case may damage them."""
    (tmp / "a-file").write_text("not a dataset\n")
    (tmp / "a-folder").mkdir()
    (tmp / "other").mkdir()
    (tmp / "other" / "notes.txt").write_text("someone else's\n")
    names = {"TMP": str(tmp), "FILE": str(tmp / "a-file"), "FOLDER": str(tmp / "a-folder"),
             "OTHER": str(tmp / "other"), "DATA": str(runs.dataset)}
    for key, source in (("EXPERT", runs.expert), ("OFFLINE", runs.offline),
                        ("GAIL", runs.gail)):
        if any("{" + key + "}" in a for a in argv):
            shutil.copytree(source, tmp / key.lower())
            names[key] = str(tmp / key.lower())
    return names


def _state(folder: Path) -> dict[str, tuple[int, int, str] | None]:
    """Every path under ``folder``: a file's size, modification time and content hash, None
    for a folder (whose time changes when the writability check's probe file comes and goes)."""
    state: dict[str, tuple[int, int, str] | None] = {}
    for path in sorted(folder.rglob("*")):
        key = path.relative_to(folder).as_posix()
        if path.is_dir():
            state[key] = None
        else:
            info = path.stat()
            state[key] = (info.st_size, info.st_mtime_ns,
                          hashlib.sha256(path.read_bytes()).hexdigest())
    return state


# ------------------------------------------------------------------------------ the cases

TINY_SAC = ["--steps", "40", "--n-worlds", "4", "--eval-episodes", "1", "--learning-starts", "8",
            "--batch-size", "8", "--buffer-size", "2000", "--hidden", "8", "--quiet"]
EXPERT = ["train-expert", *WORLD, *TINY_SAC]
COLLECT = ["collect", "--episodes", "2"]
OFFLINE = ["train-offline", "--steps", "5", "--batch-size", "8", "--hidden", "8",
           "--eval-episodes", "1", "--quiet"]
ON_DATA = [*OFFLINE, "--dataset", "{DATA}"]
GYM = ["gym-expert", "--steps", "10", "--episodes", "1"]
GAIL = ["train-gail", "--dataset", "{DATA}", *WORLD, *TINY_SAC]
HIDDEN = "--hidden must be comma-separated integers from 1 to 4096"
CORRUPT = "truncated or corrupted"
EXPERT_RUN_CONFIG = "expert/config.json"
STEPS = "--steps must be an integer >= 1, got "

CASES: list[tuple[list[str], str] | tuple[list[str], str, Damage]] = [
    # --- top level
    ([], "the following arguments are required: command"),
    (["train-everything"], "invalid choice: 'train-everything'"),
    # --- train-expert: where it writes
    ([*EXPERT, "--out", "{FILE}"], "is a file, not a folder"),
    ([*EXPERT, "--out", "{FILE}/below"], "is a file, not a folder"),
    ([*EXPERT, "--out", ""], "--out must name a folder"),
    ([*EXPERT, "--out", "{OFFLINE}"], "holds a train-offline run, not a train-expert run"),
    ([*EXPERT, "--out", "{GAIL}"], "holds a train-gail run, not a train-expert run"),
    ([*EXPERT, "--out", "{OTHER}"], "holds files of something else"),
    ([*EXPERT, "--out", "{EXPERT}"], "holds a run already; pass --resume"),
    # --- train-expert: its settings
    ([*EXPERT, "--hidden", "-5", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--hidden", "0", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--hidden", "0,0", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--hidden", "a,b", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--hidden=", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--hidden", "100000", "--out", "{TMP}/o"], HIDDEN),
    ([*EXPERT, "--seed=-1", "--out", "{TMP}/o"], "--seed must be an integer from 0 to 4294967"),
    ([*EXPERT, "--seed", "2147483647", "--out", "{TMP}/o"], "--seed must be an integer from 0"),
    ([*EXPERT, "--seed", "1" + "0" * 400, "--out", "{TMP}/o"], "--seed must be an integer"),
    ([*EXPERT, "--seed", "x", "--out", "{TMP}/o"], "--seed must be an integer"),
    ([*EXPERT, "--steps", "0", "--out", "{TMP}/o"], STEPS + "'0'"),
    ([*EXPERT, "--steps=-5", "--out", "{TMP}/o"], STEPS + "'-5'"),
    ([*EXPERT, "--steps", "many", "--out", "{TMP}/o"], STEPS + "'many'"),
    ([*EXPERT, "--n-worlds", "0", "--out", "{TMP}/o"],
     "--n-worlds must be an integer from 1 to 4096, got '0'"),
    ([*EXPERT, "--n-worlds", "5000", "--out", "{TMP}/o"], "--n-worlds must be an "
     "integer from 1 to 4096, got '5000'"),
    ([*EXPERT, "--worlds", "4", "--out", "{TMP}/o"], "unrecognized arguments: --worlds 4"),
    ([*EXPERT, "--batch-size", "0", "--out", "{TMP}/o"],
     "--batch-size must be an integer from 1 to 65536, got '0'"),
    ([*EXPERT, "--learning-rate", "nan", "--out", "{TMP}/o"],
     "--learning-rate must be a number in (0, 1], got 'nan'"),
    ([*EXPERT, "--gamma", "2", "--out", "{TMP}/o"], "--gamma must be a number in (0, 1], got '2'"),
    ([*EXPERT, "--reward-scale", "0", "--out", "{TMP}/o"],
     "--reward-scale must be a number in (0, 1000000], got '0'"),
    ([*EXPERT, "--approach-shaping", "inf", "--out", "{TMP}/o"],
     "--approach-shaping must be a number in [0, 1000], got 'inf'"),
    ([*EXPERT, "--checkpoint-every", "0", "--out", "{TMP}/o"],
     "--checkpoint-every must be an integer >= 1, got '0'"),
    ([*EXPERT, "--warmup", "teleport", "--out", "{TMP}/o"],
     "--warmup must be one of random, greedy, got 'teleport'"),
    ([*EXPERT, "--set", "n_auvs=99", "--out", "{TMP}/o"], "n_auvs = 99"),
    ([*EXPERT, "--set", "n_auvs=17", "--out", "{TMP}/o"], "n_auvs = 17"),
    # --- --device, on every training command: malformed, or a GPU torch does not see
    ([*EXPERT, "--device", "gpu", "--out", "{TMP}/o"],
     "--device must be auto, cpu, cuda or cuda:K (K a GPU index), got 'gpu'"),
    ([*EXPERT, "--device", "cuda:99", "--out", "{TMP}/o"], "--device cuda:99: torch sees"),
    (["train-expert", "--resume", "--device", "cuda:99", "--out", "{EXPERT}"],
     "--device cuda:99: torch sees"),
    ([*GAIL, "--device", "cuda:99", "--out", "{TMP}/o"], "--device cuda:99: torch sees"),
    ([*ON_DATA, "--device", "cuda:", "--out", "{TMP}/o"], "--device must be auto, cpu, cuda"),
    ([*ON_DATA, "--device", "cuda:99", "--out", "{TMP}/o"], "--device cuda:99: torch sees"),
    (["train-offline", "--resume", "--device", "cuda:99", "--out", "{OFFLINE}"],
     "--device cuda:99: torch sees"),
    ([*GYM, "--minari-id", "test/new-v0", "--device", "tpu", "--out", "{TMP}/o"],
     "--device must be auto, cpu, cuda"),
    ([*EXPERT, "--set", "bogus=1", "--out", "{TMP}/o"], "unknown key 'bogus'"),
    ([*EXPERT, "--set", "max_steps", "--out", "{TMP}/o"], "must look like key=value"),
    (["train-expert", "--scenario", "atlantis", "--out", "{TMP}/o"], "unknown scenario"),
    # --- train-expert --resume: the run's files
    (["train-expert", "--resume", "--out", "{TMP}/none"], "no run to resume"),
    (["train-expert", "--resume", "--out", "{GAIL}"], "holds a train-gail run"),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "not valid JSON",
     write(EXPERT_RUN_CONFIG, '{"steps": 3')),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "holds a JSON list",
     write(EXPERT_RUN_CONFIG, "[1, 2]")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "not UTF-8",
     write(EXPERT_RUN_CONFIG, b'{"steps": "\xff"}')),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "unknown key 'bogus'",
     edit_json(EXPERT_RUN_CONFIG, bogus=1)),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "steps = -1",
     edit_json(EXPERT_RUN_CONFIG, steps=-1)),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "sac.hidden.0 = 0",
     edit_json(EXPERT_RUN_CONFIG, sac={"hidden": [0, 0]})),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "seed = -3",
     edit_json(EXPERT_RUN_CONFIG, seed=-3)),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "unknown scenario",
     edit_json(EXPERT_RUN_CONFIG, scenario="atlantis")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], CORRUPT,
     truncate("expert/LATEST/agent0.zip")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], CORRUPT,
     truncate("expert/LATEST/agent1_buffer.pkl")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], CORRUPT,
     truncate("expert/LATEST/worlds.npz")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], CORRUPT,
     truncate("expert/LATEST/torch_rng.pt")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "trainer.json: not valid JSON",
     truncate("expert/LATEST/trainer.json")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "trainer.json: no 'curve'",
     edit_json("expert/LATEST/trainer.json", curve=DELETE)),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "agent1.zip: missing",
     delete("expert/LATEST/agent1.zip")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "which is not a checkpoint folder",
     write("expert/checkpoints/latest", "step_0000009999")),
    (["train-expert", "--resume", "--out", "{EXPERT}"], "observations of shape (4, 2",
     edit_json(EXPERT_RUN_CONFIG, n_worlds=8)),
    (["train-expert", "--resume", "--steps", "0", "--out", "{EXPERT}"], STEPS + "'0'"),
    # --- collect
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{FILE}"], "exists and is not a dataset"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{FOLDER}"], "is a folder"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{FILE}/below.npz"], "is a file, not a folder"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", ""], "is a folder"),
    (["collect", "--episodes", "0", "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"],
     "--episodes must be an integer from 1 to 100000, got '0'"),
    (["collect", "--episodes", "1000000000", "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"],
     "--episodes must be an integer from 1 to 100000"),
    ([*COLLECT, "--mixture", "golden", "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"],
     "--mixture 'golden' is not one of"),
    ([*COLLECT, "--seed=-1", "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"],
     "--seed must be an integer from 0 to 2147483647"),
    ([*COLLECT, "--expert", "{OTHER}", "--out", "{TMP}/d.npz"], "no trained expert here"),
    ([*COLLECT, "--expert", "{OFFLINE}", "--out", "{TMP}/d.npz"], "no trained expert here"),
    ([*COLLECT, "--expert", "{TMP}/nowhere", "--out", "{TMP}/d.npz"], "no trained expert here"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"], "expert.json: not valid JSON",
     truncate("expert/expert/expert.json")),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"], "not a MAISAC expert's",
     write("expert/expert/expert.json", "{}")),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"], "cannot load the SAC models",
     truncate("expert/expert/agent0.zip")),
    ([*COLLECT, "--mixture", "replay", "--expert", "{EXPERT}", "--out", "{TMP}/d.npz"],
     "no checkpoint with the replay buffers", delete("expert/checkpoints/latest")),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz", "--minari-id", "bad id"],
     "not a Minari id prefix"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz", "--minari-id", "../escape"],
     "not a Minari id prefix"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz", "--minari-id", "ns/data-v0"],
     "give a prefix without a version"),
    ([*COLLECT, "--expert", "{EXPERT}", "--out", "{TMP}/d.npz", "--minari-id",
      "node-repair/taken"], "a Minari dataset 'node-repair/taken-agent0-v0' exists already"),
    # --- train-offline: where it writes
    ([*ON_DATA, "--out", "{FILE}"], "is a file, not a folder"),
    ([*ON_DATA, "--out", "{FILE}/below"], "is a file, not a folder"),
    ([*ON_DATA, "--out", "{EXPERT}"], "holds a train-expert run, not a train-offline run"),
    ([*ON_DATA, "--out", "{EXPERT}/expert"], "holds files of something else"),
    ([*ON_DATA, "--out", "{OTHER}"], "holds files of something else"),
    ([*ON_DATA, "--out", "{OFFLINE}"], "holds a run already; pass --resume"),
    # --- train-offline: its settings
    ([*ON_DATA, "--hidden", "0", "--out", "{TMP}/o"], HIDDEN),
    ([*ON_DATA, "--hidden", "16,-1", "--out", "{TMP}/o"], HIDDEN),
    ([*ON_DATA, "--steps", "0", "--out", "{TMP}/o"], "--steps must be an integer >= 1, got '0'"),
    ([*ON_DATA, "--steps=-3", "--out", "{TMP}/o"], "--steps must be an integer >= 1"),
    ([*ON_DATA, "--seed=-1", "--out", "{TMP}/o"], "--seed must be an integer from 0 to"),
    ([*ON_DATA, "--seed", "2147483648", "--out", "{TMP}/o"], "--seed must be an integer from 0"),
    ([*ON_DATA, "--batch-size", "0", "--out", "{TMP}/o"], "--batch-size must be an integer"),
    ([*ON_DATA, "--eval-episodes", "0", "--out", "{TMP}/o"], "--eval-episodes must be"),
    ([*ON_DATA, "--eval-every=-1", "--out", "{TMP}/o"], "--eval-every must be an integer >= 0"),
    ([*ON_DATA, "--checkpoint-every", "0", "--out", "{TMP}/o"], "--checkpoint-every must be"),
    ([*ON_DATA, "--n-action-samples", "0", "--out", "{TMP}/o"], "--n-action-samples must be"),
    ([*ON_DATA, "--cql-weight", "inf", "--out", "{TMP}/o"],
     "--cql-weight must be a finite number >= 0"),
    ([*ON_DATA, "--cql-weight", "nan", "--out", "{TMP}/o"], "--cql-weight must be a finite"),
    ([*ON_DATA, "--algo", "iql", "--reward-scale", "0", "--out", "{TMP}/o"],
     "--reward-scale must be a finite number > 0"),
    ([*ON_DATA, "--reward-scale", "none", "--out", "{TMP}/o"],
     "--reward-scale must be a finite number > 0"),
    ([*ON_DATA, "--reward-scale", "0", "--out", "{TMP}/o"], "--reward-scale must be a finite "
     "number > 0"),
    ([*ON_DATA, "--actor-lr=-1", "--out", "{TMP}/o"], "--actor-lr must be a finite number > 0"),
    ([*ON_DATA, "--cql-target-gap=-inf", "--out", "{TMP}/o"], "--cql-target-gap must be"),
    ([*ON_DATA, "--algo", "iql", "--expectile", "1", "--out", "{TMP}/o"],
     "--expectile must be a number in (0, 1)"),
    ([*ON_DATA, "--precision", "bogus", "--out", "{TMP}/o"],
     "--precision must be one of fp32, bf16, got 'bogus'"),
    ([*ON_DATA, "--algo", "sac", "--out", "{TMP}/o"], "--algo must be one of maicql, bc, iql"),
    ([*ON_DATA, "--algo", "bc", "--cql-weight", "1", "--out", "{TMP}/o"],
     "--cql-weight is a setting of MAICQL, not of --algo bc"),
    ([*ON_DATA, "--expectile", "0.5", "--out", "{TMP}/o"], "--expectile is a setting of IQL"),
    ([*ON_DATA, "--algo", "bc", "--precision", "bf16", "--out", "{TMP}/o"],
     "--precision is a setting of MAICQL and IQL"),
    # --- train-offline: its data
    ([*OFFLINE, "--out", "{TMP}/o"], "give exactly one of --dataset FILE and --minari-dataset"),
    ([*ON_DATA, "--minari-dataset", "test/x-v0", "--out", "{TMP}/o"], "give exactly one of"),
    ([*ON_DATA, "--eval-env", "Pendulum-v1", "--out", "{TMP}/o"], "--eval-env is for "
     "--minari-dataset"),
    ([*OFFLINE, "--minari-dataset", "x/y-v0", "--scenario", "calm", "--out", "{TMP}/o"],
     "--scenario is for --dataset"),
    ([*OFFLINE, "--dataset", "{FILE}", "--out", "{TMP}/o"], "not a readable dataset"),
    ([*OFFLINE, "--dataset", "{FOLDER}", "--out", "{TMP}/o"], "not a readable dataset"),
    ([*OFFLINE, "--dataset", "{TMP}/missing.npz", "--out", "{TMP}/o"], "no such dataset file"),
    ([*ON_DATA, "--scenario", "atlantis", "--out", "{TMP}/o"], "unknown scenario"),
    # --- datasets whose contents are wrong, though their checksum fits (issue 25)
    ([*ON_DATA, "--out", "{TMP}/o"], "'observations' holds nan at (0, 3, 1, 2)",
     tampered_dataset(_set("observations", (0, 3, 1, 2), np.nan))),
    ([*ON_DATA, "--out", "{TMP}/o"], "'actions' holds nan",
     tampered_dataset(_set("actions", (1, 0, 0, 0), np.nan))),
    ([*ON_DATA, "--out", "{TMP}/o"], "'rewards' holds inf",
     tampered_dataset(_set("rewards", (0, 0, 0), np.inf))),
    ([*ON_DATA, "--out", "{TMP}/o"], "'reward_term/energy' holds -inf",
     tampered_dataset(_set("reward_term/energy", (0, 0, 0), -np.inf))),
    ([*ON_DATA, "--out", "{TMP}/o"], "'actions' holds 1000000.0 at (0, 2, 0, 1), outside its "
     "space [-1, 1]", tampered_dataset(_set("actions", (0, 2, 0, 1), 1e6))),
    ([*ON_DATA, "--out", "{TMP}/o"], "'observations' holds -1.5",
     tampered_dataset(_set("observations", (0, 0, 0, 0), -1.5))),
    ([*ON_DATA, "--out", "{TMP}/o"], "actions of size 3, the node-repair world's are of size 2",
     tampered_dataset(_actions_of_size(3))),
    ([*ON_DATA, "--out", "{TMP}/o"], "holds no episodes", tampered_dataset(_no_episodes)),
    ([*GAIL, "--out", "{TMP}/o"], "'observations' holds nan",
     tampered_dataset(_set("observations", (0, 3, 1, 2), np.nan))),
    ([*OFFLINE, "--minari-dataset", "nosuch/thing-v0", "--out", "{TMP}/o"],
     "Minari dataset 'nosuch/thing-v0': cannot load"),
    ([*OFFLINE, "--minari-dataset", "bad id", "--out", "{TMP}/o"], "not a Minari dataset id"),
    # --- train-offline --resume: the run's files
    (["train-offline", "--resume", "--out", "{TMP}/none"], "no run to resume"),
    (["train-offline", "--resume", "--out", "{EXPERT}"], "holds a train-expert run"),
    (["train-offline", "--resume", "--steps", "0", "--out", "{OFFLINE}"], "--steps must be"),
    # --steps below the steps done: config.json would disagree with the checkpoint (issue 25)
    (["train-offline", "--resume", "--steps", "3", "--out", "{OFFLINE}"],
     "--steps 3 is below the 4 steps"),
    (["train-expert", "--resume", "--steps", "100", "--out", "{EXPERT}"],
     "--steps 100 is below the 320 steps"),
    (["train-gail", "--resume", "--steps", "100", "--out", "{GAIL}"],
     "--steps 100 is below the 160 steps"),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "not valid JSON",
     truncate("offline/config.json")),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "holds a JSON str",
     write("offline/config.json", '"maicql"')),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "unknown key 'bogus'",
     edit_json("offline/config.json", bogus=1)),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "config.json: hidden must be",
     edit_json("offline/config.json", hidden=[0])),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "config.json: steps must be",
     edit_json("offline/config.json", steps="many")),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "config.json: cql_weight must be",
     edit_json("offline/config.json", cql_weight=float("inf"))),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "config.json: algo must be one of",
     edit_json("offline/config.json", algo="sac")),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "config.json: source must be an obj",
     edit_json("offline/config.json", source=[1])),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "source must name one dataset",
     edit_json("offline/config.json", source={})),
    (["train-offline", "--resume", "--out", "{OFFLINE}"],
     "source.reward_scale must be a number or null",
     edit_json("offline/config.json", source={"dataset": "{DATA}", "reward_scale": "0.1"})),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "the run's recorded scenario",
     edit_json("offline/config.json", source={"dataset": "{DATA}",
                                              "scenario_config": {"n_auvs": 0}})),
    (["train-offline", "--resume", "--out", "{OFFLINE}"], "checkpoint.pt: cannot restore it",
     truncate("offline/checkpoint.pt")),
    # --- gym-expert
    ([*GYM, "--env", "NoSuchEnv-v0", "--minari-id", "test/new-v0", "--out", "{TMP}/o"],
     "--env 'NoSuchEnv-v0': cannot make it"),
    ([*GYM, "--env", "CartPole-v1", "--minari-id", "test/new-v0", "--out", "{TMP}/o"],
     "needs a continuous (Box) action space"),
    ([*GYM, "--minari-id", "pendulum", "--out", "{TMP}/o"], "not a Minari dataset id"),
    ([*GYM, "--minari-id", "node-repair/taken-agent0-v0", "--out", "{TMP}/o"],
     "exists already"),
    ([*GYM, "--minari-id", "test/new-v0", "--action-noise=-0.1", "--out", "{TMP}/o"],
     "--action-noise must be a number in [0, 10]"),
    ([*GYM, "--minari-id", "test/new-v0", "--action-noise", "nan", "--out", "{TMP}/o"],
     "--action-noise must be"),
    (["gym-expert", "--steps", "0", "--minari-id", "test/new-v0", "--out", "{TMP}/o"],
     "--steps must be an integer >= 1"),
    (["gym-expert", "--episodes", "0", "--minari-id", "test/new-v0", "--out", "{TMP}/o"],
     "--episodes must be an integer from 1"),
    ([*GYM, "--seed=-1", "--minari-id", "test/new-v0", "--out", "{TMP}/o"], "--seed must be"),
    ([*GYM, "--minari-id", "test/new-v0", "--out", "{FILE}"], "is a file, not a folder"),
    ([*GYM, "--minari-id", "test/new-v0", "--out", "{EXPERT}"], "holds a train-expert run"),
    # --- train-gail
    ([*GAIL, "--set", "n_auvs=3", "--out", "{TMP}/o"], "does not match scenario"),
    (["train-gail", *WORLD, *TINY_SAC, "--out", "{TMP}/o"], "--dataset FILE is required"),
    (["train-gail", "--dataset", "{FILE}", *WORLD, *TINY_SAC, "--out", "{TMP}/o"],
     "not a readable dataset"),
    ([*GAIL, "--out", "{FILE}"], "is a file, not a folder"),
    ([*GAIL, "--out", "{EXPERT}"], "holds a train-expert run, not a train-gail run"),
    ([*GAIL, "--out", "{GAIL}"], "holds a run already"),
    ([*GAIL, "--seed=-1", "--out", "{TMP}/o"], "--seed must be"),
    ([*GAIL, "--gradient-penalty=-1", "--out", "{TMP}/o"],
     "--gradient-penalty must be a number in [0, 1000], got '-1'"),
    ([*GAIL, "--hidden", "0", "--out", "{TMP}/o"], HIDDEN),
    (["train-gail", "--resume", "--out", "{TMP}/none"], "no GAIL run to resume"),
    (["train-gail", "--resume", "--out", "{EXPERT}"], "holds a train-expert run"),
    (["train-gail", "--resume", "--out", "{GAIL}"], "gail.json: not valid JSON",
     truncate("gail/gail.json")),
    (["train-gail", "--resume", "--out", "{GAIL}"], "gail.json: unknown key 'bogus'",
     edit_json("gail/gail.json", bogus=1)),
    (["train-gail", "--resume", "--out", "{GAIL}"], "gail.json: hidden must be",
     edit_json("gail/gail.json", hidden=[])),
    (["train-gail", "--resume", "--out", "{GAIL}"], "gail.json: learning_rate must be",
     edit_json("gail/gail.json", learning_rate=-1)),
    (["train-gail", "--resume", "--out", "{GAIL}"], "no such dataset file",
     edit_json("gail/gail.json", dataset="/nonexistent/data.npz")),
    (["train-gail", "--resume", "--out", "{GAIL}"], "unknown key 'bogus'",
     edit_json("gail/config.json", bogus=1)),
    (["train-gail", "--resume", "--out", "{GAIL}"], CORRUPT,
     truncate("gail/LATEST/discriminator.pt")),
    (["train-gail", "--resume", "--out", "{GAIL}"], CORRUPT, truncate("gail/LATEST/agent0.zip")),
]


def _case_id(index: int, argv: list[str]) -> str:
    return f"{index}-{argv[0] if argv else 'none'}"


@pytest.mark.parametrize("case", CASES, ids=[_case_id(i, c[0]) for i, c in enumerate(CASES)])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(runs, tmp_path, capsys, case):
    argv, expected, *damage = case
    names = _inputs(tmp_path, runs, argv)
    for harm in damage:
        harm(tmp_path, names)
    args = list(argv)
    for key, value in names.items():
        args = [a.replace("{" + key + "}", value) for a in args]
    before, shared = _state(tmp_path), _state(runs.root)
    capsys.readouterr()
    status = main(args)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert expected in lines[0], lines[0]
    assert "Traceback" not in err and not out
    assert _state(tmp_path) == before  # nothing written, nothing changed
    assert _state(runs.root) == shared  # nor in the runs and datasets it read


def test_python_m_rl_prints_the_same_one_line(tmp_path):
    """The entry point itself: argparse's errors too are one line, exit status 2."""
    for args, expected in ((["train-offline", "--seed=-1", "--out", str(tmp_path / "o")],
                            "error: --seed must be an integer from 0 to 2147483647"),
                           (["collect", "--expert", str(tmp_path)], "error: the following "
                            "arguments are required")):
        run = subprocess.run([sys.executable, "-m", "rl", *args], cwd=ROOT, capture_output=True,
                             text=True, timeout=120)
        assert run.returncode == 2, run.stderr
        assert run.stderr.count("\n") == 1 and run.stderr.startswith(expected), run.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("fails", ["minari", "npz"])
def test_collect_keeps_nothing_when_writing_fails(runs, tmp_path, capsys, monkeypatch, fails):
    """All or nothing: if the second agent's Minari dataset or the .npz cannot be written,
    the first agent's dataset, the new namespace and the .npz are all gone."""
    import minari

    import rl.dataset

    real_create = minari.create_dataset_from_buffers
    calls: list[str] = []

    def create(dataset_id: str, *args, **kwargs):
        calls.append(dataset_id)
        if fails == "minari" and len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_create(dataset_id, *args, **kwargs)

    def save(dataset, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", create)
    if fails == "npz":
        monkeypatch.setattr(rl.dataset, "save_dataset", save)
    before = _state(runs.root)
    status = main(["collect", "--expert", str(runs.expert), "--episodes", "2",
                   "--out", str(tmp_path / "d.npz"), "--minari-id", "fresh-namespace/data"])
    err = capsys.readouterr().err
    assert status == 1 and err.count("\n") == 1 and err.startswith("error: writing "), err
    assert "nothing was kept" in err and "No space left" in err
    assert len(calls) == 2  # with "npz", both datasets were written, then removed
    assert not any(tmp_path.iterdir())
    assert _state(runs.root) == before
