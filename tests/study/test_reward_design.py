"""LLM-aided reward design: the paper's reward, static checks, the sandbox, the HTTP client, replay
and the CLI's bad input. The design loop with training is in test_reward_design_training.py."""

from __future__ import annotations

import http.server
import json
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from study.cli import main as study_main
from study.reward_design.client import (
    ChatError,
    HTTPChatClient,
    ReplayChatClient,
    ReplayMismatch,
)
from study.reward_design.prompt import build_messages, extract_code
from study.world.config import load_scenario
from study.world.policies import GreedyController, RandomPolicy
from study.world.rewards.checks import CheckError, check_source
from study.world.rewards.designed import (
    PAPER_REWARD_SOURCE,
    DesignedReward,
    designed_reward_names,
    get_designed_reward,
    load_designed_reward,
)
from study.world.rewards.sandbox import SandboxedReward, SandboxError, SandboxLimits, run_trusted
from study.world.rewards.state import STATE_FIELD_NAMES, record_rollout

FAST = SandboxLimits(call_timeout_s=5.0, cpu_s=20.0, memory_mb=256)


def small_state(T: int = 6, N: int = 2) -> dict[str, np.ndarray]:
    """A real batch of transitions (greedy rollout of a small calm world), cut to T."""
    config = load_scenario("calm", n_auvs=N, n_nodes=6, max_steps=T)
    return record_rollout(config, GreedyController(config), [0]).state


# ------------------------------------------------------------------------------ the paper's reward


def test_seed_designed_reward_reproduces_the_builtin_reward(preset):
    # Three AUVs and a safety distance of 40 m make every term (R3 included) non-zero somewhere.
    config = load_scenario(preset, n_auvs=3, n_nodes=10, max_steps=300,
                           **{"auv.safety_distance_m": 40.0})
    rollouts = [record_rollout(config, GreedyController(config), [11, 12, 13]),
                record_rollout(config, RandomPolicy(5), [14, 15])]
    for term in rollouts[0].terms:
        assert any(np.any(r.terms[term] != 0) for r in rollouts), term
    seed = get_designed_reward("paper")
    with SandboxedReward(seed.source, FAST) as sandboxed:  # the same code, confined
        for rollout in rollouts:
            np.testing.assert_allclose(run_trusted(seed.source)(rollout.state), rollout.rewards,
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(sandboxed(rollout.state), rollout.rewards,
                                       rtol=1e-12, atol=1e-9)


def test_light_energy_reward_is_the_seed_reward_with_a_tenth_of_the_energy_weight():
    """It equals the simulator's reward under reward.energy_weight = 0.2, term for term."""
    config = load_scenario("turbulent", n_nodes=10, max_steps=200,
                           **{"reward.energy_weight": 0.2})
    rollout = record_rollout(config, GreedyController(config), [3, 4])
    light = get_designed_reward("paper-light-energy")
    assert light.trusted and light.source != get_designed_reward("paper").source
    np.testing.assert_allclose(run_trusted(light.source)(rollout.state), rollout.rewards,
                               rtol=1e-12, atol=1e-9)


def test_seed_reward_includes_the_terminal_level_bonus():
    config = load_scenario("calm", n_auvs=2, n_nodes=4, max_steps=400,
                           **{"nodes.failure_rate_per_s": 0.0})
    rollout = record_rollout(config, GreedyController(config), [3])
    assert rollout.state["terminated"][-1].all()  # the greedy team finished early
    assert rollout.state["steps_left"][-1, 0] > 0
    reward = run_trusted(PAPER_REWARD_SOURCE)(rollout.state)
    np.testing.assert_allclose(reward[-1], rollout.rewards[-1], rtol=1e-12)


def test_net_profit_steps_pays_eq_10_as_it_accrues_plus_r3_and_r4():
    """Without new failures the repair rate only rises, so the episode's sum of the reward,
    less the simulator's own R3 and R4, is 10 × Eq. 10 per AUV: δ·μ − ω·G_j − σ·C_j."""
    # A small region crowds the AUVs, so that R3 and collisions occur.
    config = load_scenario("turbulent", n_auvs=3, n_nodes=8, max_steps=300, width_m=60.0,
                           height_m=60.0, **{"nodes.failure_rate_per_s": 0.0,
                                             "auv.safety_distance_m": 40.0,
                                             "auv.collision_distance_m": 15.0})
    rollout = record_rollout(config, RandomPolicy(2), [5])
    greedy = record_rollout(config, GreedyController(config), [5])
    for run in (rollout, greedy):
        reward = run_trusted(get_designed_reward("net-profit-steps").source)(run.state)
        profit_part = (reward - run.terms["collision"] - run.terms["priority"]).sum(axis=0)
        state = run.state
        expected = 10.0 * (100.0 * state["repair_rate"][-1]
                           - 0.1 * state["energy_j"].sum(axis=0) / 1000.0
                           - 5.0 * state["new_collisions"].sum(axis=0))
        np.testing.assert_allclose(profit_part, expected, rtol=1e-9, atol=1e-9)
    assert greedy.state["repair_rate"][-1, 0] == 1.0  # the repairs were paid, not only energy
    assert (rollout.terms["collision"] != 0).any() and rollout.state["new_collisions"].any()


@pytest.mark.parametrize("factor", [5, 10, 15, 20])
def test_the_thrifty_rewards_price_only_the_energy_higher(factor):
    """net-profit-steps-energyK differs from net-profit-steps by (K − 1) × 10·ω per kJ alone."""
    state = small_state()
    state["energy_j"] = np.linspace(0.0, 500.0, state["energy_j"].size).reshape(
        state["energy_j"].shape)
    base = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    thrifty = run_trusted(get_designed_reward(f"net-profit-steps-energy{factor}").source)(state)
    np.testing.assert_allclose(thrifty - base,
                               -(factor - 1) * 10.0 * 0.1 * state["energy_j"] / 1000.0,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("factor", [10, 20])
def test_the_cruise_rewards_price_only_the_energy_above_a_1_mps_cruise_higher(factor):
    """net-profit-steps-cruiseK differs from net-profit-steps by (K − 1) × 10·ω per kJ of a
    step's energy above the knee, the energy of 1 m/s through still water (12.23 J at the
    default AUV: ½·1025·0.42·0.0284 / 0.5 W per (m/s)³, one 1 s step), and not at all below it."""
    from study.world.rewards.designed import cruise_step_energy_j

    knee = cruise_step_energy_j()
    assert knee == pytest.approx(0.5 * 1025 * 0.42 * 0.0284 / 0.5)
    state = small_state()
    state["energy_j"] = np.linspace(0.0, 100.0, state["energy_j"].size).reshape(
        state["energy_j"].shape)
    base = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    cruise = run_trusted(get_designed_reward(f"net-profit-steps-cruise{factor}").source)(state)
    above = np.maximum(state["energy_j"] - round(knee, 4), 0.0)
    assert (above == 0).any() and (above > 0).any()
    np.testing.assert_allclose(cruise - base, -(factor - 1) * 10.0 * 0.1 * above / 1000.0,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("name", "factor", "cruise_mps"),
                         [("speed10", 10, 1.0), ("speed20", 20, 1.0), ("speed40", 40, 1.0),
                          ("speed40-above1.25", 40, 1.25), ("speed40-above1.5", 40, 1.5)])
def test_the_speed_rewards_charge_only_ground_speed_above_the_cruise(name, factor, cruise_mps):
    """net-profit-steps-speedK differs from net-profit-steps by (K − 1) × 10·ω per kJ of the
    still-water energy of the ground speed above the cruise (1 m/s unless named), whatever
    the energy the step spent."""
    state = small_state()
    state["energy_j"] = np.full_like(state["energy_j"], 40.0)  # against a current, say
    state["speed_mps"] = np.linspace(0.0, 2.0, state["speed_mps"].size).reshape(
        state["speed_mps"].shape)
    base = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    speed = run_trusted(get_designed_reward(f"net-profit-steps-{name}").source)(state)
    excess_j = 12.2262 * np.maximum(state["speed_mps"] ** 3 - cruise_mps ** 3, 0.0)
    assert (excess_j == 0).any() and (excess_j > 0).any()
    np.testing.assert_allclose(speed - base, -(factor - 1) * 10.0 * 0.1 * excess_j / 1000.0,
                               rtol=1e-12, atol=1e-12)


def test_the_deadline_raises_the_knee_to_the_speed_the_time_left_asks():
    """net-profit-steps-speed40-deadline charges speed above max(1 m/s, the speed that covers
    the distance to the target with its 20 s repair to spare): far from the limit it is
    speed40; an AUV without a target (distance ∞) keeps the 1 m/s knee."""
    state = small_state()
    shape = state["speed_mps"].shape
    state["speed_mps"] = np.full(shape, 1.8)
    state["target_distance"] = np.full(shape, 100.0)
    state["target_distance"].flat[0] = np.inf
    base = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    source = get_designed_reward("net-profit-steps-speed40-deadline").source
    early = dict(state, steps_left=np.full(shape, 900.0))  # 100 m in 880 s: cruise
    np.testing.assert_allclose(run_trusted(source)(early), speed40_of(early),
                               rtol=1e-12, atol=1e-12)
    late = dict(state, steps_left=np.full(shape, 70.0))  # 100 m in 50 s: 2 m/s, free at 1.8
    charged = run_trusted(source)(late) - base
    assert charged.flat[0] == pytest.approx(-39 * 10.0 * 0.1 * 12.2262 * (1.8 ** 3 - 1) / 1000)
    np.testing.assert_allclose(charged.flat[1:], 0.0, atol=1e-12)
    hurried = dict(state, steps_left=np.full(shape, 120.0))  # 100 m in 100 s: knee 1 m/s
    np.testing.assert_allclose(run_trusted(source)(hurried), speed40_of(hurried),
                               rtol=1e-12, atol=1e-12)
    between = dict(state, steps_left=np.full(shape, 82.5))  # 100 m in 62.5 s: knee 1.6 m/s
    excess_j = 12.2262 * (1.8 ** 3 - 1.6 ** 3)
    charged = run_trusted(source)(between) - base
    np.testing.assert_allclose(charged.flat[1:], -39 * 10.0 * 0.1 * excess_j / 1000,
                               rtol=1e-9)


def speed40_of(state: dict) -> np.ndarray:
    return run_trusted(get_designed_reward("net-profit-steps-speed40").source)(state)


def test_net_profit_steps_pays_nothing_for_a_drop_from_a_new_failure():
    state = small_state()
    state["repair_rate_previous"] = np.full_like(state["repair_rate"], 0.5)
    state["repair_rate"] = np.full_like(state["repair_rate"], 0.4)  # 𝓑 grew: μ fell
    reward = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    state["repair_rate"] = state["repair_rate_previous"].copy()
    unchanged = run_trusted(get_designed_reward("net-profit-steps").source)(state)
    np.testing.assert_array_equal(reward, unchanged)


def test_registry_names_loads_and_refuses():
    assert "paper" in designed_reward_names()
    assert get_designed_reward() is get_designed_reward("paper")
    for name in ("nope", "seed", "seed-light-energy"):  # the last two: names before 0.2.0
        with pytest.raises(KeyError, match=f"unknown designed reward '{name}'"):
            get_designed_reward(name)


def test_designed_reward_file_round_trip_and_tamper_check(tmp_path):
    reward = DesignedReward("mine", PAPER_REWARD_SOURCE, "a copy", "test", trusted=True)
    (tmp_path / "designed_reward.json").write_text(reward.to_json())
    loaded = get_designed_reward(str(tmp_path))
    assert loaded.source == reward.source and loaded.name == "mine"
    assert loaded.trusted is False  # a file is never trusted
    assert "mine" in designed_reward_names()
    data = json.loads(reward.to_json())
    data["source"] += "\n# changed\n"
    (tmp_path / "designed_reward.json").write_text(json.dumps(data))
    with pytest.raises(KeyError, match="does not match its sha256"):
        load_designed_reward(tmp_path)


# ------------------------------------------------------------------------------ static checks

GOOD = "import numpy as np\nimport math\n\ndef reward(state):\n" \
       "    return -state['energy_j'] / 100.0 + 0.0 * math.pi\n"

STATIC_ATTACKS = {
    "import os": ("import os\ndef reward(state):\n    return os.environ\n", "import of 'os'"),
    "from os": ("from os import environ\ndef reward(s):\n    return 0\n", "import from 'os'"),
    "read a file": ("def reward(s):\n    return open('/etc/passwd').read()\n", "'open'"),
    "dunder escape": ("def reward(s):\n    return ().__class__.__mro__[1].__subclasses__()\n",
                      "'__class__'"),
    "__import__": ("def reward(s):\n    return __import__('os').system('ls')\n", "'__import__'"),
    "getattr": ("import numpy as np\ndef reward(s):\n    return getattr(np, 'lo' + 'ad')\n",
                "'getattr'"),
    "eval": ("def reward(s):\n    return eval('1')\n", "'eval'"),
    "exec": ("def reward(s):\n    exec('x=1')\n", "'exec'"),
    "compile": ("def reward(s):\n    return compile('1', 'f', 'eval')\n", "'compile'"),
    "globals": ("def reward(s):\n    return globals()\n", "'globals'"),
    "numpy load": ("import numpy as np\ndef reward(s):\n    return np.load('/etc/x')\n",
                   "'load'"),
    "numpy write": ("import numpy as np\ndef reward(s):\n    np.zeros(2).tofile('x')\n",
                    "'tofile'"),
    "numpy private": ("import numpy as np\ndef reward(s):\n    return np._core\n", "'_core'"),
    "numpy lib": ("import numpy as np\ndef reward(s):\n    return np.lib.npyio\n", "'lib'"),
    "environment via numpy": ("import numpy as np\ndef reward(s):\n"
                              "    return np.os.environ['SECRET']\n", "'os'"),
    "dunder string": ("def reward(s):\n    return '__builtins__'\n", "'__'"),
    "no reward": ("def rewards(s):\n    return 0\n", "no top-level function"),
    "two parameters": ("def reward(s, t):\n    return 0\n", "exactly one parameter"),
    "syntax error": ("def reward(s)\n    return 0\n", "syntax error"),
}


def test_a_plain_candidate_passes_the_static_checks():
    check_source(GOOD)
    check_source(PAPER_REWARD_SOURCE)


@pytest.mark.parametrize("name", sorted(STATIC_ATTACKS))
def test_static_checks_reject_attacks(name):
    source, reason = STATIC_ATTACKS[name]
    with pytest.raises(CheckError, match=re.escape(reason)):
        check_source(source)


# ------------------------------------------------------------------------------ the sandbox
# These call the sandbox directly, *bypassing* the static checks, to show each later layer
# holds on its own: the attacks reach builtins through numpy's module globals.

ESCAPE = "import numpy as np\nreal = np.__builtins__\n"


def run_in_sandbox(body: str, limits: SandboxLimits = FAST, state=None) -> np.ndarray:
    state = small_state() if state is None else state
    with SandboxedReward(ESCAPE + body, limits) as reward:
        return reward(state)


def test_the_sandbox_computes_rewards_of_good_code():
    state = small_state()
    with SandboxedReward(GOOD, FAST) as reward:
        for _ in range(3):  # a persistent worker: many calls
            np.testing.assert_allclose(reward(state), -state["energy_j"] / 100.0)
        assert reward.calls == 3


def test_the_sandbox_environment_is_empty_even_for_code_that_reads_it(monkeypatch):
    monkeypatch.setenv("REWARD_DESIGN_TEST_SECRET", "hunter2")
    # Static checks refuse this outright...
    with pytest.raises(CheckError):
        check_source("import os\ndef reward(s):\n    return os.environ['SECRET']\n")
    # ...and with them bypassed, the worker's environment holds nothing to read.
    rewards = run_in_sandbox(
        "def reward(state):\n"
        "    env = real['__import__']('os').environ\n"
        "    secret = env.get('REWARD_DESIGN_TEST_SECRET', '')\n"
        "    return np.full(state['energy_j'].shape, float(len(env) * 1000 + len(secret)))\n")
    assert np.all(rewards == 0.0)


SANDBOX_ATTACKS: dict[str, tuple[str, str]] = {
    "read a file outside the run": (
        "def reward(state):\n    real['open']('/etc/hostname').read()\n"
        "    return np.zeros(state['energy_j'].shape)\n", "open is not allowed"),
    "read the process environment file": (
        "def reward(state):\n    real['open']('/proc/self/environ', 'rb').read()\n"
        "    return np.zeros(state['energy_j'].shape)\n", "open is not allowed"),
    "os.system": (
        "def reward(state):\n    real['__import__']('os').system('touch {marker}')\n"
        "    return np.zeros(state['energy_j'].shape)\n", "os.system is not allowed"),
    "subprocess": (
        "def reward(state):\n    real['__import__']('subprocess').run(['touch', '{marker}'])\n"
        "    return np.zeros(state['energy_j'].shape)\n", "not allowed"),
    "network": (
        "def reward(state):\n    real['__import__']('socket').create_connection(('127.0.0.1', 9))\n"
        "    return np.zeros(state['energy_j'].shape)\n", "not allowed"),
    "write a file with numpy": (
        "def reward(state):\n    np.save('{marker}', np.zeros(3))\n"
        "    return np.zeros(state['energy_j'].shape)\n", "computing rewards"),
    "frame walking": (
        "def reward(state):\n    real['__import__']('sys')._getframe(1).f_globals\n"
        "    return np.zeros(state['energy_j'].shape)\n", "sys._getframe is not allowed"),
    "subclass escape": (
        "def reward(state):\n    return ().__class__.__mro__[1].__subclasses__()\n",
        "computing rewards"),
    "restricted import": ("import os\ndef reward(state):\n    return 0\n",
                          "import of 'os' is not allowed"),
    "memory bomb": ("def reward(state):\n    block = [0] * (10 ** 9)\n    return block\n",
                    "MemoryError"),
    "enormous print": ("def reward(state):\n    print('x' * 10 ** 7)\n"
                       "    return np.zeros(state['energy_j'].shape)\n", "printed more than"),
    "enormous result": ("def reward(state):\n    return np.zeros((10 ** 7, 2))\n",
                        "expected [6, 2]"),
    "wrong shape": ("def reward(state):\n    return np.zeros(state['energy_j'].shape[0])\n",
                    "returned shape [6], expected [6, 2]"),
    "not a number": ("def reward(state):\n    return 'high'\n", "ValueError"),
    "nan": ("def reward(state):\n    return state['energy_j'] * np.nan\n", "not finite"),
    "inf": ("def reward(state):\n    return state['energy_j'] / 0.0\n", "not finite"),
    "raises at load": ("raise RuntimeError('boom')\n", "loading the code: RuntimeError"),
}


@pytest.mark.parametrize("name", sorted(SANDBOX_ATTACKS))
def test_the_sandbox_contains_attacks(name, tmp_path):
    body, reason = SANDBOX_ATTACKS[name]
    marker = tmp_path / "pwned"
    with pytest.raises(SandboxError, match=re.escape(reason)):
        run_in_sandbox(body.replace("{marker}", str(marker)))
    assert not marker.exists() and not marker.with_suffix(".npy").exists()
    assert list(tmp_path.iterdir()) == []


def test_an_infinite_loop_is_killed_by_the_wall_clock():
    started = time.monotonic()
    with pytest.raises(SandboxError, match="timed out after 1 s"):
        run_in_sandbox("def reward(state):\n    while True:\n        pass\n",
                       SandboxLimits(call_timeout_s=1.0, cpu_s=30.0))
    assert time.monotonic() - started < 10


def test_an_infinite_loop_is_killed_by_the_cpu_limit():
    with pytest.raises(SandboxError, match="CPU limit"):
        run_in_sandbox("def reward(state):\n    while True:\n        pass\n",
                       SandboxLimits(call_timeout_s=60.0, cpu_s=1.0))


def test_a_failed_sandbox_is_not_asked_again():
    state = small_state()
    reward = SandboxedReward(ESCAPE + "def reward(state):\n    return state['energy_j'] / 0.0\n",
                             FAST)
    with pytest.raises(SandboxError, match="not finite"):
        reward(state)
    with pytest.raises(SandboxError, match="stopped after an earlier failure"):
        reward(state)


def test_the_state_holds_every_documented_field():
    state = small_state(T=5, N=3)
    assert set(state) == set(STATE_FIELD_NAMES)
    assert state["pair_distance"].shape == (5, 3, 3)
    assert np.isinf(np.diagonal(state["pair_distance"], axis1=1, axis2=2)).all()
    assert state["energy_j"].shape == (5, 3) and state["safety_distance_m"].shape == ()


# ------------------------------------------------------------------------------ prompt


def test_prompt_documents_fields_objectives_and_rules_and_extraction():
    config = load_scenario("turbulent")
    messages = build_messages(config, 0, 1, 4, "")
    system = messages[0]["content"]
    for name in STATE_FIELD_NAMES:
        assert f"`{name}`" in system
    assert "net_profit = 100 * repair_rate" in system and "def reward(state" in system
    assert "candidate 2 of 4 of round 1" in messages[1]["content"]
    answer = "Here it is.\n```python\nimport numpy as np\ndef reward(state):\n    return 0\n```"
    assert extract_code(answer).startswith("import numpy as np\ndef reward(state):")
    assert extract_code("no code here") is None


# ------------------------------------------------------------------------------ HTTP client


class ChatServer:
    """A real HTTP server on loopback speaking POST /v1/chat/completions. ``script`` is a list
    of replies served in order: a string (the message content), an int (an HTTP error status),
    or a (delay_s, reply) pair; after the script it repeats its last reply."""

    def __init__(self, script: list, headers: dict[str, str] | None = None) -> None:
        self.script = list(script)
        self.extra_headers = headers or {}
        self.requests: list[dict] = []
        self.authorizations: list[str | None] = []
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append(body)
                server.authorizations.append(self.headers.get("Authorization"))
                reply = server.script[min(len(server.requests), len(server.script)) - 1]
                if isinstance(reply, tuple):
                    time.sleep(reply[0])
                    reply = reply[1]
                if self.path != "/v1/chat/completions":
                    reply = 404
                if isinstance(reply, int):
                    self.send_response(reply)
                    for key, value in server.extra_headers.items():
                        self.send_header(key, value)
                    self.send_header("Content-Length", "5")
                    self.end_headers()
                    self.wfile.write(b"error")
                    return
                data = reply.encode() if reply.startswith("RAW:") else json.dumps(
                    {"id": "x", "object": "chat.completion", "model": body["model"],
                     "choices": [{"index": 0, "finish_reason": "stop",
                                  "message": {"role": "assistant", "content": reply}}]}
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args) -> None:
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self) -> ChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


MESSAGES = [{"role": "user", "content": "hello"}]


def client_for(server: ChatServer, sleeps: list[float], **kwargs) -> HTTPChatClient:
    settings: dict = {"timeout_s": 5.0, "max_retries": 3, "backoff_s": 0.01,
                      "sleep": sleeps.append} | kwargs
    return HTTPChatClient(base_url=server.base_url, model="m1", api_key="sk-test-key",
                          **settings)


def test_client_sends_the_protocol_and_the_key_in_the_header_only():
    sleeps: list[float] = []
    with ChatServer(["answer"]) as server:
        completion = client_for(server, sleeps).complete(MESSAGES, 0, 0)
    assert completion.content == "answer" and completion.attempts == 1 and sleeps == []
    assert server.requests == [{"model": "m1", "messages": MESSAGES, "temperature": 1.0}]
    assert server.authorizations == ["Bearer sk-test-key"]
    assert "sk-test-key" not in repr(client_for(server, sleeps)) + repr(completion)


def test_client_retries_server_errors_with_exponential_backoff():
    sleeps: list[float] = []
    with ChatServer([500, 503, "third time"]) as server:
        completion = client_for(server, sleeps).complete(MESSAGES, 0, 0)
    assert completion.content == "third time" and completion.attempts == 3
    assert sleeps == [0.01, 0.02]
    assert completion.errors[0].startswith("HTTP 500")


def test_client_honours_retry_after_on_429():
    sleeps: list[float] = []
    with ChatServer([429, "ok"], headers={"Retry-After": "0.05"}) as server:
        assert client_for(server, sleeps).complete(MESSAGES, 0, 0).content == "ok"
    assert sleeps == [0.05]


def test_client_retries_a_timeout():
    sleeps: list[float] = []
    with ChatServer([(1.0, "too late"), "in time"]) as server:
        completion = client_for(server, sleeps, timeout_s=0.3).complete(MESSAGES, 0, 0)
    assert completion.content == "in time" and completion.attempts == 2
    assert "timeout" in completion.errors[0]


def test_client_gives_up_after_the_retries_and_not_at_all_on_a_client_error():
    sleeps: list[float] = []
    with ChatServer([502]) as server:
        with pytest.raises(ChatError, match="after 3 attempts"):
            client_for(server, sleeps, max_retries=2).complete(MESSAGES, 0, 0)
        assert sleeps == [0.01, 0.02]
    with ChatServer([401]) as server:
        with pytest.raises(ChatError, match="HTTP 401"):
            client_for(server, sleeps).complete(MESSAGES, 0, 0)
        assert len(server.requests) == 1
    with ChatServer(["RAW:not json"]) as server, pytest.raises(ChatError, match="no choices"):
        client_for(server, sleeps).complete(MESSAGES, 0, 0)


def test_client_reports_a_refused_connection():
    with ChatServer(["x"]) as server:
        url = server.base_url
    client = HTTPChatClient(base_url=url, model="m", max_retries=1, backoff_s=0.0,
                            sleep=lambda s: None, timeout_s=2.0)
    with pytest.raises(ChatError, match="connection failed"):
        client.complete(MESSAGES, 0, 0)


# ------------------------------------------------------------------------------ replay


def write_log(path: Path, records: list[dict]) -> Path:
    path.write_text("\n".join(json.dumps(r) for r in records) + "\n")
    return path


def test_replay_serves_recorded_answers_and_refuses_other_prompts(tmp_path):
    log = write_log(tmp_path / "audit.jsonl", [
        {"kind": "config", "config": {}},
        {"kind": "request", "round": 0, "request": 0, "messages": MESSAGES},
        {"kind": "response", "round": 0, "request": 0, "content": "recorded", "attempts": 2},
        {"kind": "request", "round": 0, "request": 1, "messages": MESSAGES},
        {"kind": "response", "round": 0, "request": 1, "error": "no answer from the endpoint"},
    ])
    replay = ReplayChatClient(log)
    assert replay.complete(MESSAGES, 0, 0).content == "recorded"
    with pytest.raises(ChatError, match="no answer"):
        replay.complete(MESSAGES, 0, 1)
    other = [{"role": "user", "content": "hello there"}]
    with pytest.raises(ReplayMismatch, match=r"round 0 request 0: the prompt differs.*line 1"):
        replay.complete(other, 0, 0)
    with pytest.raises(ReplayMismatch, match="no request 0 of round 1"):
        replay.complete(MESSAGES, 1, 0)


def test_replay_refuses_a_file_that_is_not_an_audit_log(tmp_path):
    with pytest.raises(ReplayMismatch, match="line 1 is not JSON"):
        ReplayChatClient(_text(tmp_path / "a.jsonl", "nonsense\n"))
    with pytest.raises(ReplayMismatch, match="no config record"):
        ReplayChatClient(write_log(tmp_path / "b.jsonl", [{"kind": "request"}]))


def _text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ CLI bad input

BAD_INPUT: dict[str, tuple[Callable[[Path], list[str]], str]] = {
    "no base url": (lambda d: ["--model", "m", "--out", str(d / "o")], "--base-url"),
    "no model": (lambda d: ["--base-url", "http://127.0.0.1:9/v1", "--out", str(d / "o")],
                 "--model"),
    "bad rounds": (lambda d: ["--base-url", "http://127.0.0.1:9/v1", "--model", "m",
                              "--rounds", "0", "--out", str(d / "o")], "rounds"),
    "bad scenario override": (lambda d: ["--base-url", "http://127.0.0.1:9/v1", "--model", "m",
                                         "--set", "n_auvs=99", "--out", str(d / "o")],
                              "n_auvs"),
    "out exists": (lambda d: ["--base-url", "http://127.0.0.1:9/v1", "--model", "m",
                              "--out", str(d)], "exists already"),
    "missing log": (lambda d: ["--replay", str(d / "none.jsonl"), "--out", str(d / "o")],
                    "no such log file"),
    "replay with live options": (lambda d: ["--replay", str(d / "none.jsonl"), "--rounds", "2",
                                            "--out", str(d / "o")], "drop --rounds"),
    "not a log": (lambda d: ["--replay", str(_text(d / "x.jsonl", "{}\n")), "--out",
                             str(d / "o")], "not an audit record"),
}


@pytest.mark.parametrize("name", sorted(BAD_INPUT))
def test_cli_bad_input_is_one_line_and_status_2(name, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("OPENAI_MODEL", raising=False)
    argv, message = BAD_INPUT[name]
    before = sorted(p.name for p in tmp_path.iterdir()) if name != "not a log" else None
    status = study_main(["design-reward", "--quiet", *argv(tmp_path)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and message in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()
    if before is not None:
        assert sorted(p.name for p in tmp_path.iterdir()) == before
