"""Rollout storage, generalised advantage estimation and minibatches for PPO.

Shapes: ``T`` = steps per env in one rollout, ``B`` = number of envs, ``N = T * B``.
Row ``t`` holds the transition ``(s_t, a_t, r_t, s_{t+1})`` of every env.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import torch
from torch import Tensor

from agent.networks import Action, ActionSpec, TreeAction


def compute_gae(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
                truncated: Tensor, gamma: float, lam: float) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimation; every argument float32 [T, B].

    ``next_values[t]`` is the value of the *true* next state ``s_{t+1}`` of transition t:
    ``values[t + 1]`` inside an episode, the value of the observation after the rollout for
    ``t = T - 1``, and for a step that ended the episode the value of the final observation
    before the auto-reset (``infos["final_obs"]``). For terminated steps its content does
    not matter (``RolloutBuffer.next_values`` puts 0 there).

    ``delta_t = r_t + gamma V(s_{t+1}) (1 - terminated_t) - V(s_t)``
    ``A_t = delta_t + gamma lam (1 - done_t) A_{t+1}``, ``done_t = terminated_t or
    truncated_t`` (the next row belongs to a new episode), ``A_T = 0``.

    So a truncated (time-limit) step bootstraps from V(final obs), a terminated one from 0.
    Returns ``(advantages, returns)``, float32 [T, B], ``returns = advantages + values``.
    """
    shape = rewards.shape
    for name, arr in (("values", values), ("next_values", next_values),
                      ("terminated", terminated), ("truncated", truncated)):
        if arr.shape != shape:
            raise ValueError(f"compute_gae: {name} has shape {tuple(arr.shape)}, rewards "
                             f"{tuple(shape)}: expected equal [T, B] shapes")
    not_term = 1.0 - terminated.float()
    not_done = 1.0 - torch.maximum(terminated.float(), truncated.float())
    deltas = rewards + gamma * next_values * not_term - values
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    # a loop over T only (B is vectorised): T is a few hundred at most
    for t in range(shape[0] - 1, -1, -1):
        last = deltas[t] + gamma * lam * not_done[t] * last
        advantages[t] = last
    return advantages, advantages + values


def minibatch_indices(n: int, minibatch_size: int, generator: torch.Generator | None = None
                      ) -> Iterator[Tensor]:
    """Random disjoint index sets int64 [M] covering ``range(n)`` once (one epoch).

    All have ``minibatch_size`` elements except the last, which holds the remainder.
    """
    if minibatch_size < 1:
        raise ValueError(f"minibatch_size = {minibatch_size}: expected a positive integer")
    perm = torch.randperm(n, generator=generator)
    yield from torch.split(perm, minibatch_size)


class RolloutBatch(NamedTuple):
    """Flattened rollout, leading dimension N (SB3's ``RolloutBufferSamples``)."""

    obs: Tensor
    """float32 [N, obs_dim]: normalised observations (the network input)."""
    actions: Action
    """float32 [N, D] (box) or ``TreeAction`` (int64 [N], float32 [N, R])."""
    logprobs: Tensor
    """float32 [N]: log pi_old(a|s) of the behaviour policy."""
    values: Tensor
    """float32 [N]: V_old(s)."""
    advantages: Tensor
    """float32 [N]."""
    returns: Tensor
    """float32 [N]: advantages + values (value target)."""
    prior_probs: Tensor | None
    """float32 [N, P]: the path prior used in the rollout, or None."""
    prior_mean: Tensor | None = None
    """float32 [N, P, R] (tree) or [N, D] (box): the prior's magnitudes a residual policy
    adds its means to, or None."""

    def take(self, idx: Tensor) -> RolloutBatch:
        """The rows ``idx`` (int64 [M]) of every field."""
        actions = (TreeAction(self.actions.path[idx], self.actions.magnitude[idx])
                   if isinstance(self.actions, TreeAction) else self.actions[idx])
        return RolloutBatch(self.obs[idx], actions, self.logprobs[idx], self.values[idx],
                            self.advantages[idx], self.returns[idx],
                            None if self.prior_probs is None else self.prior_probs[idx],
                            None if self.prior_mean is None else self.prior_mean[idx])


class RolloutBuffer:
    """Fixed-size storage of one rollout of ``num_envs`` envs over ``num_steps`` steps.

    Fields (all torch, preallocated): ``obs`` float32 [T, B, obs_dim] (normalised);
    ``actions`` float32 [T, B, D] (box) or ``paths`` int64 [T, B] and ``magnitudes`` float32
    [T, B, R] (tree); ``logprobs``, ``rewards``, ``values``, ``terminated``, ``truncated``
    float32 [T, B]; ``final_values`` float32 [T, B]: V(final obs) on truncated steps, 0
    elsewhere; ``last_value`` float32 [B]: V of the observation after the last step;
    ``prior_probs`` float32 [T, B, P] if ``store_prior``; ``prior_mean`` float32
    [T, B, P, R] (tree) or [T, B, D] (box) if ``store_prior_mean``.
    """

    def __init__(self, num_steps: int, num_envs: int, obs_dim: int, action_spec: ActionSpec,
                 store_prior: bool = False, store_prior_mean: bool = False) -> None:
        for name, size in (("num_steps", num_steps), ("num_envs", num_envs),
                           ("obs_dim", obs_dim)):
            if size < 1:
                raise ValueError(f"RolloutBuffer {name} = {size}: expected a positive integer")
        if store_prior and action_spec.kind != "tree":
            raise ValueError("RolloutBuffer store_prior=True needs a tree action spec")
        t, b = num_steps, num_envs
        self.num_steps, self.num_envs, self.action_spec = t, b, action_spec
        f32 = torch.float32
        self.obs = torch.zeros(t, b, obs_dim, dtype=f32)
        if action_spec.kind == "tree":
            self.paths = torch.zeros(t, b, dtype=torch.int64)
            self.magnitudes = torch.zeros(t, b, action_spec.mag_dim, dtype=f32)
        else:
            self.actions = torch.zeros(t, b, action_spec.dim, dtype=f32)
        self.logprobs = torch.zeros(t, b, dtype=f32)
        self.rewards = torch.zeros(t, b, dtype=f32)
        self.values = torch.zeros(t, b, dtype=f32)
        self.terminated = torch.zeros(t, b, dtype=f32)
        self.truncated = torch.zeros(t, b, dtype=f32)
        self.final_values = torch.zeros(t, b, dtype=f32)
        self.last_value = torch.zeros(b, dtype=f32)
        self.prior_probs = (torch.zeros(t, b, action_spec.dim, dtype=f32) if store_prior
                            else None)
        mean_shape = ((action_spec.dim, action_spec.mag_dim) if action_spec.kind == "tree"
                      else (action_spec.dim,))
        self.prior_mean = (torch.zeros(t, b, *mean_shape, dtype=f32) if store_prior_mean
                           else None)

    def store(self, t: int, obs: Tensor, action: Action, logprob: Tensor, reward: Tensor,
              value: Tensor, terminated: Tensor, truncated: Tensor, final_value: Tensor,
              prior_probs: Tensor | None = None, prior_mean: Tensor | None = None) -> None:
        """Write row ``t``; every argument has leading dimension B (see the class doc)."""
        self.obs[t] = obs
        if isinstance(action, TreeAction):
            self.paths[t] = action.path
            self.magnitudes[t] = action.magnitude
        else:
            self.actions[t] = action
        self.logprobs[t] = logprob
        self.rewards[t] = reward
        self.values[t] = value
        self.terminated[t] = terminated
        self.truncated[t] = truncated
        self.final_values[t] = final_value
        if self.prior_probs is not None:
            if prior_probs is None:
                raise ValueError("RolloutBuffer.store: prior_probs missing (store_prior=True)")
            self.prior_probs[t] = prior_probs
        if self.prior_mean is not None:
            if prior_mean is None:
                raise ValueError("RolloutBuffer.store: prior_mean missing (store_prior_mean)")
            self.prior_mean[t] = prior_mean

    def next_values(self) -> Tensor:
        """V(s_{t+1}) of the true next state, float32 [T, B], as ``compute_gae`` wants.

        ``values[t + 1]`` (``last_value`` for the last row), replaced on done steps by
        ``final_values`` (V(final obs) if truncated, 0 if terminated).
        """
        shifted = torch.cat((self.values[1:], self.last_value.unsqueeze(0)))
        done = torch.maximum(self.terminated, self.truncated) > 0
        return torch.where(done, self.final_values, shifted)

    def flatten(self, advantages: Tensor, returns: Tensor) -> RolloutBatch:
        """All N = T * B transitions with their advantages/returns (float32 [T, B])."""
        n = self.num_steps * self.num_envs
        if self.action_spec.kind == "tree":
            actions: Action = TreeAction(self.paths.reshape(n),
                                         self.magnitudes.reshape(n, self.action_spec.mag_dim))
        else:
            actions = self.actions.reshape(n, -1)
        prior = None if self.prior_probs is None else self.prior_probs.reshape(n, -1)
        mean = (None if self.prior_mean is None
                else self.prior_mean.reshape(n, *self.prior_mean.shape[2:]))
        return RolloutBatch(self.obs.reshape(n, -1), actions, self.logprobs.reshape(n),
                            self.values.reshape(n), advantages.reshape(n), returns.reshape(n),
                            prior, mean)
