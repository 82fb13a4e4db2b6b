"""Scenario configuration: typed, validated, loadable from TOML, overridable field by field.

A scenario is everything that defines one node-repair world: the region, the nodes (Eqs. 1-2),
the AUVs and their energy model (Eqs. 3-8), the ocean current, the reward weights (Eqs. 15-19)
and the net-profit factors (Eq. 10). Two presets ship with the package (``calm`` and
``turbulent``, in ``study/world/scenarios/``); any field can be overridden.

Every bad value fails at load with a single line that names the field and, for numbers, the
allowed range -- never deep inside a run. ``ConfigError`` carries that line.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import annotated_types
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

PRESET_DIR = Path(__file__).parent / "scenarios"
# The largest fleet. The kernels size every buffer from the config (nothing is fixed at 10);
# 16 is the scaling benchmark's largest N (benchmarks/scale.py), where an observation has
# 19 + 2·15 = 49 entries. Beyond that nothing has been measured.
MAX_AUVS = 16


class ConfigError(ValueError):
    """A configuration could not be loaded; the message is one line naming what is wrong."""


class StrictModel(BaseModel):
    # Unknown keys are errors (a typo must not silently fall back to a default), and a loaded
    # config is immutable so one object can be shared by every world that uses it. No number
    # may be NaN or infinite: either would run and write NaN into every metric.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)


class NodeConfig(StrictModel):
    """Sensor nodes: data storage, transmission, damage and repair (Eqs. 1-2, Sec. II-B)."""

    storage_max: float = Field(5000.0, gt=0, le=1e9, description="θ_max, data units")
    initial_backlog_max: float = Field(
        0.5, ge=0, le=1, description="initial backlog drawn from U[0, this]·θ_max"
    )
    arrival_rate_min: float = Field(3.0, ge=0, le=1e6, description="data arrivals, units/s")
    arrival_rate_max: float = Field(12.0, ge=0, le=1e6, description="data arrivals, units/s")
    transmission_rate_max: float = Field(15.0, gt=0, le=1e6, description="ℓ_max, units/s")
    damaged_fraction: float = Field(
        0.4, ge=0, le=1, description="fraction of nodes damaged at reset (at least one if > 0)"
    )
    failure_rate_per_s: float = Field(
        3e-4, ge=0, le=1, description="hazard of a healthy node failing during the episode, 1/s"
    )
    severity_min: float = Field(
        0.0, ge=0, le=1, description="a damaged node keeps U[min, max]·ℓ_max of its rate"
    )
    severity_max: float = Field(0.3, ge=0, le=1)
    epsilon: float = Field(50.0, gt=0, le=1e9, description="ε of Eq. 2, data units")
    epsilon_prime: float = Field(0.5, gt=0, le=1e6, description="ε' of Eq. 2, units/s")
    xi: float = Field(0.005, ge=0, le=1e3, description="ξ of Eq. 2, priority per metre")
    repair_radius_m: float = Field(6.0, gt=0, le=1000)
    repair_time_s: float = Field(20.0, ge=0, le=1e5)
    placement_margin_m: float = Field(10.0, ge=0, le=1e4, description="nodes keep off the border")

    @model_validator(mode="after")
    def _ordered_ranges(self) -> NodeConfig:
        if self.arrival_rate_min > self.arrival_rate_max:
            raise ValueError("nodes.arrival_rate_min must be <= nodes.arrival_rate_max")
        if self.severity_min > self.severity_max:
            raise ValueError("nodes.severity_min must be <= nodes.severity_max")
        return self


class AUVConfig(StrictModel):
    """AUV kinematics and safety."""

    action_mode: Literal["polar", "cartesian"] = Field(
        "polar",
        description="polar (the paper authors' public code, 360ZMEM/USV-AUV-colab): speed "
        "v_min + (a0+1)/2·(v_max − v_min), heading a1·π; cartesian: (a0, a1) is the commanded "
        "ground velocity / v_max, its norm clipped to 1 and mapped onto [v_min, v_max] "
        "(docs/model.md: why the default stays polar)",
    )
    action_frame: Literal["world", "target"] = Field(
        "world", description="the frame an action's direction is read in: 'world' (x east, "
        "y north) or 'target' (x towards the AUV's target node, the observation's "
        "target_direction; the world frame without a target): then 'straight at the target' "
        "is one constant action (docs/model.md, 'Thrift')")
    others_offsets: Literal["diagonal", "squashed"] = Field(
        "diagonal", description="how an AUV sees each other AUV (environment v3): 'diagonal', "
        "the offset / region diagonal (v1); 'squashed', the offset / (d + d_s) for a distance "
        "d, a vector of length d / (d + d_s): 0.33 at the collision distance, 0.5 at d_s, "
        "where the diagonal scale gives 0.02-0.04 (docs/model.md, 'Thrift')")
    idle: Literal["free", "hold"] = Field(
        "free", description="what an AUV without a target does (environment v4): 'free', its "
        "action commands it as always (v3); 'hold', it holds station, its action ignored, as "
        "while repairing: the paper's energy (Eq. 8) has an AUV only travel between fault nodes "
        "and hover at them (docs/model.md, 'Idle AUVs')")
    assignment: Literal["allocator", "scores"] = Field(
        "allocator", description="who decides which node each AUV goes to (environment v5): "
        "'allocator', the scenario's allocator each step from Eq. 2's priorities (v4); "
        "'scores', each AUV's action adds one score per candidate node it observes (the "
        "`auv.candidates` open nodes of highest Eq. 2 priority for it, its current target "
        "first) and the allocator turns the team's scores into an assignment that satisfies "
        "Eqs. 12-13 (docs/model.md, 'The learned assignment')")
    reassign: Literal["every_step", "when_free"] = Field(
        "every_step", description="under `auv.assignment = 'scores'`, when an AUV's scores may "
        "change its target (environment v6): 'every_step' (v5), or 'when_free', only when it "
        "has none (at the start, after its repair, or while none was open for it): an AUV on "
        "its way keeps its node, so its scores matter only where a choice is due "
        "(docs/model.md, 'The learned assignment')")
    candidates: int = Field(8, ge=1, le=32, description="K, the candidate nodes each AUV "
                            "observes and scores under `auv.assignment = 'scores'`")
    candidates_by: Literal["priority", "distance"] = Field(
        "priority", description="which open nodes fill the candidate rows after the current "
        "target: those of highest Eq. 2 priority for the AUV ('priority'), or the nearest "
        "('distance'; docs/model.md, 'The learned assignment')")
    speed_min_mps: float = Field(0.0, ge=0, le=20, description="slowest commanded ground speed")
    speed_max_mps: float = Field(2.0, gt=0, le=20, description="fastest commanded ground speed")
    thrust_limit_mps: float = Field(
        2.5, gt=0, le=20, description="cap on the through-water speed ‖u − V_c(x)‖"
    )
    collision_distance_m: float = Field(5.0, gt=0, le=1000)
    safety_distance_m: float = Field(10.0, gt=0, le=1000, description="d_s of Eq. 17")
    border_margin_m: float = Field(5.0, ge=0, le=1000, description="border flag distance")

    @model_validator(mode="after")
    def _ordered(self) -> AUVConfig:
        if self.speed_min_mps > self.speed_max_mps:
            raise ValueError("auv.speed_min_mps must be <= auv.speed_max_mps")
        if self.collision_distance_m > self.safety_distance_m:
            raise ValueError("auv.collision_distance_m must be <= auv.safety_distance_m")
        if self.assignment == "scores" and self.action_frame != "target":
            # The scores pick the target at the start of the step, after the observation:
            # only a motion read relative to that target means the same whichever one wins.
            raise ValueError("auv.assignment = 'scores' needs auv.action_frame = 'target'")
        return self


class EnergyConfig(StrictModel):
    """Hydrodynamic drag energy (Eqs. 3-8); REMUS-100-class defaults (docs/model.md)."""

    water_density: float = Field(1025.0, gt=0, le=2000, description="ρ_s, kg/m³")
    drag_coefficient: float = Field(0.42, gt=0, le=10,
                                    description="S_a of Eqs. 3-4, the resistance coefficient")
    frontal_area_m2: float = Field(0.0284, gt=0, le=100,
                                   description="Ψ_d of Eqs. 3-4, the front area")
    efficiency: float = Field(0.5, gt=0, le=1,
                              description="ϑ of Eq. 5 = ζ of Eq. 7, electrical conversion")
    hotel_power_w: float = Field(0.0, ge=0, le=1e5, description="constant on-board load")
    drag_law: Literal["physical", "paper_literal"] = Field(
        "physical",
        description="physical: P = ½ρC_dS‖v‖³/η; paper_literal: Eqs. 5/7 as printed, ∝ ‖v‖⁴",
    )


class VortexConfig(StrictModel):
    """One Lamb-Oseen vortex (docs/model.md, "The ocean")."""

    x_m: float = Field(ge=-1e5, le=1e5)
    y_m: float = Field(ge=-1e5, le=1e5)
    circulation_m2ps: float = Field(ge=-1e5, le=1e5, description="Γ, positive anticlockwise")
    # 1 mm at least: the field divides by ϱ², which underflows to 0 below about 1e-154 m.
    core_radius_m: float = Field(ge=1e-3, le=1e5, description="ϱ")


class CurrentConfig(StrictModel):
    """Ocean current: a uniform background plus superposed Lamb-Oseen vortices."""

    background_mps: tuple[float, float] = (0.0, 0.0)
    vortices: tuple[VortexConfig, ...] = ()


class RewardConfig(StrictModel):
    """Weights and normalisation of the reward terms R1-R4 (Eqs. 15-19)."""

    energy_weight: float = Field(2.0, ge=0, le=1e6, description="Eq. 15 (the paper's 2)")
    repair_weight: float = Field(5.0, ge=0, le=1e6, description="Eq. 16 (the paper's 5)")
    collision_weight: float = Field(2.0, ge=0, le=1e6, description="Eq. 17 (the paper's 2)")
    priority_weight: float = Field(1.0, ge=0, le=1e6, description="Eq. 18 (the paper's 1)")
    energy_scale_j: float = Field(
        100.0, gt=0, le=1e9, description="R1 uses energy / this (≈ one cruise step at 2 m/s)"
    )
    priority_offset_m: float = Field(1.0, gt=0, le=1e4, description="o of Eq. 18")
    priority_radius_m: float = Field(30.0, gt=0, le=1e5, description="d_r of Eq. 18")
    repair_term: Literal["level", "increment"] = Field(
        "level", description="R2 from the repair rate μ(t) itself, or from its change this step"
    )


class ProfitConfig(StrictModel):
    """Contribution factors of the net profit (Eq. 10)."""

    delta: float = Field(100.0, ge=0, le=1e9, description="δ, per unit of repair rate")
    sigma: float = Field(5.0, ge=0, le=1e9, description="σ, per collision")
    omega_per_kj: float = Field(0.1, ge=0, le=1e9, description="ω, per kJ of energy")


class ScenarioConfig(StrictModel):
    """One node-repair world. Lengths in metres, times in seconds, energy in joules."""

    name: str = "custom"
    description: str = ""
    n_auvs: int = Field(2, ge=1, le=MAX_AUVS, description="N")
    n_nodes: int = Field(30, ge=1, le=500, description="M")
    width_m: float = Field(200.0, ge=10, le=1e5)
    height_m: float = Field(200.0, ge=10, le=1e5)
    dt_s: float = Field(1.0, gt=0, le=60)
    max_steps: int = Field(1000, ge=1, le=1_000_000)
    allocator: str = Field(
        "greedy",
        description="target allocation of Eqs. 12-13: greedy (compiled, default), exact "
        "(scipy), or one a contestant registers (the solvers package: ortools, cpsat, "
        "cvxpy-lp, cvxpy-milp)",
    )
    nodes: NodeConfig = NodeConfig()
    auv: AUVConfig = AUVConfig()
    energy: EnergyConfig = EnergyConfig()
    current: CurrentConfig = CurrentConfig()
    reward: RewardConfig = RewardConfig()
    profit: ProfitConfig = ProfitConfig()

    @field_validator("allocator")
    @classmethod
    def _registered_allocator(cls, name: str) -> str:
        # The world's own allocators need no lookup; another name loads the contestants.
        from study.world.allocation import allocator_names, get_allocator

        try:
            get_allocator(name)
        except KeyError:
            known = ", ".join(allocator_names())
            raise ValueError(f"not a registered allocator (known: {known})") from None
        return name

    @model_validator(mode="after")
    def _fits_region(self) -> ScenarioConfig:
        margin = self.nodes.placement_margin_m
        if 2 * margin >= min(self.width_m, self.height_m):
            raise ValueError("nodes.placement_margin_m leaves no room for nodes in the region")
        return self

    @property
    def diagonal_m(self) -> float:
        return math.hypot(self.width_m, self.height_m)

    @property
    def n_damaged_at_reset(self) -> int:
        fraction = self.nodes.damaged_fraction
        if fraction == 0:
            return 0
        return min(self.n_nodes, max(1, round(fraction * self.n_nodes)))


# --------------------------------------------------------------------------------------------
# Loading


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def read_toml(path: Path, kind: str = "scenario", hint: str = "") -> dict[str, Any]:
    """A TOML file's contents; a one-line ``ConfigError`` naming the file (a ``kind`` file;
    ``hint`` is added when there is no such file) for anything that is not readable TOML."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {kind} file{hint}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a {kind} file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read it ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text, so not a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML: {err}") from None


def deep_merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``update`` laid over ``base``: tables merge key by key, anything else replaces."""
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(dict(merged[key]), value)
        else:
            merged[key] = value
    return merged


def _nest(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Turn ``{"nodes.repair_time_s": 5}`` or ``{"nodes__repair_time_s": 5}`` into nested dicts."""
    nested: dict[str, Any] = {}
    for key, value in overrides.items():
        parts = key.replace("__", ".").split(".")
        nested = deep_merge(nested, _build_nested(parts, value))
    return nested


def _build_nested(parts: list[str], value: Any) -> dict[str, Any]:
    if len(parts) == 1:
        return {parts[0]: value}
    return {parts[0]: _build_nested(parts[1:], value)}


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds, directly or as the items of a tuple (the vortices)."""
    for candidate in (annotation, *(getattr(annotation, "__args__", ()) or ())):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def field_range(metadata: list[Any]) -> tuple[Any, bool, Any, bool]:
    """(low, low excluded, high, high excluded) of a field's annotated_types constraints;
    None where there is no bound."""
    low = high = None
    open_low = open_high = False
    for item in metadata:
        if isinstance(item, annotated_types.Ge):
            low, open_low = item.ge, False
        elif isinstance(item, annotated_types.Gt):
            low, open_low = item.gt, True
        elif isinstance(item, annotated_types.Le):
            high, open_high = item.le, False
        elif isinstance(item, annotated_types.Lt):
            high, open_high = item.lt, True
    return low, open_low, high, open_high


def _constraint_text(model: type[BaseModel], loc: tuple[str | int, ...]) -> str:
    """Describe the allowed range of the field at ``loc``, e.g. ``1 <= n_auvs <= 16``
    (``MAX_AUVS``)."""
    current: Any = model
    field = None
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return ""
        if not isinstance(part, str) or part not in current.model_fields:
            return ""
        field = current.model_fields[part]
        current = _nested_model(field.annotation) or field.annotation
    if field is None:
        return ""
    low, open_low, high, open_high = field_range(field.metadata)
    low_op, high_op = ("<" if open_low else "<="), ("<" if open_high else "<=")
    name = str(loc[-1])
    if low is not None and high is not None:
        return f"allowed range {low} {low_op} {name} {high_op} {high}"
    if low is not None:
        return f"allowed range {name} {'>=' if low_op == '<=' else '>'} {low}"
    if high is not None:
        return f"allowed range {name} {high_op} {high}"
    return ""


def validation_error_line(err: ValidationError, source: str, model: type[BaseModel]) -> str:
    """The first problem of a validation error as one line naming the field."""
    first = err.errors()[0]
    loc = tuple(first["loc"])
    field = ".".join(str(p) for p in loc) or "(config)"
    kind = first["type"]
    if kind == "extra_forbidden":
        parent = loc[:-1]
        allowed = _allowed_keys(model, parent)
        return f"{source}: unknown key '{field}' (allowed keys: {', '.join(allowed)})"
    message = first["msg"].removeprefix("Value error, ")
    if not loc:
        return f"{source}: {message}"
    value = first.get("input")
    shown = f" = {value!r}" if not isinstance(value, (dict, list)) else ""
    allowed = _constraint_text(model, loc)
    suffix = f" ({allowed})" if allowed else ""
    return f"{source}: {field}{shown}: {message}{suffix}"


def _allowed_keys(model: type[BaseModel], loc: tuple[str | int, ...]) -> list[str]:
    current: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        field = current.model_fields.get(part)
        if field is None:
            return []
        current = _nested_model(field.annotation)
        if current is None:
            return []
    return sorted(current.model_fields)


# Settings added after runs were keyed, left out of a study job's key at the value that
# changes nothing (the behaviour before they existed), so those runs keep their keys; any
# other value is in the key. Dotted paths into ScenarioConfig.
# (The candidates' count and order change nothing in the allocator mode; in the scores mode
# they are keyed whenever they differ from these values: a new default needs a new entry.)
KEYED_ONLY_IF_CHANGED: dict[str, object] = {"auv.others_offsets": "diagonal",
                                             "auv.idle": "free",
                                             "auv.assignment": "allocator",
                                             "auv.candidates": 8,
                                             "auv.candidates_by": "priority",
                                             "auv.reassign": "every_step"}


def scenario_key_dict(config: ScenarioConfig) -> dict[str, Any]:
    """The scenario as a study job's key reads it: ``model_dump(mode="json")`` without the
    entries of ``KEYED_ONLY_IF_CHANGED`` that hold their unchanged value."""
    data = config.model_dump(mode="json")
    for path, unchanged in KEYED_ONLY_IF_CHANGED.items():
        *parents, leaf = path.split(".")
        section = data
        for name in parents:
            section = section[name]
        if section.get(leaf) == unchanged:
            del section[leaf]
    return data


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario") -> ScenarioConfig:
    """Validate a plain mapping as a scenario; raise ``ConfigError`` with one line on failure."""
    try:
        return ScenarioConfig.model_validate(dict(data))
    except ValidationError as err:
        raise ConfigError(validation_error_line(err, source, ScenarioConfig)) from None


def load_scenario(
    scenario: str | Path | ScenarioConfig = "calm", **overrides: Any
) -> ScenarioConfig:
    """Load a scenario from a preset name, a TOML path or a config object, then apply overrides.

    Overrides are field names (``n_auvs=3``), nested mappings (``energy={"efficiency": 0.6}``)
    or dotted/double-underscore paths (``**{"nodes.repair_time_s": 5}``, ``nodes__xi=0.01``).
    """
    if isinstance(scenario, ScenarioConfig):
        base = scenario.model_dump()
        source = scenario.name
    else:
        text = str(scenario)
        if text in preset_names():
            path = PRESET_DIR / f"{text}.toml"
        elif text.endswith(".toml") or Path(text).exists():
            path = Path(text)
        else:
            raise ConfigError(
                f"unknown scenario '{text}': give a preset ({', '.join(preset_names())}) "
                "or a path to a .toml file"
            )
        base = read_toml(path)
        source = str(path) if path.parent != PRESET_DIR else text
    merged = deep_merge(base, _nest(overrides)) if overrides else base
    return scenario_from_dict(merged, source)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse a CLI ``key=value`` override; the value is read as TOML (numbers, strings, lists)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like key=value")
    key, raw = (part.strip() for part in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word such as exact or paper_literal
    return key, value


def scenario_to_toml(config: ScenarioConfig) -> str:
    """Write a config back as TOML (used to store the config beside every output)."""
    return to_toml(config.model_dump(mode="json"))


def to_toml(data: Mapping[str, Any]) -> str:
    """``data`` as TOML that ``tomllib`` reads back equal to it: a key such as ``"auv.idle"``
    stays one quoted key (not a nested table), and every string and key is escaped."""
    # One-line strings: tomli-w writes a multi-line string's "\r\n" as "\n" (and TOML lets a
    # reader normalise its newlines), so the file would not say exactly what ran.
    return tomli_w.dumps(data, multiline_strings=False)
