"""Networks for N independent agents, batched: one matmul per layer for all agents at once.

Every weight is stacked as [N, in, out] and every activation as [N, batch, features], so a layer
is one ``torch.baddbmm``. Agents share no parameter and no gradient: agent j's slice of every
tensor depends only on agent j's inputs. Each agent's slice is initialised from its own seed
(as ``nn.Linear`` would: U(−1/√in, 1/√in)), so a batch of N agents equals N single-agent
networks built from the same seeds.
"""

from __future__ import annotations

import copy
import itertools
import math
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from torch import nn

# Called through this module's name, so that tests can set the flags here (tests/conftest.py).
from study.world.cpu import cpu_flags

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the usual clamp of SAC/CQL actors
CPU = torch.device("cpu")


def agent_generators(seeds: Sequence[int]) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(int(seed)) for seed in seeds]


class _OneColumn(torch.autograd.Function):
    """y[j, r] = x[j, r, :] · w[j, :, 0] for every agent j: a layer with one output (the
    critics' and the discriminator's last layer) as an element-wise product and a sum.

    Why: torch's CPU fp32 batched matmul has no fast path for a one-column product of several
    matrices. At N = 4 agents, 2560 rows and 256 inputs its forward and backward took 7.3 ms on
    this 2-core machine, this 2.9 ms. For one agent, and in bf16, bmm is the faster (0.31 vs
    0.40 ms; 1.2 vs 1.8 ms at N = 4 in bf16), so ``BatchedLinear`` uses this only for fp32
    inputs of several agents. Gradients: ∂x = g wᵀ (a broadcast product), ∂w_j = x_jᵀ g_j (one
    matrix-vector product per agent).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return (x * weight.transpose(1, 2)).sum(-1, keepdim=True)  # [N, B, in] → [N, B, 1]

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        x, weight = ctx.saved_tensors
        grad_x = grad * weight.transpose(1, 2) if ctx.needs_input_grad[0] else None
        grad_w = None
        if ctx.needs_input_grad[1]:
            grad_w = torch.stack([torch.mv(x_j.t(), g_j[:, 0])
                                  for x_j, g_j in zip(x, grad, strict=True)]).unsqueeze(-1)
        return grad_x, grad_w


class BatchedLinear(nn.Module):
    def __init__(self, n_agents: int, in_features: int, out_features: int,
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        weight = torch.empty(n_agents, in_features, out_features)
        bias = torch.empty(n_agents, 1, out_features)
        for j, generator in enumerate(generators):
            weight[j].uniform_(-bound, bound, generator=generator)
            bias[j].uniform_(-bound, bound, generator=generator)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [N, B, in] → [N, B, out]
        if self.weight.shape[2] == 1 and x.shape[0] > 1 and x.dtype == torch.float32:
            return _OneColumn.apply(x, self.weight) + self.bias  # see _OneColumn: why
        return torch.baddbmm(self.bias, x, self.weight)


class BatchedMLP(nn.Module):
    def __init__(self, n_agents: int, sizes: Sequence[int],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            BatchedLinear(n_agents, a, b, generators) for a, b in itertools.pairwise(sizes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                # In place: a layer's backward needs its input, not its output, so its fresh
                # output may be overwritten, and one pass over memory is saved (~12% of a
                # layer's time in fp32, ~20% in bf16, measured on a 2560×256 activation).
                x = torch.relu_(x)
        return x


class TwinCritic(nn.Module):
    """Q_1j(s, a) and Q_2j(s, a) for every agent j: [N, B, D], [N, B, A] → two [N, B]."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: Sequence[int],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.q1 = BatchedMLP(n_agents, sizes, generators)
        self.q2 = BatchedMLP(n_agents, sizes, generators)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, act], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class TanhGaussianActor(nn.Module):
    """π_θ^j(a|s): a = tanh(μ + σ·ε), ε ~ N(0, I), with the log-density of the squashed sample."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: Sequence[int],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.trunk = BatchedMLP(n_agents, [obs_dim, *hidden], generators)
        self.mean = BatchedLinear(n_agents, hidden[-1], act_dim, generators)
        self.log_std = BatchedLinear(n_agents, hidden[-1], act_dim, generators)
        self.act_dim = act_dim

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.relu_(self.trunk(obs))  # the trunk's fresh output (see BatchedMLP)
        log_std = self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean(h), log_std

    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions [N, B, A] and log π(a|s) [N, B] for the given standard-normal ``noise``."""
        return self._squashed(*self.distribution(obs), noise)

    def sample_many(self, obs: torch.Tensor, noise: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """K samples per state: ``noise`` [N, B·K, A] → actions [N, B·K, A], log π [N, B·K]
        (state b's samples at rows b·K … b·K + K − 1). The networks run once per state, not
        once per sample: the same numbers as ``sample`` on K-fold repeated states."""
        k = noise.shape[1] // obs.shape[1]
        mean, log_std = self.distribution(obs)
        return self._squashed(mean.repeat_interleave(k, dim=1),
                              log_std.repeat_interleave(k, dim=1), noise)

    def _squashed(self, mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        pre_tanh = mean + log_std.exp() * noise
        action = torch.tanh(pre_tanh)
        # log N(u; μ, σ) − Σ log(1 − tanh²u), the latter in its stable softplus form.
        gaussian = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        squash = (2 * (math.log(2) - pre_tanh - nn.functional.softplus(-2 * pre_tanh))).sum(-1)
        return action, gaussian - squash

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.distribution(obs)[0])


def optimiser_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One optimiser step on ``loss``."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def bf16_autocast(device: torch.device, enabled: bool) -> torch.autocast:
    """An autocast region of bf16 matmuls on ``device``'s kind (off unless ``enabled``)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


BF16_CPU_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})  # what makes a CPU's bf16 matmuls fast


def warn_if_bf16_is_emulated(device: torch.device, precision: str) -> None:
    """Warn when bf16 is asked of a CPU that has no bf16 instructions: torch then emulates
    it, and a step costs many times a fp32 one (8-23× for MAICQL on an AVX2 AMD EPYC,
    ``nox -s bench -- stages``), where AVX-512 with AMX made it 2.2× faster."""
    if precision != "bf16" or device.type != "cpu":
        return
    flags = cpu_flags()
    if flags and not flags & BF16_CPU_FLAGS:
        warnings.warn("precision 'bf16' on a CPU without bf16 instructions (neither avx512_bf16 "
                      "nor amx_bf16): torch emulates it, many times slower than fp32 (8-23x "
                      "for MAICQL on an AVX2 AMD EPYC); use precision 'fp32' here",
                      stacklevel=3)


def draws_on(device: torch.device, *draws: torch.Tensor) -> torch.Tensor:
    """Agents' random draws [N, ...] made on the CPU (their generators are CPU ones, so a run
    draws the same numbers on every device), stacked and moved to ``device``."""
    return torch.stack(draws).to(device)


def actor_and_twin_critics(n_agents: int, obs_dim: int, act_dim: int, hidden: Sequence[int],
                           seeds: Sequence[int], device: torch.device = CPU,
                           ) -> tuple[TanhGaussianActor, TwinCritic, TwinCritic,
                                      list[torch.Generator]]:
    """The actor, the twin critics and their frozen target copy of an actor-critic learner,
    initialised in that order from each agent's generator (the actor first: the same initial
    policy as ``rl.bc``'s), on the CPU and then moved to ``device``; the generators are
    returned for any further network."""
    if len(seeds) != n_agents:
        raise ValueError(f"need one seed per agent: {n_agents} agents, {len(seeds)} seeds")
    init = agent_generators(seeds)
    actor = TanhGaussianActor(n_agents, obs_dim, act_dim, hidden, init).to(device)
    critic = TwinCritic(n_agents, obs_dim, act_dim, hidden, init).to(device)
    critic_target = copy.deepcopy(critic).requires_grad_(False)
    return actor, critic, critic_target, init


class StateDictMixin:
    """``state_dict`` and ``load_state_dict`` of a learner (MAICQL, IQL, BC; GAIL's
    discriminators) from the attributes its class names in ``STATE``, in that order: a
    module's or an optimiser's own ``state_dict``, a tensor itself (loaded back in place), a
    list of generators their states. ``OPTIONAL_STATE``: entries that checkpoints written by
    older versions lack (left as built when absent)."""

    STATE: ClassVar[tuple[str, ...]] = ()
    OPTIONAL_STATE: ClassVar[frozenset[str]] = frozenset()

    def state_dict(self) -> dict[str, Any]:
        return {name: _state_of(getattr(self, name)) for name in self.STATE}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # A private copy: torch's optimisers would otherwise keep the caller's moment tensors.
        state = copy.deepcopy(state)
        for name in self.STATE:
            if name in self.OPTIONAL_STATE and name not in state:
                continue
            _load_state(getattr(self, name), state[name])


def _state_of(part: Any) -> Any:
    if isinstance(part, torch.Tensor):
        return part
    if isinstance(part, list):  # generators
        return [generator.get_state() for generator in part]
    return part.state_dict()


def _load_state(part: Any, saved: Any) -> None:
    if isinstance(part, torch.Tensor):
        with torch.no_grad():
            part.copy_(saved)
    elif isinstance(part, list):
        for generator, generator_state in zip(part, saved, strict=True):
            generator.set_state(generator_state)
    else:
        part.load_state_dict(saved)
