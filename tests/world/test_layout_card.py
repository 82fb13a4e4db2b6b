"""The observation layout has one source (``study.world.core.OBSERVATION_SLOTS``): the layout
covers the vector slot by slot, and the environment cards say what it says."""

import re

import pytest

from study.world import env, gym_env
from study.world.config import MAX_AUVS, ScenarioConfig
from study.world.core import OBSERVATION_SLOTS, ObservationLayout


def _indices(where: slice | int, stop: int) -> list[int]:
    if isinstance(where, slice):
        return list(range(where.start, stop if where.stop is None else where.stop))
    return [where]


@pytest.mark.parametrize("n_auvs", [1, 2, 5])
def test_the_slots_cover_the_vector_once_each_in_order(n_auvs):
    layout = ObservationLayout(n_auvs)
    covered = [i for _, where, _ in layout.slots() for i in _indices(where, layout.size)]
    assert covered == list(range(layout.size))
    assert layout.size == sum(width for _, width, _ in OBSERVATION_SLOTS) + 2 * (n_auvs - 1)
    # Every slot is an attribute of the layout under its own name.
    assert [name for name, _, _ in layout.slots()] == [
        *(name for name, _, _ in OBSERVATION_SLOTS), "others_start"]


def _card_rows() -> list[tuple[str, str]]:
    """(index, slot) of each row of the observation table in the environment card."""
    doc = env.__doc__
    table = doc[doc.index("**Observation**"):doc.index("**Target allocation.**")]
    return re.findall(r"^\| ``\[([0-9:]+)\]`` +\| ``(\w+)`` +\|", table, flags=re.MULTILINE)


def _written(where: slice | int) -> str:
    if isinstance(where, slice):
        return f"{where.start}:" if where.stop is None else f"{where.start}:{where.stop}"
    return str(where)


def test_the_environment_card_table_is_the_layout():
    expected = [(_written(where), name) for name, where, _ in ObservationLayout.slots()]
    assert _card_rows() == expected


@pytest.mark.parametrize("module", [env, gym_env])
def test_the_cards_give_the_observation_size_of_the_layout(module):
    sizes = re.findall(r"\((\d+) \+ 2\(N−1\),\)", module.__doc__)
    assert sizes and {int(size) for size in sizes} == {ObservationLayout.others_start}


def test_the_card_gives_the_largest_fleet_of_the_config():
    assert f"(N = ``n_auvs``, 1-{MAX_AUVS} = ``MAX_AUVS``; default 2)" in env.__doc__
    assert ScenarioConfig().n_auvs == 2
