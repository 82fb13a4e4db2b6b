"""Property tests: the TOML written beside every run reads back as exactly the config that ran.

Every scenario and study config the loaders accept, with any text in its free-text fields (the
names, the description) and override keys that need quoting (``"auv.idle"``), comes back
equal through ``to_toml`` and ``tomllib``; so does any plain nested table."""

from __future__ import annotations

import functools
import string
import tomllib
import typing
from typing import Any

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from rl.dataset import MIXTURES
from study.pipeline import DATASET_STAGE, StudyConfig, load_study
from study.world.allocation import allocator_names
from study.world.config import (
    ScenarioConfig,
    field_range,
    preset_names,
    scenario_from_dict,
    scenario_to_toml,
    to_toml,
)
from study.world.registry import method_names
from study.world.rewards.designed import designed_reward_names, get_designed_reward

# Deterministic (the same examples every run) and many: the faults were single characters.
ROUND_TRIP = settings(max_examples=1000, deadline=None, derandomize=True)

# Text that a TOML file can hold: anything but surrogates (UTF-8 cannot encode them), with the
# characters that broke the old writer drawn often.
AWKWARD = "\n\r\t\"'\\\x00\x01\x08\x0c\x1b\x7f é€😀 .=[]{}#,"
free_text = st.one_of(st.text(), st.text(alphabet=st.sampled_from(AWKWARD)))

# The scenario fields that are not free text, though typed ``str``.
NAMED_FROM = {"allocator": allocator_names()}

# (table, low field, high field) that a scenario's model validators keep ordered.
ORDERED_PAIRS = (("nodes", "arrival_rate_min", "arrival_rate_max"),
                 ("nodes", "severity_min", "severity_max"),
                 ("auv", "speed_min_mps", "speed_max_mps"),
                 ("auv", "collision_distance_m", "safety_distance_m"))


def _numbers(annotation: Any, field: FieldInfo | None) -> st.SearchStrategy[Any]:
    low, open_low, high, open_high = field_range(field.metadata if field else [])
    if annotation is int:
        return st.integers(None if low is None else low + open_low,
                           None if high is None else high - open_high)
    return st.floats(low, high, exclude_min=open_low and low is not None,
                     exclude_max=open_high and high is not None,
                     allow_nan=False, allow_infinity=False)


def _values(name: str, annotation: Any, field: FieldInfo | None = None) -> st.SearchStrategy[Any]:
    """Values of one field as a TOML file would give them (tuples as lists)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return model_tables(annotation)
    if typing.get_origin(annotation) is typing.Literal:
        return st.sampled_from(typing.get_args(annotation))
    if typing.get_origin(annotation) is tuple:
        item, *rest = typing.get_args(annotation)
        if rest == [Ellipsis]:
            return st.lists(_values(name, item), max_size=4)
        return st.tuples(*(_values(name, a) for a in typing.get_args(annotation))).map(list)
    if annotation is str:
        return st.sampled_from(NAMED_FROM[name]) if name in NAMED_FROM else free_text
    return _numbers(annotation, field)


def model_tables(model: type[BaseModel]) -> st.SearchStrategy[dict[str, Any]]:
    """Tables ``model`` validates field by field: required fields always, the others or not."""
    fields = {name: _values(name, field.annotation, field)
              for name, field in model.model_fields.items()}
    required = {name for name, field in model.model_fields.items() if field.is_required()}
    return st.fixed_dictionaries({n: s for n, s in fields.items() if n in required},
                                 optional={n: s for n, s in fields.items() if n not in required})


def _consistent(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` changed as little as it takes to pass the scenario's cross-field checks."""
    defaults = ScenarioConfig().model_dump(mode="json")
    for table, low, high in ORDERED_PAIRS:
        section = data.get(table, {})
        if low in section or high in section:
            pair = [section.get(k, defaults[table][k]) for k in (low, high)]
            data[table] = {**section, low: min(pair), high: max(pair)}
    auv = data.get("auv", {})
    if auv.get("assignment") == "scores":
        data["auv"] = {**auv, "action_frame": "target"}
    room = min(data.get("width_m", defaults["width_m"]),
               data.get("height_m", defaults["height_m"])) / 2
    nodes = data.get("nodes", {})
    if nodes.get("placement_margin_m", defaults["nodes"]["placement_margin_m"]) >= room:
        data["nodes"] = {**nodes, "placement_margin_m": room / 2}
    return data


scenario_tables = model_tables(ScenarioConfig).map(_consistent)


@ROUND_TRIP
@given(scenario_tables)
@example({"name": "two\nlines", "description": 'a "quoted" \\ tab\t, bell\x07 and del\x7f'})
@example({"name": "\r\n", "description": "unicode: é € 😀 \u2028"})
def test_every_scenario_reads_back_as_itself(data: dict[str, Any]) -> None:
    config = scenario_from_dict(data)  # the fix-ups make every drawn table one it accepts
    text = scenario_to_toml(config)
    assert tomllib.loads(text) == config.model_dump(mode="json")
    assert scenario_from_dict(tomllib.loads(text)) == config


# Override keys in each spelling the loader takes, dotted ones needing quotes in TOML.
override_values = {"description": free_text, "name": free_text,
                   "nodes.repair_time_s": st.floats(0, 1e5),
                   "auv.idle": st.sampled_from(["free", "hold"]),
                   "current.background_mps": st.lists(st.floats(-10, 10), min_size=2,
                                                      max_size=2)}


def _spelled(path: str, value: Any) -> st.SearchStrategy[dict[str, Any]]:
    table, dot, leaf = path.rpartition(".")
    if not dot:
        return st.just({path: value})
    return st.sampled_from([{path: value}, {f"{table}__{leaf}": value},
                            {table: {leaf: value}}])


@st.composite
def overrides(draw: st.DrawFn) -> dict[str, Any]:
    chosen: dict[str, Any] = {}
    for path, values in override_values.items():
        if draw(st.booleans()):
            chosen.update(draw(_spelled(path, draw(values))))
    return chosen


@functools.cache
def _quick_stages() -> dict[str, Any]:
    return load_study("quick").stages


def _sub_tables(table: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    """Any part of a (valid) settings table, key by key."""
    return st.fixed_dictionaries({}, optional={
        k: _sub_tables(v) if isinstance(v, dict) else st.just(v) for k, v in table.items()})


SCORES = {"auv.assignment": "scores", "auv.action_frame": "target"}
# their check refuses the allocator mode
NEEDS_SCORES = {"nearest-node controller", "nearest-node controller (exact allocator)"}


ALNUM = string.ascii_letters + string.digits
study_names = st.builds(str.__add__, st.sampled_from(ALNUM),  # what names a folder
                        st.text(alphabet=ALNUM + "_.-", max_size=99))


@st.composite
def study_fields(draw: st.DrawFn) -> dict[str, Any]:
    """Fields ``load_study`` accepts (a scenario must allow every method: the scores mode
    comes with the controller that needs it)."""
    scores = draw(st.booleans())
    methods = [m for m in method_names() if scores or m not in NEEDS_SCORES]
    mixtures = draw(st.lists(st.sampled_from(list(MIXTURES)), unique=True, max_size=3))
    stages = draw(_sub_tables(_quick_stages()))
    if mixtures:  # the ladder replaces the dataset stage's one mixture
        stages.get(DATASET_STAGE, {}).pop("mixture", None)
    episodes = draw(st.integers(1, 100_000))
    return {
        "name": draw(study_names),
        "scenarios": draw(st.lists(st.sampled_from(preset_names()), min_size=1, unique=True)),
        "methods": draw(st.lists(st.sampled_from(methods), min_size=1, unique=True)),
        "seeds": draw(st.lists(st.integers(0, 2**31 - 1), min_size=1, max_size=5, unique=True)),
        "episodes": episodes,
        "episode_set": draw(st.sampled_from(["test", "validation"])),
        "recorded_episodes": draw(st.integers(0, min(100, episodes))),
        "overrides": {**draw(overrides()), **(SCORES if scores else {})},
        "stages": stages,
        "mixtures": mixtures,
        # The built-in rewards: a test elsewhere registers an untrusted one ("sneaky"), which
        # load_study rightly refuses.
        "reward": draw(st.sampled_from([name for name in designed_reward_names()
                                        if get_designed_reward(name).trusted])),
    }


@ROUND_TRIP
@given(fields=study_fields())
def test_every_study_reads_back_as_itself(fields: dict[str, Any],
                                         tmp_path_factory: pytest.TempPathFactory) -> None:
    config = load_study(**fields)
    text = to_toml(config.model_dump(mode="json"))
    assert tomllib.loads(text) == config.model_dump(mode="json")
    path = tmp_path_factory.getbasetemp() / "study.toml"  # session-wide: one file, rewritten
    path.write_text(text, encoding="utf-8")
    assert load_study(path) == config


def test_a_dotted_override_key_stays_one_key() -> None:
    config = StudyConfig(overrides={"auv.idle": "hold"})
    text = to_toml(config.model_dump(mode="json"))
    assert '"auv.idle" = "hold"' in text
    assert tomllib.loads(text)["overrides"] == {"auv.idle": "hold"}


scalars = st.one_of(free_text, st.integers(-2**63, 2**63 - 1), st.booleans(),
                    st.floats(allow_nan=False))  # NaN is not equal to itself
plain_tables = st.recursive(
    st.dictionaries(free_text, scalars, max_size=4),
    lambda tables: st.dictionaries(
        free_text, st.one_of(scalars, tables, st.lists(st.one_of(scalars, tables), max_size=4)),
        max_size=4),
    max_leaves=20)


@ROUND_TRIP
@given(plain_tables)
@example({"a key with spaces": {"auv.idle": "x\ny", "": [1, 2.5, True, "\x00"]}})
def test_any_plain_table_reads_back_as_itself(data: dict[str, Any]) -> None:
    assert tomllib.loads(to_toml(data)) == data
