"""The machine record (study.machine): the kernels the BLAS runs, as threadpoolctl reads them,
and when two records count as two machines."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from study.machine import (
    LIBRARIES_KEY,
    MACHINE_KEYS,
    describe_machine,
    machine_summary,
    same_kernels,
)
from study.world.cpu import cpu_flags

ROOT = Path(__file__).resolve().parents[2]


def _numpy_blas_is_openblas() -> bool:
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    return "openblas" in str(blas.get("name", "")).lower()


def test_the_record_lists_the_blas_kernels_as_threadpoolctl_reports_them():
    import torch  # noqa: F401  (loaded, as describe_machine loads it)
    from threadpoolctl import threadpool_info

    machine = describe_machine()
    recorded = {(lib["library"], lib["internal_api"], lib["version"], lib["architecture"])
                for lib in machine[LIBRARIES_KEY]}
    blas = [info for info in threadpool_info() if info["user_api"] == "blas"]
    assert blas, "numpy loaded no BLAS that threadpoolctl knows"
    for info in blas:
        assert (Path(info["filepath"]).name, info["internal_api"], info["version"],
                info.get("architecture")) in recorded
        if info.get("architecture"):
            assert f"{info['architecture']} kernels" in machine_summary(machine)
    assert json.loads(json.dumps(machine)) == machine  # goes into the manifest as it is


def _record_in_a_process(coretype: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if coretype is not None:
        env["OPENBLAS_CORETYPE"] = coretype
    out = subprocess.run(
        [sys.executable, "-c", "import json; from study.machine import describe_machine; "
         "print(json.dumps(describe_machine()))"],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=300, check=True)
    return json.loads(out.stdout)


def _openblas_kernels(machine: dict) -> set[str]:
    return {lib["architecture"] for lib in machine[LIBRARIES_KEY]
            if lib["internal_api"] == "openblas"}


@pytest.mark.skipif(not _numpy_blas_is_openblas(), reason="numpy's BLAS is not OpenBLAS")
@pytest.mark.skipif(not {"avx2", "fma"} <= cpu_flags(),
                    reason="OpenBLAS's Haswell kernels need AVX2 and FMA, which this CPU lacks")
def test_openblas_coretype_changes_the_record_and_makes_another_machine():
    haswell = _record_in_a_process("Haswell")
    sandybridge = _record_in_a_process("Sandybridge")  # AVX: every AVX2 CPU has it
    assert _openblas_kernels(haswell) == {"Haswell"}
    assert _openblas_kernels(sandybridge) == {"Sandybridge"}
    # What numpy was built with reads the same both times: it cannot tell them apart ...
    assert {k: haswell[k] for k in MACHINE_KEYS} == {k: sandybridge[k] for k in MACHINE_KEYS}
    # ... the loaded libraries can: a study resumed under the other coretype ran on two.
    assert not same_kernels(haswell, sandybridge)
    assert machine_summary(haswell) != machine_summary(sandybridge)


def _a_record() -> dict:
    return {"cpu": "AMD EPYC", "cpu_features": ["avx2", "fma"], "cores": 2,
            "platform": "Linux-6.1-x86_64-with-glibc2.36", "python": "3.11.9",
            "torch": "2.13.0+cpu", "torch_cpu_capability": "AVX2", "torch_threads_per_job": 1,
            "numpy": "2.4.6", "numpy_blas": "scipy-openblas 0.3.31.188.0", "gpus": [],
            LIBRARIES_KEY: [
                {"user_api": "blas", "internal_api": "openblas",
                 "library": "libscipy_openblas64_-32a4b2a6.so", "version": "0.3.31.188.0",
                 "architecture": "Haswell", "threading_layer": "pthreads", "num_threads": 2},
                {"user_api": "openmp", "internal_api": "openmp", "library": "libgomp.so.1",
                 "version": None, "architecture": None, "threading_layer": None,
                 "num_threads": 2}]}


def test_a_record_from_before_the_libraries_were_listed_is_the_same_machine():
    new = _a_record()
    old = {k: v for k, v in new.items() if k != LIBRARIES_KEY}
    assert same_kernels(old, new) and same_kernels(new, old) and same_kernels(old, old)
    other_cpu = dict(old, cpu_features=["avx2", "fma", "avx512f"])
    assert not same_kernels(other_cpu, new)  # the keys both have still count


def test_records_differ_in_the_kernels_not_in_the_thread_count_or_the_order():
    here = _a_record()
    skylake = copy.deepcopy(here)
    skylake[LIBRARIES_KEY][0]["architecture"] = "SkylakeX"
    assert not same_kernels(here, skylake)
    more_threads = copy.deepcopy(here)
    for lib in more_threads[LIBRARIES_KEY]:
        lib["num_threads"] = 16
    reordered = dict(here, **{LIBRARIES_KEY: here[LIBRARIES_KEY][::-1]})
    assert same_kernels(here, more_threads) and same_kernels(here, reordered)
    # A process that had loaded one more library when it wrote its record (what a long test
    # session or a trainer imported before) is the same machine; the libraries both list agree.
    scipy_loaded_too = copy.deepcopy(here)
    scipy_loaded_too[LIBRARIES_KEY].append(dict(here[LIBRARIES_KEY][0], version="0.3.30",
                                                library="libscipy_openblas-6cdc3b4a.so"))
    assert same_kernels(here, scipy_loaded_too)
    skylake_too = copy.deepcopy(scipy_loaded_too)
    skylake_too[LIBRARIES_KEY][0]["architecture"] = "SkylakeX"
    assert not same_kernels(here, skylake_too)


def test_an_old_record_reads_as_before():
    """Committed reports are re-made from manifests written before the libraries were listed:
    their machine line must not change by a byte."""
    old = {k: v for k, v in _a_record().items() if k != LIBRARIES_KEY}
    assert machine_summary(old) == (
        "AMD EPYC (2 cores; CPU features avx2, fma); torch 2.13.0+cpu kernels AVX2, one thread "
        "per job; numpy 2.4.6 with scipy-openblas 0.3.31.188.0; no GPU (torch sees none)")
    assert machine_summary(_a_record()) == (
        "AMD EPYC (2 cores; CPU features avx2, fma); torch 2.13.0+cpu kernels AVX2, one thread "
        "per job; numpy 2.4.6 with scipy-openblas 0.3.31.188.0; loaded (threadpoolctl; thread "
        "counts of the recording process): openblas 0.3.31.188.0 Haswell kernels "
        "(libscipy_openblas64_-32a4b2a6.so, 2 threads), openmp (libgomp.so.1, 2 threads); "
        "no GPU (torch sees none)")
