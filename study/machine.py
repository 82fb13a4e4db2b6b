"""Provenance: the commit a study ran at, and what about the machine can change its numbers.

Every job runs torch on one thread (``study.pipeline.run_job``), so a result does not depend on
how many cores the machine has or how jobs are spread over them. What still differs between
machines is the instruction set: torch (oneDNN, its own vectorised kernels) and the BLAS that
numpy links pick their kernels by CPU feature (AVX2, AVX-512, AMX), and kernels of different
widths add floats in different orders. Training amplifies a last-bit difference into different
weights, so the learners' numbers are reproducible on machines with the same CPU features and
the same library versions, not across them. The scripted controller, the random policy, the
LNS plan (a fixed number of search iterations, not a time limit) and its bound involve no
such reduction order and do not depend on the machine.
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

# CPU features that change which float kernels torch and the BLAS run.
KERNEL_FEATURES = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile",
                   "amx_bf16")


# What decides the kernels: a study resumed on a machine that differs in these is recorded as
# having run on two machines.
MACHINE_KEYS = ("cpu", "cpu_features", "torch", "torch_cpu_capability", "numpy", "numpy_blas")


def _cpu() -> tuple[str, list[str]]:
    """The CPU's model name and which of ``KERNEL_FEATURES`` it has (Linux; elsewhere what
    ``platform`` knows)."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return platform.processor() or "unknown", []
    model, flags = "unknown", set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and model == "unknown":
            model = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = set(value.split())
    return model, [f for f in KERNEL_FEATURES if f in flags]


def describe_machine() -> dict[str, Any]:
    """The facts of this machine and its numeric libraries that a result may depend on."""
    import numpy as np
    import torch

    model, features = _cpu()
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        numpy_blas = f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except (TypeError, KeyError):  # numpy < 1.25 has no dict mode
        numpy_blas = "unknown"
    return {
        "cpu": model,
        "cpu_features": features,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads_per_job": 1,
        "numpy": np.__version__,
        "numpy_blas": numpy_blas,
        # The GPUs a learner's device "auto" would pick from (rl/device.py).
        "gpus": [torch.cuda.get_device_name(k) for k in range(torch.cuda.device_count())]
        if torch.cuda.is_available() else [],
    }


def machine_summary(machine: dict[str, Any]) -> str:
    """One line for a report: CPU, its kernel features, the libraries' kernel choice."""
    features = ", ".join(machine.get("cpu_features") or []) or "none of " + ", ".join(
        KERNEL_FEATURES)
    return (f"{machine.get('cpu', 'unknown')} ({machine.get('cores', '?')} cores; CPU features "
            f"{features}); torch {machine.get('torch', '?')} kernels "
            f"{machine.get('torch_cpu_capability', '?')}, one thread per job; numpy "
            f"{machine.get('numpy', '?')} with {machine.get('numpy_blas', '?')}"
            + _gpus_text(machine))


def _gpus_text(machine: dict[str, Any]) -> str:
    if "gpus" not in machine:  # a manifest from before GPUs were recorded
        return ""
    gpus = machine["gpus"]
    return f"; GPUs torch sees: {', '.join(gpus)}" if gpus else "; no GPU (torch sees none)"


def git_commit() -> str:
    """The short commit of this checkout, flagged when code (not reports) has changed."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent)
        # Changes to the code count; the reports being written right now do not.
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ":/",
             ":(exclude,top)reports"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).parent)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    commit = out.stdout.strip() or "unknown"
    return commit + (" (with uncommitted changes)" if dirty.stdout.strip() else "")
