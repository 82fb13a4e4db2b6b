"""The scheduler every backend shares (``run_graph`` over a ``Schedule``): which job starts
next, what each is expected to cost, and the ETA of the progress line."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TextIO

from rich.console import Console

from study.world.progress import Clock, Progress

POLL_S = 1.0  # how often the progress line reads the running jobs' reports
# A running job's remaining time (Schedule.running_left_s): its own rate is trusted fully from
# this share of its steps on, blended with the cost model's below it (a few steps after the
# start-up say little of the rate); one past its expected cost has this share of its elapsed
# time left (a job that overran once tends to run on a while); and never less than a poll.
TRUST_SHARE = 0.2
OVERRUN_SHARE = 0.5
MIN_LEFT_S = POLL_S
# A cost group's first job starts before the longest chains when it is this cheap against the
# ETA (Schedule.probes): an early measurement of each group for a small delay.
PROBE_SHARE = 0.05
PACE_OUTLIER = 3.0  # a finished job further off its prior is left out of the machine's pace


class Backend(Protocol):
    slots: int  # jobs it runs at once

    def submit(self, function: Callable[[Any], Any], job: Any) -> Any: ...

    def wait_any(self, handles: Sequence[Any],
                 timeout: float | None = None) -> list[tuple[Any, str | None]]:
        """Block until at least one handle finished, or ``timeout`` seconds passed (then
        none may have); (handle, error message or None) each."""
        ...


class GraphJob(Protocol):
    """What the scheduler reads of a job (``study.pipeline.Job`` is one)."""

    @property
    def key(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def stage(self) -> str: ...
    @property
    def needs(self) -> tuple[str, ...]: ...  # keys of the jobs it reads
    @property
    def work(self) -> int: ...  # work units (steps, episodes)
    @property
    def prior_s_per_unit(self) -> float: ...  # a unit's seconds until measured
    @property
    def cost_group(self) -> str: ...  # jobs whose units cost alike: a stage, or one method


class Schedule:
    """The state of a run of a job graph: which jobs wait, run, finished, failed or were
    skipped; their expected costs; the order to start them in; the ETA.

    Expected cost of a job = its work units × its cost group's seconds per unit: measured in
    this run (the summed wall seconds of the group's finished jobs over their summed units),
    else its prior scaled by the machine's pace (the finished jobs' wall seconds over what
    their priors predicted: the priors were measured on one machine, and a machine twice as
    fast is so for every stage; a job more than ``PACE_OUTLIER`` off its prior is left out
    of the pace); and never less than the elapsed seconds per unit of a job of the group still
    running (one that overran says the group is that slow at least).

    A running job's remaining time (``running_left_s``) blends two estimates: the cost model's,
    max(cost − e, ``OVERRUN_SHARE``·e) after e seconds, and, once it reported d of t steps, its
    own rate's, e·(t − d)/d, weighted by min(d/t ÷ ``TRUST_SHARE``, 1). So a first report of a
    few steps after the job's start-up (imports, a warm-up) moves the estimate by at most about
    e ÷ ``TRUST_SHARE`` instead of e·t/d, and from ``TRUST_SHARE`` of its steps on the job's own
    rate rules. A running job always has at least ``MIN_LEFT_S`` left: one past its expected cost
    has a share of its elapsed time still to go, never 0 (the ETA reads 0 only when nothing is
    left).

    A job's chain is its remaining cost plus the longest chain among the jobs that read it;
    ready jobs start longest chain first (ties: the graph's order), after the probes: the first
    job of each group not yet measured where it costs at most ``PROBE_SHARE`` of the ETA
    (``probes``). The ETA is the larger of the remaining work spread over the slots and the
    longest chain: neither can be beaten, and on a full pool the first rules. It is the
    model's estimate as it stands; the progress line limits how far the value it shows moves
    between two redraws (``Progress.shown_eta``)."""

    def __init__(self, jobs: Sequence[GraphJob], slots: int, clock: Clock,
                 progress_of: Callable[[Any], tuple[int, int] | None] | None = None) -> None:
        self.jobs = {job.key: job for job in jobs}
        self.slots = max(slots, 1)
        self.clock = clock
        self.progress_of = progress_of
        self.waiting: dict[str, GraphJob] = dict(self.jobs)
        self.started: dict[str, float] = {}  # running jobs: key → when started
        self.finished: set[str] = set()
        self.failed: dict[str, str] = {}
        self.skipped: set[str] = set()
        self._order = {key: i for i, key in enumerate(self.jobs)}
        self._readers: dict[str, list[str]] = {key: [] for key in self.jobs}
        for job in jobs:
            for need in job.needs:
                if need in self._readers:
                    self._readers[need].append(job.key)
        self._measured: dict[str, tuple[float, int]] = {}  # group → (seconds, units)
        # The finished jobs within PACE_OUTLIER of their priors: what the priors predicted
        # for them, and what they took (the machine's pace).
        self._predicted_s = 0.0
        self._paced_s = 0.0

    # -------------------------------------------------------------- costs

    def pace(self) -> float:
        """The finished jobs' wall seconds over their priors' seconds (1 before any), leaving
        out a job more than a factor ``PACE_OUTLIER`` off its prior: that says its prior
        misjudged it (its own group is measured now), not that the machine is that slow."""
        return self._paced_s / self._predicted_s if self._predicted_s > 0 else 1.0

    def seconds_per_unit(self, job: GraphJob) -> float:
        seconds, units = self._measured.get(job.cost_group, (0.0, 0))
        rate = seconds / units if units else job.prior_s_per_unit * self.pace()
        # A running job of the group that has taken longer than this rate allows is the best
        # evidence there is before the group's first job ends (a prior 10x too low, say).
        now = self.clock()
        for key, began in self.started.items():
            other = self.jobs[key]
            if other.cost_group == job.cost_group and other.work > 0:
                rate = max(rate, (now - began) / other.work)
        return rate

    def running_left_s(self, job: GraphJob, elapsed: float) -> float:
        """Expected seconds left of a job that has run ``elapsed`` seconds (see the class)."""
        expected = job.work * self.seconds_per_unit(job)
        left = max(expected - elapsed, OVERRUN_SHARE * elapsed)
        report = self.progress_of(job) if self.progress_of is not None else None
        if report is not None and report[0] > 0:
            done, total = min(report[0], report[1]), report[1]
            own = elapsed * (total - done) / done
            trust = min(done / total / TRUST_SHARE, 1.0)
            left = trust * own + (1.0 - trust) * left
        return max(left, MIN_LEFT_S)

    def remaining_s(self, key: str) -> float:
        """Expected seconds left of the job ``key`` (0 once it is no longer pending)."""
        job = self.jobs[key]
        if key in self.started:
            return self.running_left_s(job, self.clock() - self.started[key])
        return job.work * self.seconds_per_unit(job) if key in self.waiting else 0.0

    def chains(self) -> dict[str, float]:
        """Each pending job's remaining cost plus the longest chain of its readers."""
        chain: dict[str, float] = {}

        def of(key: str) -> float:
            if key not in chain:
                downstream = [of(r) for r in self._readers[key] if r in self.waiting]
                chain[key] = self.remaining_s(key) + max(downstream, default=0.0)
            return chain[key]

        for key in sorted(self.jobs, key=self._order.__getitem__, reverse=True):
            if key in self.waiting or key in self.started:
                of(key)  # readers come later in the graph: no deep recursion
        return chain

    def eta_s(self) -> float:
        return self._eta(self.chains())

    def _eta(self, chains: dict[str, float]) -> float:
        if not chains:
            return 0.0
        work = sum(self.remaining_s(key) for key in chains)
        return max(work / self.slots, max(chains.values()))

    # -------------------------------------------------------------- running

    def skip_blocked(self) -> list[GraphJob]:
        """Take out (and return) every waiting job downstream of a failure."""
        blocked = []
        for key, job in list(self.waiting.items()):  # the graph's order: upstream first
            if any(n in self.failed or n in self.skipped for n in job.needs):
                self.skipped.add(key)
                del self.waiting[key]
                blocked.append(job)
        return blocked

    def next_jobs(self) -> list[GraphJob]:
        """The ready jobs to start now, to fill the free slots: probes first (``probes``),
        then longest chain first."""
        free = self.slots - len(self.started)
        if free <= 0:
            return []
        ready = [job for job in self.waiting.values()
                 if not any(n in self.waiting or n in self.started for n in job.needs)]
        chains = self.chains()
        ready.sort(key=lambda job: (-chains[job.key], self._order[job.key]))
        probes = self.probes(ready, self._eta(chains))
        ready.sort(key=lambda job: job.key not in probes)  # stable: chains within each
        return ready[:free]

    def probes(self, ready: Sequence[GraphJob], eta: float) -> set[str]:
        """Of ``ready`` (in start order), the first job of each cost group that has no job
        finished or running, where its expected cost is at most ``PROBE_SHARE`` of the ETA.
        Until a group's first job ends its cost is a prior's guess, and one that is far off
        (a scenario it misjudges) is better found while other work is left than at the end,
        where nothing else runs beside it and the ETA misses by all of it; a cheap job costs
        the longest chain little for that."""
        known = set(self._measured) | {self.jobs[key].cost_group for key in self.started}
        probes: dict[str, str] = {}
        for job in ready:
            group = job.cost_group
            if (group not in known and group not in probes
                    and self.remaining_s(job.key) <= PROBE_SHARE * eta):
                probes[group] = job.key
        return set(probes.values())

    def start(self, job: GraphJob) -> None:
        del self.waiting[job.key]
        self.started[job.key] = self.clock()

    def end(self, job: GraphJob, error: str | None) -> None:
        began = self.started.pop(job.key)
        if error is not None:
            self.failed[job.key] = error
            return
        self.finished.add(job.key)
        seconds, units = self._measured.get(job.cost_group, (0.0, 0))
        self._measured[job.cost_group] = (seconds + self.clock() - began, units + job.work)
        predicted, took = job.work * job.prior_s_per_unit, self.clock() - began
        if predicted / PACE_OUTLIER <= took <= predicted * PACE_OUTLIER:
            self._predicted_s += predicted
            self._paced_s += took

    def running_rows(self) -> list[str]:
        """One row per running job: 'label d/t' where it reported its steps, else 'label Ns'
        (the seconds since it started: an evaluation or a plan reports no steps)."""
        parts = []
        for key, began in self.started.items():
            report = self.progress_of(self.jobs[key]) if self.progress_of is not None else None
            if report is not None:
                parts.append(f"{self.jobs[key].label} {report[0]}/{report[1]}")
            else:
                parts.append(f"{self.jobs[key].label} {self.clock() - began:.0f}s")
        return parts


def run_graph(jobs: Sequence[GraphJob], backend: Backend, function: Callable[[Any], Any],
              progress: bool = True, label: str = "study", clock: Clock = time.monotonic,
              progress_of: Callable[[Any], tuple[int, int] | None] | None = None,
              stream: TextIO | None = None,
              console: Console | None = None,
              check_finished: Callable[[Any], str | None] | None = None) -> dict[str, str]:
    """Run ``function(job)`` for every job once its ``needs`` (keys of other jobs in ``jobs``;
    keys not in ``jobs`` count as finished) have finished, at most ``backend.slots`` at a time,
    in ``Schedule.next_jobs``'s order (longest remaining chain first, after the probes).
    Returns {failed job key: message}; jobs downstream of a failure are skipped, not counted as
    failed. ``progress_of(job)``: the (steps done, steps) a running job reported, for its row
    and the ETA. ``stream``/``console``: where the progress goes (``Progress``).
    ``check_finished(job)``: why a job that ended without error cannot count as finished here
    (its outputs not where this process looks, say), or None; such a job counts as failed."""
    schedule = Schedule(jobs, getattr(backend, "slots", 1), clock, progress_of)
    running: dict[Any, GraphJob] = {}
    per_stage = Counter(job.stage for job in jobs)
    finished_per_stage: Counter[str] = Counter()

    def note() -> str:
        return " · ".join(f"{stage} {finished_per_stage[stage]}/{count}"
                          for stage, count in per_stage.items())

    with Progress(len(jobs), label, enabled=progress, clock=clock, stream=stream,
                  remaining=schedule.eta_s, rows=schedule.running_rows,
                  console=console) as bar:
        while schedule.waiting or running:
            for _ in schedule.skip_blocked():
                bar.advance(note=note())
            for job in schedule.next_jobs():
                schedule.start(job)
                running[backend.submit(function, job)] = job
            if not running:
                break
            ended = backend.wait_any(list(running), timeout=POLL_S if progress else None)
            for handle, error in ended:
                job = running.pop(handle)
                if error is None and check_finished is not None:
                    error = check_finished(job)
                schedule.end(job, error)
                finished_per_stage[job.stage] += 1
                bar.advance(note=note())
            if not ended:
                bar.refresh(note=note())
    return schedule.failed
