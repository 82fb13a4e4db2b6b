"""Fakes the scheduler's tests share: a clock that moves only when told, and a job with the
fields of ``study.executors.GraphJob``."""

from __future__ import annotations

from dataclasses import dataclass


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@dataclass(frozen=True)
class FakeJob:
    key: str
    stage: str
    work: int
    prior_s_per_unit: float
    needs: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return self.key

    @property
    def cost_group(self) -> str:
        return self.stage
