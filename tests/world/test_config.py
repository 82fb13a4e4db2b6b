import tomllib

import pytest

from study.world.config import (
    MAX_AUVS,
    ConfigError,
    ScenarioConfig,
    load_scenario,
    parse_override,
    preset_names,
    scenario_from_dict,
    scenario_to_toml,
)


def test_both_presets_ship_and_load():
    assert {"calm", "turbulent"} <= set(preset_names())
    calm, turbulent = load_scenario("calm"), load_scenario("turbulent")
    assert calm.current.vortices == ()
    assert len(turbulent.current.vortices) == 4
    # Defaults from the paper authors' public code (360ZMEM/USV-AUV-colab, env.py).
    for cfg in (calm, turbulent):
        assert (cfg.width_m, cfg.height_m, cfg.n_nodes, cfg.n_auvs) == (200, 200, 30, 2)
        assert (cfg.dt_s, cfg.max_steps) == (1.0, 1000)


@pytest.mark.parametrize("name", preset_names())
def test_preset_round_trips_through_toml(name):
    config = load_scenario(name)
    again = scenario_from_dict(tomllib.loads(scenario_to_toml(config)))
    assert again == config


def test_overrides_in_every_form():
    config = load_scenario(
        "turbulent",
        n_auvs=4,
        energy={"drag_law": "paper_literal"},
        nodes__repair_time_s=7.0,
        **{"reward.repair_term": "increment"},
    )
    assert config.n_auvs == 4
    assert config.energy.drag_law == "paper_literal"
    assert config.energy.efficiency == 0.5  # a sibling keeps its preset value
    assert config.nodes.repair_time_s == 7.0
    assert config.reward.repair_term == "increment"
    assert len(config.current.vortices) == 4


def test_config_object_passes_through_with_overrides():
    base = load_scenario("calm")
    assert load_scenario(base) == base
    assert load_scenario(base, n_nodes=100).n_nodes == 100


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({"n_auvs": 17}, "n_auvs = 17: Input should be less than or equal to 16 "
                         "(allowed range 1 <= n_auvs <= 16)"),
        ({"n_auvs": 0}, "allowed range 1 <= n_auvs <= 16"),
        ({"n_nodes": 501}, "allowed range 1 <= n_nodes <= 500"),
        ({"energy__efficiency": 1.5}, "energy.efficiency = 1.5"),
        ({"energy__efficiency": 0}, "allowed range 0 < efficiency <= 1"),
        ({"dt_s": -1}, "dt_s = -1"),
        ({"nodes": {"typo_field": 1}}, "unknown key 'nodes.typo_field' (allowed keys:"),
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"allocator": "magic"},
         "allocator = 'magic': not a registered allocator (known: cpsat, cvxpy-lp, cvxpy-milp, "
             "exact, greedy, ortools)"),
        ({"energy__drag_law": "cubic"}, "energy.drag_law = 'cubic'"),
        ({"energy__drag_law": "seed_literal"},  # paper_literal's name before 0.2.0
         "energy.drag_law = 'seed_literal': Input should be 'physical' or 'paper_literal'"),
        ({"n_auvs": "two"}, "n_auvs = 'two': Input should be a valid integer"),
        ({"auv__speed_min_mps": 3.0}, "speed_min_mps must be <= auv.speed_max_mps"),
        ({"nodes__severity_min": 0.9}, "severity_min must be <= nodes.severity_max"),
        ({"auv__collision_distance_m": 20.0}, "collision_distance_m must be <="),
        ({"nodes__placement_margin_m": 150.0}, "leaves no room"),
        ({"current": {"vortices": [{"x_m": 1.0, "y_m": 2.0, "circulation_m2ps": 5.0}]}},
         "current.vortices.0.core_radius_m: Field required"),
    ],
)
def test_bad_values_name_the_field_in_one_line(overrides, expected):
    with pytest.raises(ConfigError) as info:
        load_scenario("calm", **overrides)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("calm: ")
    assert expected in message


def test_the_largest_fleet_loads_and_one_more_auv_is_refused_in_one_line():
    from study.world.env import parallel_env

    assert load_scenario("calm", n_auvs=MAX_AUVS).n_auvs == MAX_AUVS == 16
    expected = (f"calm: n_auvs = {MAX_AUVS + 1}: Input should be less than or equal to "
                f"{MAX_AUVS} (allowed range 1 <= n_auvs <= {MAX_AUVS})")
    for make in (load_scenario, parallel_env):
        with pytest.raises(ConfigError) as info:
            make("calm", n_auvs=MAX_AUVS + 1)
        assert str(info.value) == expected


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("n_auvs = = 3\n")
    with pytest.raises(ConfigError, match=r"broken.toml: invalid TOML"):
        load_scenario(broken)
    with pytest.raises(ConfigError, match="unknown scenario 'stormy'"):
        load_scenario("stormy")
    bad_value = tmp_path / "bad.toml"
    bad_value.write_text("n_auvs = 17\n")
    with pytest.raises(ConfigError, match=r"bad.toml: n_auvs = 17"):
        load_scenario(bad_value)


def test_config_is_immutable():
    config = load_scenario("calm")
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen-instance error
        config.n_auvs = 3  # type: ignore[misc]


def test_parse_override_reads_toml_values():
    assert parse_override("n_auvs=4") == ("n_auvs", 4)
    assert parse_override("nodes.xi = 0.01") == ("nodes.xi", 0.01)
    assert parse_override("allocator=exact") == ("allocator", "exact")
    assert parse_override("current.background_mps=[0.1, 0.0]") == (
        "current.background_mps", [0.1, 0.0])
    with pytest.raises(ConfigError, match="key=value"):
        parse_override("n_auvs")


def test_damaged_count_follows_the_fraction():
    assert ScenarioConfig(n_nodes=30).n_damaged_at_reset == 12
    assert ScenarioConfig(n_nodes=1).n_damaged_at_reset == 1
    assert ScenarioConfig(nodes={"damaged_fraction": 0.0}).n_damaged_at_reset == 0
