"""The learners' ``device``: what each setting resolves to, with and without GPUs; the learners
run on the device they are given (the CPU here, the same code path as a GPU's) and on the CPU
equal the learners built without one; what a GPU-less machine and report record."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import pytest
import torch

import rl.networks
from rl.bc import BC, BCConfig
from rl.device import resolve_device
from rl.iql import IQL, IQLConfig
from rl.maicql import MAICQL, MAICQLConfig
from study.world.config import ConfigError
from tests.rl.test_maicql import ACT, OBS, random_batch


def _gpus(monkeypatch, count: int, current: int = 0) -> None:
    """Pretend torch sees ``count`` GPUs (0: none)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: current)


def test_without_a_gpu_auto_and_cpu_are_the_cpu_and_a_named_gpu_is_refused(monkeypatch):
    _gpus(monkeypatch, 0)
    assert resolve_device("auto") == "cpu"
    assert resolve_device("cpu") == "cpu"
    for setting in ("cuda", "cuda:0"):
        with pytest.raises(ConfigError, match=rf"^--device {setting}: torch sees no CUDA GPU"):
            resolve_device(setting, "--device")


def test_with_gpus_auto_is_the_current_one_and_an_index_is_checked(monkeypatch):
    _gpus(monkeypatch, 2, current=1)
    assert resolve_device("auto") == "cuda:1"
    assert resolve_device("cuda") == "cuda:1"
    assert resolve_device("cuda:0") == "cuda:0"
    assert resolve_device("cpu") == "cpu"
    with pytest.raises(ConfigError, match="device cuda:2: torch sees 2 GPUs on this machine"):
        resolve_device("cuda:2")


@pytest.mark.parametrize("setting", ["gpu", "CPU", "cuda:", "cuda:-1", "cuda:1:2", ""])
def test_a_malformed_setting_is_one_line(setting):
    with pytest.raises(ConfigError, match="must be auto, cpu, cuda or cuda:K") as err:
        resolve_device(setting, "--device")
    assert "\n" not in str(err.value)


LEARNERS = {
    "maicql": lambda device, **kw: MAICQL(2, OBS, ACT, [3, 4], MAICQLConfig(hidden=(16,), **kw),
                                          **device),
    "maicql-bf16": lambda device: LEARNERS["maicql"](device, precision="bf16"),
    "iql": lambda device: IQL(2, OBS, ACT, [3, 4], IQLConfig(hidden=(16,)), **device),
    "bc": lambda device: BC(2, OBS, ACT, [3, 4], BCConfig(hidden=(16,)), **device),
}


@pytest.mark.parametrize("name", LEARNERS)
def test_a_learner_on_the_cpu_given_as_a_device_equals_the_default_one(name):
    default = LEARNERS[name]({})
    given = LEARNERS[name]({"device": torch.device("cpu")})
    for step in range(3):
        batch = random_batch(2, step)
        assert default.update(batch) == given.update({k: v.clone() for k, v in batch.items()})
    assert given.device == torch.device("cpu")
    for mine, theirs in zip(given.state_dict().values(), default.state_dict().values(),
                            strict=True):
        if isinstance(mine, torch.Tensor):
            assert torch.equal(mine, theirs)
    for parameter in given.actor.parameters():
        assert parameter.device == given.device


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no GPU: the CUDA path is the "
                    "CPU's with another device (the test above runs it on the CPU)")
@pytest.mark.parametrize("name", ["maicql", "iql", "bc"])
def test_on_a_gpu_a_learner_takes_the_same_steps_as_on_the_cpu(name):
    cpu, gpu = LEARNERS[name]({}), LEARNERS[name]({"device": "cuda"})
    for step in range(3):
        batch = random_batch(2, step)
        cpu.update(batch)
        gpu.update({k: v.cuda() for k, v in batch.items()})
    for mine, theirs in zip(gpu.actor.parameters(), cpu.actor.parameters(), strict=True):
        assert torch.allclose(mine.cpu(), theirs, atol=1e-4)


def test_a_gpu_less_machine_and_its_report_say_so(monkeypatch, tmp_path):
    import json

    from study.machine import describe_machine, machine_summary
    from study.report import _device_note, learner_devices

    _gpus(monkeypatch, 0)
    machine = describe_machine()
    assert machine["gpus"] == []
    assert machine_summary(machine).endswith("; no GPU (torch sees none)")
    assert "GPU" not in machine_summary({k: v for k, v in machine.items() if k != "gpus"})
    folders = {}
    for stage, device in (("expert", "cpu"), ("maicql", "cuda:0"), ("dataset", None)):
        folder = tmp_path / stage
        folder.mkdir()
        if device is not None:
            (folder / "config.json").write_text(json.dumps({"device": device}))
        folders[(stage, "calm", 0)] = folder
    runs = SimpleNamespace(stage_dirs=folders)
    assert learner_devices(runs) == {"expert": ["cpu"], "maicql": ["cuda:0"]}
    assert "maicql: cuda:0" in _device_note(runs)
    del folders[("maicql", "calm", 0)]
    assert _device_note(runs).startswith("Learners' device: the CPU (every learner job)")


@pytest.mark.parametrize(("flags", "warns"), [
    ({"avx2", "fma"}, True),              # an AVX2 CPU: bf16 is emulated
    ({"avx2", "avx512f", "amx_bf16"}, False),
    ({"avx512f", "avx512_bf16"}, False),
    (set(), False),                       # flags unknown (not Linux): no guess
])
def test_bf16_on_a_cpu_without_bf16_instructions_warns(monkeypatch, flags, warns):
    monkeypatch.setattr(rl.networks, "cpu_flags", lambda: frozenset(flags))
    for learner, config in ((MAICQL, MAICQLConfig), (IQL, IQLConfig)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            learner(2, 4, 2, [1, 2], config(hidden=(8, 8), precision="bf16"))
            learner(2, 4, 2, [1, 2], config(hidden=(8, 8)))  # fp32: never a warning
        messages = [str(w.message) for w in caught]
        assert len(messages) == int(warns), messages
        if warns:
            assert "without bf16 instructions" in messages[0] and "fp32" in messages[0]
