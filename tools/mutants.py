"""Mutation testing of the modules whose bugs the suite must catch: ``nox -s mutants``.

mutmut 3 runs once per module of ``MODULES`` below, against the tests listed for it: its stats
run records which of those tests call each function, and each mutant runs only those. Every
module gets a work folder of its own, ``mutants/<module>/`` (gitignored): a generated
``pyproject.toml`` (the project's, with ``[tool.mutmut]`` narrowed to the module and its tests)
beside links to the project's folders, and mutmut's own ``mutants/`` inside. Then it prints
each module's kill rate against its target and every mutant not killed, with its change, and
exits 1 if a module is below its target.

    python tools/mutants.py                          # every module (meant to fit an hour
                                                     # on 2 cores)
    python tools/mutants.py study/world/metrics.py   # one module (or several, as named in
                                                     # the table: study/report/*.py)
    python tools/mutants.py --resume ...             # keep the work folders: mutmut reruns
                                                     # only what changed
    cd mutants/study.world.metrics && mutmut browse  # look at a module's mutants

mutmut mutates the bodies of functions and methods; it leaves alone module-level constants and
decorated functions (the numba kernels, ``@njit``). docs/design.md ("Mutation testing") lists
the equivalent mutants among the survivors.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from fnmatch import fnmatch
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "mutants"
# What the tests read, linked into each work folder (mutmut copies what it needs from there:
# the sources, the tests and [tool.mutmut]'s also_copy).
LINKED = ("study", "solvers", "rl", "tests", "README.md", "reports", "benchmarks")
STRICT, LOOSE = 0.95, 0.90


@dataclass(frozen=True)
class Module:
    """A row of the table: the tests that cover the module (pytest paths or node ids), its
    kill-rate target and, where only some of its functions are under test, those functions
    (mutmut's mutant-name globs; empty: all of the module)."""

    tests: tuple[str, ...]
    target: float
    functions: tuple[str, ...] = ()
    # Mutants run at once per ``--max-children``: more than 1 where a module's mutants mostly
    # wait (a select() on a worker that a mutant never lets answer) rather than compute.
    per_child: int = 1


SEPARATOR = "\N{LATIN LETTER LATERAL CLICK}"  # mutmut's, in a method's mutant names: xǁClassǁname


def methods(module: str, cls: str | None, *names: str) -> tuple[str, ...]:
    """The mutant-name globs of functions (``cls`` None) or of methods of ``cls``."""
    prefix = f"{module}.x_" if cls is None else f"{module}.x{SEPARATOR}{cls}{SEPARATOR}"
    return tuple(f"{prefix}{name}__mutmut_*" for name in names)


def node_ids(test_file: str, *names: str) -> tuple[str, ...]:
    """Pytest node ids of the named tests of one file."""
    return tuple(f"{test_file}::{name}" for name in names)


# module (a path, or a glob of several: mutmut's only_mutate) → its row. Of the learners, their
# losses are under test (the issue's "the learners' losses"): the update and what it calls.
MODULES: dict[str, Module] = {
    "study/world/metrics.py": Module(("tests/world/test_net_profit_by_hand.py",
                                      "tests/world/test_env_api.py",
                                      "tests/world/test_tuning.py"), STRICT),
    "study/world/energy.py": Module(("tests/world/test_mean_current.py",
                                     "tests/world/test_physics.py"), STRICT),
    "study/world/exposure.py": Module(("tests/world/test_exposure.py",
                                       "tests/study/test_report_exposure.py"), STRICT),
    "study/world/seeding.py": Module(("tests/world/test_episode_sets.py",
                                      "tests/world/test_seed_streams.py",
                                      "tests/rl/test_seeds_per_agent.py"), STRICT),
    "study/world/rewards/checks.py": Module(
        ("tests/world/test_reward_checks_spellings.py",
         "tests/world/test_reward_checks_messages.py",
         "tests/study/test_reward_design.py::test_static_checks_reject_attacks",
         "tests/study/test_reward_design.py::test_a_plain_candidate_passes_the_static_checks"),
        STRICT),
    # The world's Python side (its numba kernels are decorated, so mutmut leaves them to the
    # tests with worked-out values): the core's layout, actions and stepping, the allocators.
    # Not the layout's builders (_build_layout, _offset): they run once, at import, before
    # any test can select a mutant; test_layout_card checks the layout they build.
    "study/world/core.py": Module(
        ("tests/world/test_core_reset_and_actions.py", "tests/world/test_core.py",
         "tests/world/test_env_api.py", "tests/world/test_layout_card.py",
         "tests/world/test_score_assignment.py", "tests/world/test_net_profit_by_hand.py"),
        LOOSE,
        methods("study.world.core", None, "candidate_count", "action_size", "spaces_mismatch",
                "_read", "params_of", "action_for")
        + methods("study.world.core", "ObservationLayout", "*")
        + methods("study.world.core", "NodeRepairCore", "*")),
    "study/world/allocation.py": Module(("tests/world/test_allocation.py",
                                         "tests/world/test_score_assignment.py"), LOOSE),
    "study/world/rewards/sandbox.py": Module(("tests/world/test_sandbox_protocol.py", *node_ids(
        "tests/study/test_reward_design.py",
        "test_the_sandbox_computes_rewards_of_good_code",
        "test_the_sandbox_environment_is_empty_even_for_code_that_reads_it",
        "test_the_sandbox_contains_attacks", "test_an_infinite_loop_is_killed_by_the_wall_clock",
        "test_an_infinite_loop_is_killed_by_the_cpu_limit",
        "test_a_failed_sandbox_is_not_asked_again")), LOOSE,
        # Its timeout mutants wait out the sandbox's own wall clock with the cores idle (561
        # CPU s in 1,298 s of wall, 2 children): 4 at a time per core overlap the waits. The
        # one test that burns CPU on purpose gives its 1 CPU s a 60 s wall clock.
        per_child=4),
    # The study's job keys (a key that misses a setting reuses a stale result) and the
    # checksums that refuse a finished job's changed outputs.
    "study/pipeline/jobs.py": Module((*node_ids(
        "tests/study/test_pipeline.py",
        "test_graph_has_one_job_per_stage_and_method_and_upstream_first",
        "test_the_ladder_repeats_the_data_stages_per_mixture_and_nothing_else",
        "test_changing_one_stage_changes_only_its_keys_and_downstream",
        "test_a_changed_default_changes_the_keys_of_the_jobs_that_read_it_and_only_them",
        "test_the_medium_target_is_in_the_keys_of_the_mixtures_that_use_it_only",
        "test_a_reward_scale_left_out_keys_maicql_and_bc_as_scale_1_and_iql_as_derived",
        "test_a_result_version_changes_the_keys_of_its_jobs_and_downstream",
        "test_a_changed_scenario_default_changes_every_key_of_that_scenario",
        "test_later_auv_options_are_in_the_keys_and_their_unchanged_defaults_are_not",
        "test_the_learned_assignments_options_are_keyed_only_when_used",
        "test_only_the_first_seed_records",
        "test_gails_discriminator_settings_are_in_its_key_and_checked",
        "test_the_warmup_cruise_is_in_an_experts_key_only_where_it_changes_the_run"),
        "tests/study/test_job_keys.py"), LOOSE,
        methods("study.pipeline.jobs", None, "_digest", "_data_stages", "build_jobs",
                "_stage_job", "_evaluation_job", "_keyed_job", "_input_keys",
                "_designed_reward_digest")
        + methods("study.pipeline.jobs", "_Cell", "single_mixture", "mixtures", "upstream")),
    "study/pipeline/running.py": Module(("tests/study/test_output_checksums.py",), LOOSE,
                                        methods("study.pipeline.running", None,
                                                "changed_output")),
    "study/world/io.py": Module(("tests/study/test_output_checksums.py",), LOOSE,
                                methods("study.world.io", None, "file_sha256",
                                        "folder_checksums")),
    "study/stats.py": Module(("tests/study/test_stats.py", "tests/study/test_power.py",
                              "tests/study/test_report_paired.py",
                              "tests/study/test_report_improvement.py"), STRICT),
    # The report's verdicts: Table I's ordering, the episode-paired "who is ahead", and the
    # generated claims (the strongest controller, the share of its gap to the plan, the
    # findings' sentences). Not the tables' and pictures' layout.
    "study/report/comparisons.py": Module(("tests/study/test_report_improvement.py",), LOOSE,
                                          methods("study.report.comparisons", None,
                                                  "ordering_verdict", "ordering_note")),
    "study/paired.py": Module(("tests/study/test_report_paired.py",), LOOSE),
    "study/report_protocol.py": Module(("tests/study/test_gap.py", "tests/study/test_findings.py"),
                                       LOOSE,
                                       methods("study.report_protocol", None,
                                               "strongest_controller", "gap_share", "findings")),
    # The OR-Library optimum on assign100 only: the larger instances check the same code at ten
    # times the cost per mutant (they run in the suite and `nox -s bench -- solvers`).
    "solvers/assignment.py": Module((*node_ids(
        "tests/solvers/test_assignment.py", "test_exact_methods_match_scipy",
        "test_no_damaged_node_and_empty_problems_return_a_status",
        "test_bad_matrices_return_invalid", "test_more_auvs_than_damaged_nodes",
        "test_cpsat_side_constraint_keeps_conflicting_nodes_apart",
        "test_or_library_optima[assign100-methods0]", "test_bad_instance_files",
        "test_solver_allocators_drive_the_world_like_the_exact_one"),
        # Not test_a_forked_child_solves_a_milp_after_its_parent_did: it checks
        # solvers/highs.py, and forking from inside mutmut's own threaded process it hung
        # there once (it passes in the suite, which is where it guards the fix).
        "tests/solvers/test_assignment_edges.py"), LOOSE),
    "rl/maicql.py": Module(
        ("tests/rl/test_maicql.py", "tests/rl/test_losses_by_hand.py",
         "tests/rl/test_seeds_per_agent.py"), LOOSE,
        methods("rl.maicql", "MAICQL", "update", "_critic_loss", "_bellman_target",
                "_conservative_gaps", "_conservative_penalty", "_update_alpha_prime",
                "_policy_loss", "_temperature_loss", "_update_targets", "_normal", "_uniform",
                "_sample_repeated")),
    "rl/iql.py": Module(("tests/rl/test_iql.py", "tests/rl/test_losses_by_hand.py",
                         "tests/rl/test_seeds_per_agent.py"), LOOSE,
                        methods("rl.iql", None, "expectile_loss", "advantage_weights")
                        + methods("rl.iql", "IQL", "update")),
    "rl/bc.py": Module(("tests/rl/test_iql.py", "tests/rl/test_seeds_per_agent.py",
                        "tests/rl/test_losses_by_hand.py"), LOOSE,
                       methods("rl.bc", "BC", "update")),
    "rl/gail.py": Module(
        ("tests/rl/test_gail.py::test_discriminator_separates_expert_from_generator_data",
         "tests/rl/test_gail.py::test_the_gradient_penalty_is_the_input_gradients_distance_"
         "from_norm_one", "tests/rl/test_losses_by_hand.py",
         "tests/rl/test_seeds_per_agent.py"), LOOSE,
        methods("rl.gail", "Discriminator", "logits", "agent_reward", "update", "_penalty")),
}

# mutmut's statuses: these count as killed (the tests did not pass; a "segfault" is also a
# test run killed by the CPU limit after its timeout signal); "skipped" counts for nothing.
KILLED = ("killed", "timeout", "segfault", "caught by type check")
SKIPPED = ("skipped",)


@dataclass
class Result:
    module: str
    target: float
    statuses: dict[str, str] = field(default_factory=dict)  # mutant → mutmut's status
    wall_s: float = 0.0
    cpu_s: float = 0.0
    returncode: int = 0
    changes: dict[str, list[str]] = field(default_factory=dict)  # survivor → its diff lines

    @property
    def counted(self) -> list[str]:
        return [m for m, s in self.statuses.items() if s not in SKIPPED]

    @property
    def killed(self) -> int:
        return sum(self.statuses[m] in KILLED for m in self.counted)

    @property
    def rate(self) -> float:
        return self.killed / len(self.counted) if self.counted else float("nan")

    @property
    def survivors(self) -> list[str]:
        return sorted(m for m in self.counted if self.statuses[m] not in KILLED)

    @property
    def passed(self) -> bool:
        return self.returncode == 0 and bool(self.counted) and self.rate >= self.target


def slug(module: str) -> str:
    return module.removesuffix(".py").removesuffix("/*").replace("/", ".")


def missing(module: str) -> list[str]:
    """What the table names for ``module`` that is not in the project (renamed, moved)."""
    paths = [module, *(test.split("::")[0] for test in MODULES[module].tests)]
    return [path for path in paths if not any(ROOT.glob(path))]


def work_folder(module: str, tests: tuple[str, ...], resume: bool) -> Path:
    """``mutants/<module>/``: links to the project and a pyproject.toml whose [tool.mutmut]
    mutates this module only and selects these tests."""
    folder = WORK / slug(module)
    if folder.exists() and not resume:
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in LINKED:
        link = folder / name
        if not link.is_symlink():
            link.symlink_to(os.path.relpath(ROOT / name, folder))
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    settings = project["tool"]["mutmut"]
    settings["only_mutate"] = [module]
    settings["pytest_add_cli_args_test_selection"] = list(tests)
    (folder / "pyproject.toml").write_text(tomli_w.dumps(project), encoding="utf-8")
    return folder


# mutmut forks each mutant's test run from a process that has run the tests already. One thread
# per BLAS/OpenMP pool keeps that fork safe (GNU OpenMP's pool does not survive a fork: torch
# would hang in the child, which would count as a kill), and one mutant per core busy enough.
ONE_THREAD = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                     "OPENBLAS_NUM_THREADS")}


def mutmut(folder: Path, *args: str, log=None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "mutmut", *args]
    env = {**os.environ, **ONE_THREAD}
    if log is None:
        return subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True,
                              check=False)
    return subprocess.run(command, cwd=folder, env=env, stdout=log, stderr=subprocess.STDOUT,
                          text=True, check=False)


RESULT_LINE = re.compile(r"^\s+(\S+): (.+)$")


def statuses(folder: Path) -> dict[str, str]:
    """Every mutant's status, from ``mutmut results --all true``."""
    listed = mutmut(folder, "results", "--all", "true")
    found = {}
    for line in listed.stdout.splitlines():
        match = RESULT_LINE.match(line)
        if match and "__mutmut_" in match.group(1):
            found[match.group(1)] = match.group(2).strip()
    return found


def change(folder: Path, mutant: str) -> list[str]:
    """The lines a mutant removes and adds (``mutmut show``)."""
    shown = mutmut(folder, "show", mutant).stdout.splitlines()
    return [line for line in shown
            if line[:1] in "-+" and not line.startswith(("---", "+++"))][:6]


def run_module(module: str, max_children: int, resume: bool) -> Result:
    row = MODULES[module]
    folder = work_folder(module, row.tests, resume)
    result = Result(module, row.target)
    which = f"{len(row.functions)} function(s)" if row.functions else "all functions"
    print(f"== {module} ({which}): mutmut against {len(row.tests)} test selection(s), log in "
          f"{(folder / 'mutmut.log').relative_to(ROOT)}", flush=True)
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    with open(folder / "mutmut.log", "w", encoding="utf-8") as log:
        done = mutmut(folder, "run", "--max-children", str(max_children * row.per_child),
                      *row.functions, log=log)
    result.wall_s = time.monotonic() - start
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
    result.cpu_s = ((cpu_after.ru_utime - cpu_before.ru_utime)
                    + (cpu_after.ru_stime - cpu_before.ru_stime))
    result.returncode = done.returncode
    result.statuses = {m: status for m, status in statuses(folder).items()
                       if not row.functions or any(fnmatch(m, f) for f in row.functions)}
    result.changes = {m: change(folder, m) for m in result.survivors}
    if done.returncode != 0:
        tail = (folder / "mutmut.log").read_text(encoding="utf-8").splitlines()[-15:]
        print(f"   mutmut failed (exit {done.returncode}):", *tail, sep="\n   ")
    print(f"   {result.killed}/{len(result.counted)} killed ({100 * result.rate:.1f}%, target "
          f"{100 * row.target:.0f}%) in {result.wall_s:.0f} s, {result.cpu_s:.0f} CPU s",
          flush=True)
    return result


def report(results: list[Result]) -> str:
    lines = ["", f"{'module':34} {'mutants':>7} {'killed':>6} {'rate':>7} {'target':>6}  "
             f"{'wall s':>6} {'CPU s':>6}"]
    for r in results:
        verdict = "ok" if r.passed else "BELOW" if r.returncode == 0 else "FAILED"
        lines.append(f"{r.module:34} {len(r.counted):7} {r.killed:6} {100 * r.rate:6.1f}% "
                     f"{100 * r.target:5.0f}%  {r.wall_s:6.0f} {r.cpu_s:6.0f}  {verdict}")
    lines.append(f"{'all':34} {sum(len(r.counted) for r in results):7} "
                 f"{sum(r.killed for r in results):6} {'':7} {'':6}  "
                 f"{sum(r.wall_s for r in results):6.0f} {sum(r.cpu_s for r in results):6.0f}")
    for r in results:
        if r.survivors:
            lines += ["", f"Not killed in {r.module} ({len(r.survivors)}):"]
            for mutant in r.survivors:
                lines.append(f"  {mutant}  [{r.statuses[mutant]}]")
                lines += [f"      {text}" for text in r.changes.get(mutant, [])]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help=f"of: {', '.join(MODULES)} (default: all)")
    parser.add_argument("--max-children", type=int, default=os.cpu_count() or 1,
                        help="mutants tested at once (default: one per core)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the work folders and mutmut's results in them")
    args = parser.parse_args(argv)
    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        parser.error(f"not in the table of tools/mutants.py: {', '.join(unknown)}")
    gone = [path for m in args.modules or MODULES for path in missing(m)]
    if gone:
        parser.error(f"the table of tools/mutants.py names what is not here: {', '.join(gone)}")
    results = [run_module(m, args.max_children, args.resume) for m in args.modules or MODULES]
    text = report(results)
    print(text)
    WORK.mkdir(exist_ok=True)
    summary = [{**asdict(r), "rate": r.rate, "killed": r.killed, "survivors": r.survivors}
               for r in results]
    (WORK / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
