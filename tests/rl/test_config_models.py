"""One config system: the learners' settings are pydantic models whose fields state each
default, range and description once; the command line, a run's config.json and the study's
stage settings all read them."""

from __future__ import annotations

import argparse
import json
import math

import pytest
from pydantic import ValidationError

from rl.__main__ import _parser
from rl.bc import BCConfig
from rl.cli_options import _shown
from rl.config import ExpertConfig, SACConfig, allowed_values, check_settings, parse_setting
from rl.iql import IQLConfig
from rl.maicql import MAICQLConfig
from rl.offline import LEARNER_SETTINGS, LEARNERS, OfflineConfig, check_offline_settings
from study.world.config import ConfigError

# A run's config.json as the dataclass OfflineConfig wrote it (json.dumps(asdict(config),
# indent=2)), before the models: integers where the settings were integers.
OLD_CONFIG_JSON = """{
  "algo": "maicql",
  "steps": 3000,
  "seed": 2,
  "batch_size": 256,
  "hidden": [
    64,
    64
  ],
  "n_action_samples": 10,
  "precision": "fp32",
  "eval_every": 1000,
  "eval_episodes": 5,
  "checkpoint_every": 5000,
  "reward_scale": 0.01,
  "cql_weight": 10,
  "actor_lr": 0.0001,
  "cql_target_gap": null,
  "bc_weight": 0.4,
  "expectile": 0.7,
  "temperature": 3.0,
  "source": {
    "dataset": "runs/data.npz",
    "scenario": "calm",
    "dataset_checksum": "e201ead0"
  }
}"""


def test_an_old_config_json_loads_and_is_written_back_byte_for_byte():
    data = json.loads(OLD_CONFIG_JSON)
    config = check_settings(OfflineConfig, data, "config.json")
    # Written back the same, with the device that runs from before it was recorded ran with
    # (its default, auto: the CPU then) and BC's decision weight, which came later, at its
    # default (every transition alike).
    written = json.loads(json.dumps(config.model_dump()))
    assert written.pop("device") == "auto"
    assert written.pop("decision_weight") == 1.0
    assert json.dumps(written, indent=2) == OLD_CONFIG_JSON
    assert isinstance(config.cql_weight, int) and config.hidden == (64, 64)
    del data["source"]  # the resumed run's settings, as train-offline --resume reads them
    assert check_offline_settings(data, "config.json") == config.replace(source={})


def test_the_run_passes_on_its_learners_fields_unchanged():
    """OfflineConfig's learner settings are the learners' own fields (one default, range and
    description), and each learner gets exactly its own."""
    for algo, keys in LEARNER_SETTINGS.items():
        _, learner_config = LEARNERS[algo]
        for key in keys:
            ours, theirs = OfflineConfig.model_fields[key], learner_config.model_fields[key]
            assert (ours.annotation, ours.default, ours.description) == (
                theirs.annotation, theirs.default, theirs.description), key
            # (the type's Strict may stand twice in ours: restated with the annotation)
            assert set(map(repr, ours.metadata)) == set(map(repr, theirs.metadata)), key
    assert OfflineConfig().hidden == MAICQLConfig().hidden == IQLConfig().hidden == (
        BCConfig().hidden)


@pytest.mark.parametrize("model", [OfflineConfig, MAICQLConfig, IQLConfig, BCConfig])
def test_the_models_are_frozen_strict_and_finite(model):
    config = model()
    with pytest.raises(ValidationError):
        config.hidden = (8,)
    with pytest.raises(ValidationError, match="extra"):
        model(bogus=1)
    with pytest.raises(ValidationError):
        model(hidden=(True,))  # an integer setting takes no bool
    number = next(name for name in model.model_fields if name.endswith("lr")
                  or name == "learning_rate" or name == "reward_scale")
    for bad in (math.nan, math.inf, "1e-3", True):
        with pytest.raises(ValidationError):
            model(**{number: bad})


def test_integer_settings_refuse_floats_and_bools():
    for bad in (3.0, True, "3"):
        with pytest.raises(ConfigError, match="steps must be an integer >= 1"):
            check_settings(OfflineConfig, {"steps": bad}, "x")


def test_allowed_values_in_words():
    assert allowed_values(OfflineConfig, "steps") == "an integer >= 1"
    assert allowed_values(OfflineConfig, "seed") == "an integer from 0 to 2147483647"
    assert allowed_values(OfflineConfig, "expectile") == "a number in (0, 1)"
    assert allowed_values(OfflineConfig, "actor_lr") == "a finite number > 0"
    assert allowed_values(OfflineConfig, "cql_target_gap") == "a finite number or null"
    assert allowed_values(OfflineConfig, "cql_target_gap", True) == "a finite number"
    assert allowed_values(OfflineConfig, "algo") == "one of maicql, bc, iql"
    assert allowed_values(OfflineConfig, "hidden") == (
        "a list of 16 or fewer integers from 1 to 4096")
    assert allowed_values(SACConfig, "gamma") == "a number in (0, 1]"


def test_a_setting_read_from_the_command_line():
    assert parse_setting(OfflineConfig, "hidden", "32,16") == (32, 16)
    assert parse_setting(OfflineConfig, "cql_weight", "1") == 1.0
    assert parse_setting(ExpertConfig, "warmup", "greedy") == "greedy"
    with pytest.raises(ValueError, match=r"^must be an integer >= 0, got '-1'$"):
        parse_setting(OfflineConfig, "eval_every", "-1")


def _subcommand(name: str) -> argparse.ArgumentParser:
    action = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


@pytest.mark.parametrize(("command", "models"), [
    ("train-offline", (OfflineConfig,)),
    ("train-expert", (ExpertConfig, SACConfig)),
    ("train-gail", (ExpertConfig, SACConfig)),
])
def test_the_options_are_the_models_fields_with_their_defaults(command, models):
    """Each option of a setting is named after its field; its help is the field's
    description and shows the model's default; left out, it is None (the model decides)."""
    options = {a.dest: a for a in _subcommand(command)._actions}
    fields = {name: field for model in models for name, field in model.model_fields.items()
              if name in options}
    assert len(fields) >= (17 if command == "train-offline" else 14)
    for name, field in fields.items():
        action = options[name]
        assert f"--{name.replace('_', '-')}" == action.option_strings[0]
        assert action.default is None
        assert field.description and field.description.replace("%", "%%") in action.help
        default = field.get_default(call_default_factory=True)
        assert action.help.endswith(f"(default {_shown(default)})"), (name, action.help)


@pytest.mark.parametrize("command", ["train-expert", "train-gail"])
def test_n_worlds_has_one_option_name(command):
    assert _subcommand(command).parse_args(["--n-worlds", "5", "--out", "o"]).n_worlds == 5
    with pytest.raises(ConfigError, match="unrecognized arguments: --worlds 3"):
        _parser().parse_args([command, "--worlds", "3", "--out", "o"])


@pytest.mark.parametrize(("stage", "settings", "message"), [
    ("maicql", {"steps": 0}, "stages.maicql.steps must be an integer >= 1, got 0"),
    ("bc", {"hidden": [0]}, "stages.bc.hidden must be a list of 16 or fewer integers"),
    ("iql", {"stepz": 3}, "stages.iql.stepz: unknown setting (known: steps, batch_size"),
    ("iql", {"algo": "bc"}, "stages.iql.algo: unknown setting"),
    ("maicql", {"seed": 1}, "stages.maicql.seed: set by the study"),
])
def test_stage_settings_errors_name_the_stage_and_setting(stage, settings, message):
    from rl.contest import check_offline_stage_settings as check_stage

    with pytest.raises(ConfigError) as err:
        check_stage(settings, stage)
    assert str(err.value).startswith(message), str(err.value)
