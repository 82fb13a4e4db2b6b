"""The scheduler's cost model, ETA and order (study.executors.Schedule, run_graph) and a job's
step reports (study.world.progress.reporting_to), on a fake clock: nothing here waits or is
timed."""

from __future__ import annotations

import io

from study.executors import Schedule, run_graph
from study.world.progress import PLAIN_EVERY_S, Progress, read_progress, reporting_to
from tests.study.fakes import FakeClock, FakeJob


class SimulatedBackend:
    """Each job takes exactly its prior cost on the fake clock; ``wait_any`` moves the clock
    to the next job's end. ``stall``: the first waits time out, ``stall`` seconds each."""

    def __init__(self, clock: FakeClock, slots: int, stall: float = 0.0, stalls: int = 0):
        self.clock, self.slots = clock, slots
        self.ends: dict[str, float] = {}
        self.submitted: list[str] = []
        self.stall, self.stalls = stall, stalls

    def submit(self, function, job: FakeJob) -> str:
        self.submitted.append(job.key)
        self.ends[job.key] = self.clock.now + job.work * job.prior_s_per_unit
        return job.key

    def wait_any(self, handles, timeout=None):
        if self.stalls:
            self.stalls -= 1
            self.clock.now += self.stall
            return []
        first = min(handles, key=lambda h: (self.ends[h], h))
        self.clock.now = max(self.clock.now, self.ends.pop(first))
        return [(first, None)]


def study_graph() -> list[FakeJob]:
    """The issue's shape: per scenario expert → dataset → maicql, gail; and evaluations."""
    jobs = []
    for s in ("a", "b"):
        jobs += [FakeJob(f"expert-{s}", "expert", 100, 1.0),
                 FakeJob(f"dataset-{s}", "dataset", 10, 0.5, (f"expert-{s}",)),
                 FakeJob(f"gail-{s}", "gail", 100, 1.5, (f"dataset-{s}",)),
                 FakeJob(f"maicql-{s}", "maicql", 50, 2.0, (f"dataset-{s}",))]
    jobs += [FakeJob(f"evaluate-{i}", "evaluate", 10, 3.0) for i in range(3)]
    return jobs


def test_the_eta_at_the_start_comes_from_the_priors():
    clock = FakeClock()
    schedule = Schedule(study_graph(), 2, clock)
    # The longest chain: expert 100 + dataset 5 + gail 150 = 255 s; all work: 2·355 + 90 = 800
    # s over two slots = 400 s, which rules.
    assert schedule.chains()["expert-a"] == 255.0
    assert schedule.eta_s() == 400.0
    schedule = Schedule(study_graph(), 8, clock)
    assert schedule.eta_s() == 255.0  # enough slots: the longest chain rules


def test_a_measured_rate_replaces_its_stages_prior_and_sets_the_pace_of_the_others():
    clock = FakeClock()
    jobs = study_graph()
    schedule = Schedule(jobs, 2, clock)
    assert schedule.pace() == 1.0  # nothing measured: the priors as they are
    expert_a, expert_b = jobs[0], jobs[4]
    schedule.start(expert_a)
    clock.now = 50.0  # half its prior: 0.5 s a step
    schedule.end(expert_a, None)
    assert schedule.seconds_per_unit(expert_b) == 0.5
    assert schedule.remaining_s("expert-b") == 50.0
    # This machine runs at half the priors' time: gail's prior 1.5 s a step becomes 0.75.
    assert schedule.pace() == 0.5
    assert schedule.seconds_per_unit(jobs[2]) == 0.75
    failed = jobs[8]
    schedule.start(failed)
    clock.now = 60.0
    schedule.end(failed, "RuntimeError: no")  # a failure measures nothing
    assert schedule.pace() == 0.5 and schedule.seconds_per_unit(jobs[9]) == 1.5
    dataset_a = jobs[1]
    schedule.start(dataset_a)
    clock.now = 70.0  # 10 units in 10 s against a prior of 5 s
    schedule.end(dataset_a, None)
    assert schedule.seconds_per_unit(dataset_a) == 1.0  # its own stage: measured
    assert schedule.pace() == 60.0 / 105.0  # all finished seconds over all their priors'
    assert schedule.seconds_per_unit(jobs[3]) == 2.0 * 60.0 / 105.0


def test_a_running_job_that_reports_its_steps_is_estimated_from_them():
    clock = FakeClock()
    jobs = study_graph()
    reports = {}
    schedule = Schedule(jobs, 2, clock, progress_of=lambda job: reports.get(job.key))
    schedule.start(jobs[0])
    clock.now = 30.0
    assert schedule.remaining_s("expert-a") == 70.0  # no report: prior minus elapsed
    reports["expert-a"] = (20, 100)  # 20 steps in 30 s: 1.5 s a step, 80 steps left
    assert schedule.remaining_s("expert-a") == 120.0
    assert schedule.running_rows() == ["expert-a 20/100"]
    schedule.start(jobs[8])  # an evaluation: no steps to report, its seconds so far instead
    clock.now = 42.0
    assert schedule.running_rows() == ["expert-a 20/100", "evaluate-0 12s"]


def test_jobs_start_longest_remaining_chain_first():
    clock = FakeClock()
    backend = SimulatedBackend(clock, slots=2)
    failed = run_graph(study_graph(), backend, lambda job: None, progress=False, clock=clock)
    assert failed == {}
    # Experts first (longest chains), evaluations, short and independent, fill in last; each
    # dataset as soon as its expert is done, then its gail (chain 150) before its maicql (100).
    assert backend.submitted == [
        "expert-a", "expert-b", "dataset-a", "dataset-b", "gail-a", "gail-b", "maicql-a",
        "maicql-b", "evaluate-0", "evaluate-1", "evaluate-2"]
    # Both slots busy until the third evaluation (the ETA's lower bound was 400 s).
    assert clock.now == 415.0


def test_the_order_is_the_same_whatever_order_the_graph_lists_its_jobs_in():
    orders = []
    for jobs in (study_graph(), sorted(study_graph(), key=lambda j: (len(j.needs), j.key))):
        clock = FakeClock()
        backend = SimulatedBackend(clock, slots=2)
        run_graph(jobs, backend, lambda job: None, progress=False, clock=clock)
        orders.append(backend.submitted)
    assert orders[0] == orders[1]


def test_the_progress_line_has_an_eta_from_the_start_and_each_running_jobs_steps():
    clock = FakeClock()
    stream = io.StringIO()
    backend = SimulatedBackend(clock, slots=2, stall=10.0, stalls=1)
    reports = {"expert-a": (10, 100)}
    run_graph(study_graph(), backend, lambda job: None, progress=True, label="study x",
              clock=clock, progress_of=lambda job: reports.get(job.key), stream=stream)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("study x: 0/11 jobs [    0s elapsed, ETA   400s]")
    # After the stall: 10 of expert-a's 100 steps in 10 s, so 90 s left of it.
    assert lines[1].startswith("study x: 0/11 jobs [   10s elapsed, ETA ")
    assert "expert 0/2 · dataset 0/2" in lines[1]
    assert lines[1].endswith(" | expert-a 10/100, expert-b 10s")
    assert lines[-1].startswith("study x: 11/11 jobs [  415s elapsed, ETA     0s]")
    # Not a terminal: plain lines at most every 10 s (and the last), no control characters.
    assert all(c.isprintable() for line in lines for c in line)
    assert len(lines) <= 415 / PLAIN_EVERY_S + 2


def test_a_job_reports_its_steps_through_a_file_at_most_once_a_second(tmp_path):
    clock = FakeClock()
    path = tmp_path / "progress.json"
    with reporting_to(path, every_s=1.0, clock=clock):
        bar = Progress(10, "MAISAC", unit="step", enabled=False)
        bar.advance(2)
        assert read_progress(path) == (2, 10)
        bar.advance(3)  # within the second: not written
        assert read_progress(path) == (2, 10)
        clock.now = 1.0
        bar.advance(1)
        assert read_progress(path) == (6, 10)
        bar.advance(4)  # the last step is always written
        assert read_progress(path) == (10, 10)
    assert not path.exists()  # removed when the job ends
    Progress(10, "after", enabled=False).advance()  # outside: reports nowhere
    assert not path.exists()


def test_a_torn_or_missing_report_reads_as_none(tmp_path):
    path = tmp_path / "progress.json"
    assert read_progress(path) is None
    path.write_text('{"done": 3, "tot')
    assert read_progress(path) is None
