"""The registry: contestants register themselves through entry points."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points

import pytest

from study.world import registry
from study.world.allocation import allocator_names, get_allocator
from study.world.contestants import GROUP, load_contestants


def test_the_contestants_are_entry_points_of_the_installed_project():
    found = {entry.name: entry.value for entry in entry_points(group=GROUP)}
    assert found == {"rl": "rl.contest", "solvers": "solvers.contest"}
    assert load_contestants() == ["rl", "solvers"]


def test_each_contestant_registers_its_own_methods_stages_and_allocators():
    assert {"random", "greedy controller"} <= set(registry.method_names())  # the world's
    assert registry.get_method("LNS plan").kind == "solver"
    assert registry.get_method("bound").run_episodes is not None
    for learner, stage in [("MAICQL", "maicql"), ("BC", "bc"), ("IQL", "iql"),
                           ("GAIL", "gail"), ("MAISAC", "expert")]:
        assert registry.get_method(learner).needs == (stage,)
    assert registry.stages_for(["MAICQL"]) == ["expert", "dataset", "maicql"]
    assert set(allocator_names()) == {"greedy", "exact", "ortools", "cpsat", "cvxpy-lp",
                                      "cvxpy-milp"}
    assert get_allocator("ortools").__name__ == "ortools_allocation"


def test_loading_the_world_imports_no_contestant():
    # A fresh interpreter: building and stepping a world pulls in neither rl/ nor solvers/ (nor
    # torch, nor OR-Tools).
    code = ("import sys; from study.world.core import NodeRepairCore; "
            "from study.world.config import load_scenario; "
            "core = NodeRepairCore(load_scenario('calm'), 1); core.reset([0]); "
            "print(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('rl', 'solvers', 'torch', 'ortools')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_unknown_names_list_what_is_registered():
    with pytest.raises(KeyError, match=r"unknown method 'nope' \(known: random, greedy"):
        registry.get_method("nope")
    with pytest.raises(KeyError, match=r"unknown allocator 'nope' \(known: cpsat, "):
        get_allocator("nope")

