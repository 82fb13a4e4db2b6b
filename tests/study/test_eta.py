"""The study's ETA on simulated studies (study.executors.Schedule, run_graph and the progress
line's smoothing in study.world.progress.Progress), on a fake clock: nothing here waits or is
timed.

The simulated studies have the quick and the hard presets' shape and the registry's priors
(rl/contest.py, solvers/contest.py): per scenario and seed expert → dataset → MAICQL, BC, IQL,
GAIL, and one evaluation per method; their jobs take other times than their priors say (another
machine),
start up for a few seconds before their first step report, report at most once a second at
rates that jump (the expert's cheap random warm-up, the learners' evaluation pauses), and one
kind of evaluation on one scenario takes 10x its prior, as the LNS plan's did on
``fleet``. The progress line is read as drawn, so the test checks what a person sees."""

from __future__ import annotations

import io
import itertools
import math
import re
from dataclasses import dataclass

import pytest

from study.executors import MIN_LEFT_S, POLL_S, Schedule, run_graph
from study.world.config import load_scenario
from study.world.progress import ETA_FREE_S, ETA_JUMP, Progress
from study.world.registry import get_method, get_stage
from tests.study.fakes import FakeClock, FakeJob

REPORT_EVERY_S = 1.0  # a job writes its steps at most once a second (reporting_to)


@dataclass(frozen=True)
class SimJob:
    """A job as the scheduler reads it (``GraphJob``), and how it really runs: ``true_s`` in
    all, the first ``startup_s`` of them before its first step; ``profile`` (share of its
    stepping time, share of its steps) points of a piecewise-linear curve, or () for a job
    that reports no steps (an evaluation)."""

    key: str
    stage: str
    work: int
    prior_s_per_unit: float
    cost_group: str
    true_s: float
    needs: tuple[str, ...] = ()
    startup_s: float = 0.0
    profile: tuple[tuple[float, float], ...] = ()

    @property
    def label(self) -> str:
        return self.key

    def steps_at(self, elapsed: float) -> int | None:
        """The steps its last report says after ``elapsed`` seconds (None: no report yet). As
        ``reporting_to`` does, it writes its first step at once, then once a second."""
        if not self.profile or elapsed < self.startup_s:
            return None
        reported = self.startup_s + REPORT_EVERY_S * math.floor(
            (elapsed - self.startup_s) / REPORT_EVERY_S)
        x = min((reported - self.startup_s) / (self.true_s - self.startup_s), 1.0)
        points = ((0.0, 0.0), *self.profile, (1.0, 1.0))
        for (x0, y0), (x1, y1) in itertools.pairwise(points):
            if x <= x1:
                share = y0 + (y1 - y0) * (x - x0) / (x1 - x0)
                return max(int(share * self.work), 1)
        return self.work


class SimBackend:
    """Runs each job for its ``true_s`` on the fake clock. ``wait_any`` moves the clock to the
    next job's end, or by ``timeout`` (the progress line's poll) if that comes first."""

    def __init__(self, clock: FakeClock, slots: int) -> None:
        self.clock, self.slots = clock, slots
        self.started: dict[str, float] = {}
        self.jobs: dict[str, SimJob] = {}

    def submit(self, function, job: SimJob) -> str:
        self.started[job.key] = self.clock.now
        self.jobs[job.key] = job
        return job.key

    def end_of(self, key: str) -> float:
        return self.started[key] + self.jobs[key].true_s

    def wait_any(self, handles, timeout=None):
        first = min(handles, key=lambda h: (self.end_of(h), h))
        if timeout is not None and self.end_of(first) > self.clock.now + timeout:
            self.clock.now += timeout
            return []
        self.clock.now = max(self.clock.now, self.end_of(first))
        return [(first, None)]

    def progress_of(self, job: SimJob) -> tuple[int, int] | None:
        if job.key not in self.started:
            return None
        done = job.steps_at(self.clock.now - self.started[job.key])
        return None if done is None else (done, job.work)


class Screen(io.StringIO):
    """The progress line's stream: every redraw's fake time, ETA shown and jobs done."""

    def __init__(self, clock: FakeClock) -> None:
        super().__init__()
        self.clock = clock
        self.draws: list[tuple[float, float, int]] = []

    def write(self, text: str) -> int:
        found = re.search(r": (\d+)/\d+ jobs .*ETA +(\d+)s\]", text)
        if found:
            self.draws.append((self.clock.now, float(found[2]), int(found[1])))
        return super().write(text)


# ------------------------------------------------------------------ the simulated studies

# Stage: (work units, its true cost over its prior (rl/contest.py's) on this simulated machine,
# start-up seconds before the first step report, step profile). The expert's first half is the
# random warm-up at a sixth of the cost of its SAC half; the learners pause to evaluate at a
# third and two thirds of their steps.
STAGES = {
    "expert": (10_000, 1.3, 6.0, ((0.15, 0.5),)),
    "dataset": (200, 0.8, 1.0, ()),
    "maicql": (3000, 0.7, 5.0, ((0.3, 0.33), (0.36, 0.33), (0.66, 0.66), (0.72, 0.66))),
    "bc": (3000, 1.5, 3.0, ((0.2, 0.33), (0.4, 0.33), (0.6, 0.66), (0.8, 0.66))),
    "iql": (3000, 0.9, 5.0, ((0.3, 0.33), (0.4, 0.33), (0.6, 0.66), (0.7, 0.66))),
    "gail": (25_000, 1.2, 7.0, ((0.1, 0.2), (0.5, 0.55))),
}
# Method: (the stage it needs, its true cost an episode over its prior's). The priors are the
# registry's for each scenario (MethodSpec.prior_seconds_per_episode), as the study's are.
METHODS = {
    "MAICQL": ("maicql", 1.4), "MAISAC": ("expert", 1.2), "BC": ("bc", 0.8),
    "IQL": ("iql", 1.2), "GAIL": ("gail", 1.3), "LNS plan": ("", 1.1),
    "greedy controller": ("", 0.7), "random": ("", 0.6), "bound": ("", 1.5),
}
EPISODES = 11  # 10 and a recorded one


def study_graph(scenarios: tuple[str, ...], scale: dict[str, float],
                slow: tuple[str, str] | None, flat_priors: bool = False,
                seeds: tuple[int, ...] = (0, 1, 2)) -> list[SimJob]:
    """The study's jobs, upstream first; ``scale``: a stage's steps over the quick preset's
    (the hard preset's expert and GAIL train 4x and 1.6x longer, on 40 episodes), ``slow``:
    the (method, scenario) whose evaluations take 10x their prior. ``flat_priors``: every
    scenario's evaluations get the quick study's prior (``prior_s_per_episode``, as before
    the priors followed the scenario), while they still cost what the scenario's says."""
    jobs = []
    for s_index, scenario in enumerate(scenarios):
        config = load_scenario(scenario)
        for seed in seeds:
            jitter = 1.0 + 0.08 * ((3 * seed + 5 * s_index) % 5 - 2)  # 0.84-1.16, per job
            made = {}
            for stage, (work, ratio, startup, profile) in STAGES.items():
                work = int(work * scale.get(stage, 1.0))
                prior = get_stage(stage).prior_s_per_unit
                needs = () if stage == "expert" else (
                    (made["expert"],) if stage == "dataset" else (made["dataset"],))
                key = f"{stage}-{scenario}-{seed}"
                true_s = max(work * prior * ratio * jitter, 2 * startup)
                jobs.append(SimJob(key, stage, work, prior, stage, true_s, needs, startup,
                                   profile))
                made[stage] = key
            for method, (stage, ratio) in METHODS.items():
                spec = get_method(method)
                cost = spec.prior_seconds_per_episode(config) * ratio * jitter
                cost *= 10.0 if (method, scenario) == slow else 1.0
                prior = spec.prior_s_per_episode if flat_priors else (
                    spec.prior_seconds_per_episode(config))
                jobs.append(SimJob(f"evaluate {method}-{scenario}-{seed}", "evaluate",
                                   EPISODES, prior, f"evaluate {method} / {scenario}",
                                   EPISODES * cost, (made[stage],) if stage else ()))
    return jobs


QUICK = dict(scenarios=("calm", "turbulent"), scale={}, slow=("bound", "turbulent"))
HARD = dict(scenarios=("rush", "fleet"), scale={"expert": 4.0, "dataset": 0.2, "gail": 1.6},
            slow=("bound", "fleet"))
# The hard study: the quick study's priors on every scenario, so the LNS plan on
# fleet (24 s an episode against its prior's 2.7) is the evaluation 10x its prior.
HARD_FLAT = dict(HARD, slow=None, flat_priors=True)
STUDIES = {"quick": QUICK, "hard": HARD, "hard, flat priors": HARD_FLAT}


@dataclass
class Run:
    name: str
    draws: list[tuple[float, float, int]]  # (time, ETA shown, jobs done) of every redraw
    end: float  # when the last job ended
    jobs: int


def simulate(name: str, slots: int = 2) -> Run:
    """The study ``name`` of STUDIES on a simulated machine of ``slots`` cores."""
    jobs = study_graph(**STUDIES[name])
    clock = FakeClock()
    backend = SimBackend(clock, slots)
    screen = Screen(clock)
    failed = run_graph(jobs, backend, lambda job: None, progress=True, clock=clock,
                       progress_of=backend.progress_of, stream=screen)
    assert failed == {}
    return Run(name, screen.draws, clock.now, len(jobs))


@pytest.fixture(scope="module", params=list(STUDIES))
def run(request) -> Run:
    return simulate(request.param)


# ------------------------------------------------------------------ what the line shows

def misses(run: Run, after_s: float) -> list[tuple[float, float, float]]:
    """(time, ETA shown, true remaining time) of each redraw from ``after_s`` on whose ETA is
    off by more than half the truth (in the last minute, where that is under 30 s: 30 s)."""
    return [(now, eta, run.end - now) for now, eta, _ in run.draws
            if now >= after_s and abs(eta - (run.end - now)) > max(0.5 * (run.end - now), 30.0)]


def test_every_eta_after_the_first_minute_is_within_half_of_the_true_remaining_time(run):
    assert run.end > 600.0  # a study of many minutes, as the presets are
    if run.name == "hard, flat priors":
        # The run: the plan's jobs on fleet cost 10x the quick study's prior, and no
        # model knows it before one of them has run a while; after two minutes what it has
        # taken bounds its group's cost from below.
        assert not misses(run, 120.0), misses(run, 120.0)[:5]
    else:
        assert not misses(run, 60.0), misses(run, 60.0)[:5]


def test_no_eta_of_zero_is_shown_while_a_job_is_left(run):
    for now, eta, done in run.draws:
        if done < run.jobs:
            assert eta >= 1.0, now
    assert run.draws[-1][1] == 0.0 and run.draws[-1][2] == run.jobs


def test_consecutive_etas_never_jump_more_than_the_bound(run):
    for (t0, eta0, _), (t1, eta1, done) in itertools.pairwise(run.draws):
        if done == run.jobs:
            continue  # the end shows 0 at once
        projected = max(eta0 - (t1 - t0), 0.0)
        # The line rounds to whole seconds: half a second either way.
        assert eta1 <= max(projected, ETA_FREE_S) * ETA_JUMP + 1.5, (t1, eta0, eta1)
        assert eta1 >= projected / ETA_JUMP - 1.0, (t1, eta0, eta1)


# ------------------------------------------------------------------ the parts, one by one

def test_a_first_report_of_a_few_steps_moves_the_remaining_time_little():
    clock = FakeClock()
    reports: dict[str, tuple[int, int]] = {}
    job = FakeJob("gail", "gail", 10_000, 0.01)  # 100 s expected
    schedule = Schedule([job], 2, clock, progress_of=lambda j: reports.get(j.key))
    schedule.start(job)
    clock.now = 10.0  # started up (imports, warm-up), then one step reported
    reports["gail"] = (1, 10_000)
    # The job's own rate alone would say 10 s × 9999 = 27 hours; weighted by its 0.01% done,
    # it adds at most about 10 s / TRUST_SHARE to the cost model's 90 s.
    assert 90.0 < schedule.remaining_s("gail") < 90.0 + 10.0 / 0.2
    clock.now = 40.0
    reports["gail"] = (2000, 10_000)  # a fifth done: its own rate rules
    assert schedule.remaining_s("gail") == pytest.approx(160.0)


def test_a_job_past_its_expected_cost_still_has_time_left():
    clock = FakeClock()
    reports: dict[str, tuple[int, int]] = {}
    first, second = FakeJob("plan-0", "plan", 10, 3.0), FakeJob("plan-1", "plan", 10, 3.0)
    schedule = Schedule([first, second], 1, clock, progress_of=lambda j: reports.get(j.key))
    schedule.start(first)
    clock.now = 90.0  # three times its 30 s prior, no report
    left = schedule.remaining_s("plan-0")
    assert left > 0 and left == pytest.approx(45.0)  # OVERRUN_SHARE of its elapsed time
    # The one still waiting costs at least what the running one has taken so far.
    assert schedule.remaining_s("plan-1") >= 90.0
    assert schedule.eta_s() >= 90.0 + left
    reports["plan-0"] = (10, 10)  # every step done, its files being written
    assert schedule.remaining_s("plan-0") == MIN_LEFT_S


def test_the_pace_leaves_out_a_job_far_off_its_prior():
    clock = FakeClock()
    jobs = [FakeJob("expert", "expert", 100, 1.0), FakeJob("plan", "plan", 10, 1.0),
            FakeJob("gail", "gail", 100, 1.0)]
    schedule = Schedule(jobs, 2, clock)
    schedule.start(jobs[0])
    schedule.start(jobs[1])
    clock.now = 100.0  # the plan 10x its prior: its prior misjudged it, not the machine
    schedule.end(jobs[1], None)
    assert schedule.pace() == 1.0
    assert schedule.seconds_per_unit(FakeJob("plan-2", "plan", 10, 1.0)) == 10.0  # measured
    clock.now = 120.0
    schedule.end(jobs[0], None)
    assert schedule.pace() == 1.2  # the expert alone
    assert schedule.seconds_per_unit(jobs[2]) == 1.2


def test_a_cheap_first_job_of_a_group_not_yet_measured_starts_first():
    clock = FakeClock()
    jobs = [FakeJob(f"expert-{i}", "expert", 100, 1.0) for i in range(3)]
    jobs += [FakeJob(f"bound-{i}", "bound", 10, 0.2) for i in range(3)]  # 2 s each
    jobs += [FakeJob(f"plan-{i}", "plan", 10, 3.0) for i in range(3)]  # 30 s: over 5% of the ETA
    schedule = Schedule(jobs, 2, clock)
    assert schedule.eta_s() == (300 + 6 + 90) / 2
    # One bound job measures its group for the ETA (one, not three), and the longest chain
    # takes the other slot; the plan's 30 s are no probe's.
    assert [job.key for job in schedule.next_jobs()] == ["bound-0", "expert-0"]


def test_the_line_moves_at_most_by_a_bounded_factor_between_redraws():
    clock = FakeClock()
    estimates = iter([100.0, 1000.0, 101.0, 3.0, 0.5, 0.0, 0.0])
    stream = io.StringIO()
    with Progress(3, "study", clock=clock, stream=stream, plain_every_s=0.0,
                  remaining=lambda: next(estimates)) as bar:  # first redraw: 100 as it is
        for _ in range(4):
            clock.now += POLL_S
            bar.refresh()
        clock.now += POLL_S
        bar.advance(3)
    shown = [float(x) for x in re.findall(r"ETA +(\d+)s", stream.getvalue())]
    # A one-poll outlier (1000) shows as 99 × 1.5; back to 101; down to 3 and 0.5 by the
    # factor each redraw; the end, 0, at once (the line that closes it is the same one, so it
    # is not written twice).
    assert shown == [100.0, 148.0, 101.0, 67.0, 44.0, 0.0]
    assert ETA_JUMP == 1.5


def test_below_a_few_seconds_the_line_may_grow_freely():
    bar = Progress(1, "study", clock=FakeClock(), enabled=False)
    bar._shown = (2.0, 0.0)
    assert bar.shown_eta(60.0, 1.0) == ETA_FREE_S * ETA_JUMP  # not (2 - 1) × 1.5
    assert bar.shown_eta(0.0, 1.0) == 0.0  # nothing left: 0 at once
    assert bar.shown_eta(None, 1.0) is None


def test_evaluation_priors_follow_the_scenarios_size():
    calm, rush, fleet = (load_scenario(name) for name in ("calm", "rush", "fleet"))
    plan, bound, learner = (get_method(name) for name in ("LNS plan", "bound", "MAICQL"))
    # The quick study's scenarios are the reference: their priors are as they were.
    for spec in (plan, bound, learner):
        assert spec.prior_seconds_per_episode(calm) == pytest.approx(spec.prior_s_per_episode)
        assert spec.prior_seconds_per_episode(load_scenario("turbulent")) == pytest.approx(
            spec.prior_s_per_episode)
    # The plan on fleet: 24 s an episode in the hard study's run, 2.7 s in the quick one's;
    # on rush 2.4 s against calm's 2.9 (one core's CPU seconds).
    assert 0.8 * 24.0 < plan.prior_seconds_per_episode(fleet) < 1.25 * 24.0
    assert 0.6 * 2.7 < plan.prior_seconds_per_episode(rush) < 2.7
    assert bound.prior_seconds_per_episode(fleet) > 3 * bound.prior_s_per_episode
    # A learner's episode: its AUVs' steps (rush a quarter of calm's, fleet 4 AUVs × 250).
    assert learner.prior_seconds_per_episode(rush) == pytest.approx(0.25 * 0.1)
    assert learner.prior_seconds_per_episode(fleet) == pytest.approx(0.5 * 0.1)
