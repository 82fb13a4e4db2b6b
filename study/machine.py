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

What numpy was built with (``numpy.show_config``) does not say which kernels run: OpenBLAS
picks them when it is loaded, by CPU or by ``OPENBLAS_CORETYPE``, and the same build ran
Haswell kernels with ``OPENBLAS_CORETYPE=Haswell`` and SkylakeX ones without. So the record also
lists the BLAS and OpenMP libraries loaded, as ``threadpoolctl`` reads them from the libraries
themselves (OpenBLAS's ``architecture`` is the kernel set it chose), beside torch's own choice
(``torch.backends.cpu.get_cpu_capability``).
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

from study.world.cpu import read_cpuinfo

# CPU features that change which float kernels torch and the BLAS run.
KERNEL_FEATURES = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile",
                   "amx_bf16")


# What decides the kernels: a study resumed on a machine that differs in these is recorded as
# having run on two machines.
MACHINE_KEYS = ("cpu", "cpu_features", "torch", "torch_cpu_capability", "numpy", "numpy_blas")

# The BLAS and OpenMP libraries loaded (``loaded_libraries``). Records from before it was kept
# lack it, so it is compared only where both records have it (``same_kernels``).
LIBRARIES_KEY = "threadpools"
# Of a loaded library, what decides its kernels. Not its thread count: the count recorded is the
# recording process's, not a job's (the pool's workers start with OMP_NUM_THREADS=1).
LIBRARY_KERNEL_FIELDS = ("user_api", "internal_api", "library", "version", "architecture")


def _cpu() -> tuple[str, list[str]]:
    """The CPU's model name and which of ``KERNEL_FEATURES`` it has (Linux; elsewhere what
    ``platform`` knows)."""
    info = read_cpuinfo()
    if info is None:
        return platform.processor() or "unknown", []
    return info.model, [f for f in KERNEL_FEATURES if f in info.flags]


def loaded_libraries() -> list[dict[str, Any]]:
    """The BLAS and OpenMP libraries of numpy, scipy and torch as ``threadpoolctl`` finds them
    loaded: API, library file, version, kernel set (``architecture``, where the library says,
    as OpenBLAS and BLIS do), threading layer and thread count; in a fixed order."""
    # threadpoolctl sees only what is loaded: load the same set in every process, whatever it
    # imported before, so that two records of one machine list the same libraries.
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401  (its own OpenBLAS, apart from numpy's)
    import torch  # noqa: F401  (its OpenMP)
    from threadpoolctl import threadpool_info

    libraries = [{"user_api": info.get("user_api"), "internal_api": info.get("internal_api"),
                  # the file's name tells numpy's OpenBLAS from scipy's; its folder is local
                  "library": Path(info.get("filepath") or "?").name,
                  "version": info.get("version"), "architecture": info.get("architecture"),
                  "threading_layer": info.get("threading_layer"),
                  "num_threads": info.get("num_threads")} for info in threadpool_info()]
    return sorted(libraries, key=lambda lib: [str(lib[k]) for k in LIBRARY_KERNEL_FIELDS])


def _kernel_choice(machine: dict[str, Any]) -> dict[tuple[Any, ...], tuple[Any, ...]]:
    """Each loaded library (API, implementation, file) → what it chose (version, kernels)."""
    return {tuple(lib.get(k) for k in LIBRARY_KERNEL_FIELDS[:3]):
            tuple(lib.get(k) for k in LIBRARY_KERNEL_FIELDS[3:])
            for lib in machine[LIBRARIES_KEY]}


def same_kernels(earlier: dict[str, Any], here: dict[str, Any]) -> bool:
    """Whether two machine records agree on what decides the float kernels: ``MACHINE_KEYS``,
    and the kernels of every library that both records list (a record from before they were
    listed is not another machine for lacking them, nor is a process that had loaded one more
    library, an OpenMP runtime say, by the time it wrote its record)."""
    if any(earlier.get(k) != here.get(k) for k in MACHINE_KEYS):
        return False
    if LIBRARIES_KEY in earlier and LIBRARIES_KEY in here:
        before, now = _kernel_choice(earlier), _kernel_choice(here)
        return all(before[lib] == now[lib] for lib in before.keys() & now.keys())
    return True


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
        LIBRARIES_KEY: loaded_libraries(),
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
            + _libraries_text(machine) + _gpus_text(machine))


def _libraries_text(machine: dict[str, Any]) -> str:
    if LIBRARIES_KEY not in machine:  # a manifest from before the libraries were recorded
        return ""
    listed = []
    for lib in machine[LIBRARIES_KEY]:
        name = " ".join(str(lib[k]) for k in ("internal_api", "version") if lib.get(k))
        kernels = f" {lib['architecture']} kernels" if lib.get("architecture") else ""
        listed.append(f"{name}{kernels} ({lib.get('library')}, {lib.get('num_threads')} "
                      "threads)")
    return ("; loaded (threadpoolctl; thread counts of the recording process): "
            + (", ".join(listed) or "no BLAS or OpenMP library"))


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
