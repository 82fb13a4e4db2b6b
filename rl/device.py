"""Which torch device a learner runs on: the ``device`` setting of every learner's config.

A setting is ``auto`` (a CUDA GPU when torch sees one, else the CPU), ``cpu``, ``cuda`` (the
current GPU) or ``cuda:K``. ``resolve_device`` turns it into the device a run uses, checked
against the GPUs torch sees, and a run records that resolved name (its config.json), so what
ran where is on file. On a machine without a GPU ``auto`` is the CPU and nothing changes: the
learners build their networks and draw their random numbers on the CPU whatever the device
(each agent's ``torch.Generator`` is a CPU one) and only then move them, so a run's draws do
not depend on the device either.

torch is imported inside the functions: the configs, and so the study's loading, do not
import it.
"""

from __future__ import annotations

import re
from typing import Annotated, Any

from pydantic import AfterValidator, Field

from study.world.config import ConfigError

DEVICE_WORDS = "auto, cpu, cuda or cuda:K (K a GPU index)"
_DEVICE = re.compile(r"auto|cpu|cuda(:\d{1,3})?")


def _check_device(value: str) -> str:
    if not _DEVICE.fullmatch(value):
        raise ValueError(f"must be {DEVICE_WORDS}")
    return value


Device = Annotated[str, AfterValidator(_check_device)]


def device_field() -> Any:
    """The ``device`` field of every learner's config (``allowed`` words its values for the
    one-line errors, ``rl.config.allowed_values``)."""
    return Field("auto", description="the torch device: auto (a CUDA GPU when torch sees one, "
                 "else the CPU), cpu, cuda or cuda:K", json_schema_extra={"allowed": DEVICE_WORDS})


def resolve_device(setting: str, option: str = "device") -> str:
    """The device ``setting`` names on this machine, as torch writes it ('cpu', 'cuda:0');
    ``ConfigError`` with one line naming ``option`` when it is malformed or names a GPU torch
    does not see."""
    if not _DEVICE.fullmatch(setting):
        raise ConfigError(f"{option} must be {DEVICE_WORDS}, got {setting!r}")
    if setting == "cpu":
        return "cpu"
    import torch

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if setting == "auto":
        return f"cuda:{torch.cuda.current_device()}" if count else "cpu"
    index = torch.cuda.current_device() if count and setting == "cuda" else (
        int(setting.partition(":")[2] or 0))
    if index >= count:
        seen = f"sees {count} GPU{'s' if count != 1 else ''}" if count else "sees no CUDA GPU"
        raise ConfigError(f"{option} {setting}: torch {seen} on this machine (use auto or cpu)")
    return f"cuda:{index}"

