"""Typed, validated configuration of the learners: one pydantic model per kind of run, whose
fields state each setting's default, range and meaning once.

The models: ``ExpertConfig`` (a MAISAC run) with its ``SACConfig``, here; the offline learners'
``MAICQLConfig``, ``IQLConfig``, ``BCConfig`` and the train-offline run's ``OfflineConfig``
beside their code. Everything else reads them: ``python -m rl``'s options are generated from
the fields (``rl.cli_options``), a run's config.json and the study's stage settings are
validated by the same models (``check_settings``), and ``allowed_values`` puts a field's range
into words for the one-line errors, '<name> must be <allowed values>, got <value>'.

``Bounds``, ``check_hidden`` and ``read_json_object`` check values by hand (``rl.gail``'s
settings still use the first two).
"""

from __future__ import annotations

import copy
import json
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

import annotated_types
from pydantic import Field, StrictFloat, StrictInt, ValidationError
from pydantic.fields import FieldInfo

from rl.device import Device, device_field
from study.world.config import (
    MAX_AUVS,
    ConfigError,
    StrictModel,
    field_range,
    validation_error_line,
)

MAX_SEED = 2**31 - 1  # every command's --seed is in 0..MAX_SEED
# SB3 seeds AUV j's SAC with seed·1000 + j, and NumPy's global generator takes seeds below 2^32.
MAX_EXPERT_SEED = (2**32 - MAX_AUVS) // 1000
MAX_LAYER_WIDTH = 4096
MAX_LAYERS = 16

# The kinds of value a setting takes (with StrictModel, no NaN or infinity ever passes).
Integer = StrictInt  # an integer: True and 3.0 are refused, not read as 1 and 3
# A finite number. An integer stays an integer (not 1 → 1.0), so that a run's config.json
# records a setting as it was given.
Number = StrictInt | StrictFloat
LayerWidth = Annotated[StrictInt, Field(ge=1, le=MAX_LAYER_WIDTH)]
Hidden = tuple[LayerWidth, ...]
Precision = Literal["fp32", "bf16"]


def hidden_field(default: tuple[int, ...] = (256, 256)) -> Any:
    """The ``hidden`` field of every learner: layer sizes, 1 to ``MAX_LAYERS`` of them."""
    return Field(default, min_length=1, max_length=MAX_LAYERS, description="hidden layer sizes")


def precision_field() -> Any:
    return Field("fp32", description="fp32, or bf16 (matmuls under CPU autocast, optimiser "
                 "state in fp32; fast only on a CPU with avx512_bf16 or amx_bf16, emulated "
                 "and many times slower elsewhere)")


Model = TypeVar("Model", bound="ConfigModel")


class ConfigModel(StrictModel):
    """A learner's settings: frozen, unknown keys refused, no NaN or infinity."""

    def replace(self: Model, **changes: Any) -> Model:
        """A copy with ``changes``, validated like the original."""
        return type(self).model_validate({**self.model_dump(), **changes})


class CriticConfig(ConfigModel):
    """The settings of twin critics with soft target copies, which MAICQL and IQL share (the
    reference settings of CORL and d3rlpy for both)."""

    hidden: Hidden = hidden_field()
    gamma: Number = Field(0.99, gt=0, le=1, description="the discount γ")
    tau: Number = Field(0.005, gt=0, le=1, description="the soft target rate: Q̄ ← Q̄ + "
                        "rate·(Q − Q̄)")
    critic_lr: Number = Field(3e-4, gt=0, description="the critics' learning rate")


def field_of(model: type[StrictModel], name: str) -> Any:
    """A copy of ``model``'s field ``name`` (default, range and description), for a model that
    passes the setting on, so that it is stated once."""
    return copy.copy(model.model_fields[name])


# ------------------------------------------------------------------------------ words


def _flat_metadata(annotation: Any) -> tuple[Any, list[Any]]:
    """``Annotated[T, ...]`` → (T, its constraints, FieldInfos opened)."""
    if get_origin(annotation) is not Annotated:
        return annotation, []
    base, *extra = get_args(annotation)
    metadata: list[Any] = []
    for item in extra:
        metadata.extend(item.metadata if isinstance(item, FieldInfo) else [item])
    return base, metadata


def value_kind(annotation: Any) -> tuple[str, bool, Any]:
    """(kind, optional, detail) of a field's type: kind 'integer', 'number', 'choice' (detail:
    the choices), 'sizes' (detail: the item type), 'text' or 'other'."""
    annotation, _ = _flat_metadata(annotation)
    origin = get_origin(annotation)
    if origin is Union or origin is types.UnionType:
        members = [a for a in get_args(annotation) if a is not type(None)]
        optional = len(members) < len(get_args(annotation))
        bases = {_flat_metadata(a)[0] for a in members}
        if bases == {int}:
            return "integer", optional, None
        if bases <= {int, float}:
            return "number", optional, None
        if len(members) == 1:
            kind, _, detail = value_kind(members[0])
            return kind, optional, detail
        return "other", optional, None
    if origin is Literal:
        return "choice", False, get_args(annotation)
    if origin is tuple:
        return "sizes", False, get_args(annotation)[0]
    kinds = {int: "integer", float: "number", str: "text"}
    return kinds.get(annotation, "other"), False, None


def _number(value: Any) -> str:
    """A bound as one would write it: 1 for 1.0, 1000000 for 1e6, 0.0003 for 3e-4."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e16:
        return str(int(value))
    return str(value)


def _integers(metadata: list[Any], plural: bool = False) -> str:
    low, open_low, high, open_high = field_range(metadata)
    low = None if low is None else low + open_low
    high = None if high is None else high - open_high
    what = "integers" if plural else "an integer"
    if low is not None and high is not None:
        return f"{what} from {low} to {high}"
    if low is not None:
        return f"{what} >= {low}"
    return what if high is None else f"{what} <= {high}"


def _numbers(metadata: list[Any]) -> str:
    low, open_low, high, open_high = field_range(metadata)
    if low is not None and high is not None:
        return (f"a number in {'(' if open_low else '['}{_number(low)}, {_number(high)}"
                f"{')' if open_high else ']'}")
    if low is not None:
        return f"a finite number {'>' if open_low else '>='} {_number(low)}"
    if high is not None:
        return f"a finite number {'<' if open_high else '<='} {_number(high)}"
    return "a finite number"


def allowed_values(model: type[StrictModel], name: str, command_line: bool = False) -> str:
    """The values ``model``'s field ``name`` takes, in words ('an integer from 1 to 9', 'a
    number in (0, 1)', 'one of fp32, bf16'); ``command_line``: as an option's text."""
    field = model.model_fields[name]
    kind, optional, detail = value_kind(field.annotation)
    if kind == "integer":
        words = _integers(field.metadata)
    elif kind == "number":
        words = _numbers(field.metadata)
    elif kind == "choice":
        words = f"one of {', '.join(map(str, detail))}"
    elif kind == "sizes":
        _, item = _flat_metadata(detail)
        longest = field_range([annotated_types.Le(m.max_length) for m in field.metadata
                          if isinstance(m, annotated_types.MaxLen)])[2]
        if command_line:
            example = ",".join(map(str, field.default))
            return (f"comma-separated {_integers(item, plural=True)} (at most {longest} layers, "
                    f"e.g. {example})")
        words = f"a list of {longest} or fewer {_integers(item, plural=True)}"
    elif kind == "text":
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        words = str(extra.get("allowed", "a string"))
    else:
        words = f"a valid {name}"
    return f"{words} or null" if optional and not command_line else words


# ------------------------------------------------------------------------------ checking


def check_settings(model: type[Model], data: Mapping[str, Any], source: str,
                   prefix: str | None = None) -> Model:
    """``data`` validated as ``model``; else ``ConfigError`` with one line: '<source>: unknown
    key ...' or '<prefix><field> must be <allowed values>, got <value>' (``prefix``: by
    default '<source>: ')."""
    prefix = f"{source}: " if prefix is None else prefix
    unknown = sorted(set(data) - set(model.model_fields))
    if unknown:
        raise ConfigError(f"{source}: unknown key '{unknown[0]}' (allowed keys: "
                          f"{', '.join(model.model_fields)})")
    try:
        return model.model_validate(dict(data))
    except ValidationError as err:
        name = str(err.errors()[0]["loc"][0])
        raise ConfigError(f"{prefix}{name} must be {allowed_values(model, name)}, got "
                          f"{data.get(name)!r}") from None


def parse_setting(model: type[StrictModel], name: str, text: str) -> Any:
    """The value of ``model``'s field ``name`` written ``text`` (on the command line), checked
    by the model; ``ValueError`` 'must be <allowed values>, got '<text>'' if it is not one."""
    kind, _, _ = value_kind(model.model_fields[name].annotation)
    try:
        if kind == "integer":
            value: Any = int(text)
        elif kind == "number":
            value = float(text)
        elif kind == "sizes":
            value = tuple(int(part) for part in text.split(","))
        else:
            value = text
        model.model_validate({name: value})
    except ValueError as err:  # pydantic's ValidationError is one
        errors = err.errors() if isinstance(err, ValidationError) else [{"loc": (name,)}]
        if any(e["loc"][:1] == (name,) for e in errors):
            raise ValueError(f"must be {allowed_values(model, name, True)}, got "
                             f"{text!r}") from None
    return value


def read_json_object(path: Path, what: str = "a settings file") -> dict[str, Any]:
    """The JSON object in ``path``; ``ConfigError`` with one line naming the file if it is
    missing, not a file, not UTF-8, not JSON or not an object."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: {'is not a file' if path.exists() else 'missing'} "
                          f"(expected {what})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text (expected {what})") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON ({err.msg} at line {err.lineno}); "
                          f"expected {what}") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read it ({err.strerror})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: holds a JSON {type(data).__name__}, expected {what} "
                          "(a JSON object)")
    return data


class SACConfig(StrictModel):
    """One AUV's SAC (Stable-Baselines3). Defaults: SB3's SAC defaults and the CQL reference
    settings of CORL and d3rlpy: 2×256 networks, batch 256, γ 0.99, τ 0.005, lr 3e-4,
    automatic entropy with target −|A|."""

    learning_rate: float = Field(3e-4, gt=0, le=1.0, description="Adam's learning rate (actor, "
                                 "critics and entropy temperature)")
    buffer_size: int = Field(200_000, ge=1_000, le=10_000_000,
                             description="transitions kept per agent (all worlds together)")
    learning_starts: int = Field(5_000, ge=0, description="joint transitions of random actions "
                                 "before learning starts")
    batch_size: int = Field(256, ge=1, le=65_536, description="transitions per gradient step")
    tau: float = Field(0.005, gt=0, le=1, description="soft target rate")
    gamma: float = Field(0.99, gt=0, le=1, description="SAC's discount")
    gradient_steps: int = Field(1, ge=1, le=1_000,
                                description="gradient steps per agent per batched step")
    hidden: Hidden = hidden_field()
    ent_coef: Annotated[str, Field(pattern=r"^auto(_[0-9.eE+-]+)?$")] | Annotated[
        float, Field(gt=0)] = Field("auto", description="'auto' (learned, SB3's 'auto_0.1' "
                                    "sets its start) or a fixed float > 0")


class ExpertConfig(StrictModel):
    """A MAISAC training run: independent SAC learners, one per AUV, in one environment."""

    scenario: str = Field("turbulent", description="a preset name or a TOML file")
    overrides: dict[str, Any] = Field(default_factory=dict,
                                      description="scenario overrides, e.g. {'max_steps': 200}")
    steps: int = Field(200_000, ge=1, description="joint environment transitions in all (all "
                       "worlds together)")
    seed: int = Field(0, ge=0, le=MAX_EXPERT_SEED, description="SB3 seeds AUV j's SAC with "
                      "seed·1000 + j, which NumPy needs below 2^32")
    n_worlds: int = Field(4, ge=1, le=4096, description="worlds stepped side by side")
    checkpoint_every: int = Field(20_000, ge=1, description="joint transitions between "
                                  "checkpoints")
    eval_episodes: int = Field(10, ge=1, le=10_000, description="deterministic evaluation "
                               "episodes at the end")
    warmup: Literal["random", "greedy"] = Field(
        "random", description="actions before learning starts: uniform random, or the scripted "
        "greedy controller plus Gaussian noise (a demonstration warm start of the buffers)")
    warmup_noise: float = Field(0.2, ge=0, le=2, description="noise std of the greedy warm-up")
    warmup_cruise_mps: float | None = Field(
        None, gt=0, le=20, description="the greedy warm-up's cruise speed, m/s (default: the "
        "scenario's fastest; slower demonstrates Eq. 10's cheaper approach, energy per metre "
        "growing as the speed squared)")
    reward_scale: float = Field(1.0, gt=0, le=1e6, description="rewards are multiplied by "
                                "this before they enter the replay buffers (curves and "
                                "evaluations keep the true rewards)")
    approach_shaping: float = Field(
        0.0, ge=0, le=1e3, description="potential-based shaping of the buffer rewards, "
        "γΦ(s') − Φ(s) with Φ = −this × the distance (m) to the AUV's target (0: off); it "
        "leaves the optimal policy unchanged (curves and evaluations keep the true rewards)")
    time_limit: Literal["bootstrap", "terminal"] = Field(
        "bootstrap", description="an episode cut by the time limit: 'bootstrap' (SB3's "
        "TimeLimit.truncated, the target bootstraps through it) or 'terminal' (a true end, "
        "right when the time left is observed, as here: what is not repaired by then is lost)")
    sac: SACConfig = Field(default_factory=SACConfig)
    device: Device = device_field()


def load_expert_config(source: str = "expert config", **fields: Any) -> ExpertConfig:
    """Validate fields as an ``ExpertConfig``; one-line ``ConfigError`` naming the field."""
    try:
        return ExpertConfig.model_validate(fields)
    except ValidationError as err:
        raise ConfigError(validation_error_line(err, source, ExpertConfig)) from None
