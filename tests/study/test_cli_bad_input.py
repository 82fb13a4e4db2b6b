"""Every bad input of ``python -m study`` gives one line ``error: ...``, exit status 2, no
traceback, and writes nothing: one row per case (docs/usage.md's promise, kept from regressing)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from study.cli import main

NOT_UTF8 = b"\xff\xfe\x00 not text \x80\x81"


def _inputs(tmp: Path) -> dict[str, str]:
    """The files a case refers to, made before the run (and so not counted as its output)."""
    folder = tmp / "a-folder"
    folder.mkdir()
    binary = tmp / "binary.toml"
    binary.write_bytes(NOT_UTF8)
    plain = tmp / "a-file"
    plain.write_text("x")
    log = tmp / "binary.jsonl"
    log.write_bytes(NOT_UTF8)
    unchecked = tmp / "generated-reward"
    unchecked.mkdir()
    source = "import os\n\n\ndef reward(state):\n    return os.getcwd()\n"
    from study.world.rewards import DesignedReward
    from study.world.rewards.designed import DESIGNED_REWARD_FILE

    reward = DesignedReward("sneaky", source, "calls the os module", "test", trusted=False)
    (unchecked / DESIGNED_REWARD_FILE).write_text(json.dumps(
        {"name": reward.name, "source": reward.source, "description": reward.description,
         "origin": reward.origin, "sha256": reward.sha256}))
    bad_reward_study = tmp / "bad-reward.toml"
    bad_reward_study.write_text(f'name = "x"\nmethods = ["random"]\nreward = "{unchecked}"\n')
    ladder = tmp / "ladder.toml"
    ladder.write_text('name = "x"\nmethods = ["BC"]\nmixtures = ["expert", "golden"]\n')
    big_bound = tmp / "big-bound.toml"
    big_bound.write_text('name = "x"\nmethods = ["bound"]\n\n[overrides]\nn_auvs = 10\n'
                         'n_nodes = 500\n')
    bad_base = tmp / "bad-base.toml"
    bad_base.write_text('base = "quik"\nname = "x"\n')
    return {"FOLDER": str(folder), "BINARY": str(binary), "FILE": str(plain), "LOG": str(log),
            "BADREWARD": str(bad_reward_study), "LADDER": str(ladder),
            "BIGBOUND": str(big_bound), "BADBASE": str(bad_base)}


OUT = ["--runs", "{TMP}/runs", "--out", "{TMP}/reports"]
CASES = [
    # scenario and study files that are not files, or not text
    (["run", "--scenario", "{FOLDER}", "--out", "{TMP}/o"], "is a folder"),
    (["run", "--scenario", "{BINARY}", "--out", "{TMP}/o"], "not UTF-8"),
    (["study", "--config", "{FOLDER}", *OUT], "is a folder"),
    (["study", "--config", "{BINARY}", *OUT], "not UTF-8"),
    (["scenario", "--scenario", "{BINARY}"], "not UTF-8"),
    # output locations that cannot be written
    (["run", "--method", "random", "--episodes", "1", "--out", "{FILE}"], "is a file"),
    (["run", "--method", "random", "--episodes", "1", "--out", "{FILE}/below"], "is a file"),
    (["study", "--preset", "smoke", "--runs", "{FILE}", "--out", "{TMP}/reports"], "is a file"),
    (["study", "--preset", "smoke", "--runs", "{TMP}/runs", "--out", "{FILE}"], "is a file"),
    # the report written over the runs it is read from (issue 25)
    (["study", "--preset", "smoke", "--runs", "{TMP}/x", "--out", "{TMP}/x"],
     "would share a folder"),
    (["study", "--preset", "smoke", "--runs", "{TMP}/x", "--out", "{TMP}/x/smoke"],
     "would share a folder"),
    (["report", "--name", "smoke", "--runs", "{TMP}/x", "--out", "{TMP}/x"],
     "would share a folder"),
    # numbers out of range
    (["run", "--method", "random", "--seed", "-1"], "--seed"),
    (["run", "--method", "random", "--episodes", "0"], "--episodes"),
    (["study", "--preset", "smoke", "--seeds=-1", *OUT], "seeds"),
    (["study", "--preset", "smoke", "--seeds", "0,x", *OUT], "--seeds"),
    (["study", "--preset", "smoke", "--episodes", "0", *OUT], "episodes"),
    (["run", "--set", "current.background_mps=[nan, 0]"], "background_mps"),
    (["run", "--set", "current.background_mps=[inf, 0]"], "background_mps"),
    # issue 25: a vortex core that divides by zero, episodes without end, a bound without end
    (["run", "--set", "current.vortices=[{x_m=0, y_m=0, circulation_m2ps=1, "
      "core_radius_m=1e-200}]"], "core_radius_m"),
    (["run", "--method", "random", "--episodes", "1000000000"],
     "--episodes must be an integer from 1 to 100000"),
    (["run", "--method", "bound", "--set", "n_auvs=10", "--set", "n_nodes=500"],
     "method 'bound': scenario 'calm' gives an LP of 402010 arcs"),
    (["study", "--config", "{BIGBOUND}", *OUT], "method 'bound': scenario 'calm' gives an LP"),
    # names that become paths
    (["study", "--preset", "smoke", "--name", "n" * 300, *OUT], "more than 100"),
    (["study", "--preset", "smoke", "--name", "../escape", *OUT], "names a folder"),
    (["report", "--name", "../../escape", *OUT], "names a folder"),
    (["report", "--name", "never-ran", *OUT], "no study manifest"),
    # the executor, checked before the manifest is written
    (["study", "--preset", "smoke", "--workers", "0", *OUT], "--workers"),
    (["study", "--preset", "smoke", "--executor", "bogus", *OUT], "--executor"),
    (["study", "--preset", "smoke", "--address", "ray://x:1", *OUT], "--address"),
    # methods, mixtures, rewards
    (["study", "--preset", "smoke", "--methods", "MAICQL,bogus", *OUT], "bogus"),
    (["study", "--config", "{LADDER}", *OUT], "unknown mixture 'golden'"),
    (["study", "--config", "{BADBASE}", *OUT], "base = 'quik': must name a study preset"),
    (["study", "--config", "{BADREWARD}", *OUT], "reward ="),
    (["run", "--method", "MAICQL"], "needs the outputs"),
    (["design-reward", "--replay", "{LOG}", "--out", "{TMP}/designed"], "not UTF-8"),
]


@pytest.mark.parametrize(("argv", "expected"), CASES,
                         ids=[f"{i}-{'-'.join(a[:1])}" for i, (a, _) in enumerate(CASES)])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, expected):
    names = _inputs(tmp_path)
    before = {p for p in tmp_path.rglob("*")}
    args = [a.replace("{TMP}", str(tmp_path)) for a in argv]
    for key, value in names.items():
        args = [a.replace("{" + key + "}", value) for a in args]
    status = main(args)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert expected in lines[0], lines[0]
    assert "Traceback" not in err
    assert {p for p in tmp_path.rglob("*")} == before  # nothing written


def test_a_read_only_job_folder_with_a_changed_output_is_one_line(tmp_path, capsys,
                                                                   monkeypatch):
    """Issue 25: a finished job's output changed, and its folder cannot be cleared (read-only;
    simulated, since root may write anywhere): one line naming the job, exit 2, no traceback."""
    import shutil

    args = ["study", "--preset", "smoke", "--name", "tiny", "--methods", "random",
            "--scenarios", "calm", "--seeds", "0", "--executor", "serial", "--quiet",
            "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "reports")]
    assert main(args) == 0
    (episodes,) = (tmp_path / "runs" / "tiny" / "evaluate").glob("*/episodes.csv")
    episodes.write_text("altered\n")

    def read_only(path, *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(shutil, "rmtree", read_only)
    capsys.readouterr()
    status = main(args)
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith("error: evaluate random / calm / seed 0: its outputs in "), err
    assert "cannot be cleared to run it again (Permission denied)" in err
    assert episodes.read_text() == "altered\n"
