"""Proximal policy optimisation with the clipped surrogate (paper section 2.2, eq. 10).

Readable top to bottom as CleanRL's ``ppo_continuous_action.py``: the pure losses, the
config, then ``PPO`` with ``collect`` (rollout), ``update`` (epochs of minibatch SGD) and
``train`` (the loop). The path prior of MAPPO (``prior_mode``) plugs in through a callable.

Vector envs and auto-reset: ``collect`` requires gymnasium 1.x vector envs created with
``autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP``. Then every step's
``(obs, reward, terminated, truncated)`` is a real transition; for a sub-env whose episode
ended, the returned observation is already the reset one and ``infos["final_obs"][i]`` is
the last observation of the episode, whose value bootstraps a truncated step (a terminated
step bootstraps from 0). The default ``NEXT_STEP`` mode (a no-op step after each done) is
refused with a ``ValueError`` rather than silently learning from fake transitions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from torch import Tensor

from agent.buffer import RolloutBuffer, compute_gae, minibatch_indices
from agent.networks import ActionSpec, Activation, ActorCritic, Distribution

PriorMode = Literal["none", "product", "mixture"]
PRIOR_MODES: tuple[str, ...] = ("none", "product", "mixture")


class Advice(NamedTuple):
    """What a prior says of a batch of raw observations."""

    probs: Tensor | None
    """float32 [B, P]: path probabilities (tree), or None."""
    mean: Tensor | None
    """The prior's own action: float32 [B, P, R] magnitudes per tree action, or [B, D]
    for box actions; a residual policy adds its means to it. None if it has none."""


#: A prior: raw observations float32 [B, obs_dim] -> path probabilities float32 [B, P]
#: (the paper's prior network), or -> ``Advice`` (the model-driven prior).
PriorFn = Callable[[Tensor], "Tensor | Advice"]
Callback = Callable[[dict[str, float]], bool | None]


# --------------------------------------------------------------------------- losses
def clipped_surrogate(logp_new: Tensor, logp_old: Tensor, adv: Tensor, clip: float) -> Tensor:
    """Clipped surrogate loss, paper eq. (10), to be minimised; inputs float32 [N].

    ``r = exp(logp_new - logp_old)``,
    ``loss = -mean(min(r A, clip(r, 1 - clip, 1 + clip) A))`` (scalar).
    """
    ratio = torch.exp(logp_new - logp_old)
    clipped = torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
    return -torch.minimum(ratio * adv, clipped * adv).mean()


def value_loss(v: Tensor, returns: Tensor) -> Tensor:
    """``0.5 * mean((V(s) - R)^2)``, inputs float32 [N] (the 0.5 as CleanRL/SB3 scale)."""
    return 0.5 * (v - returns).pow(2).mean()


def approx_kl(logp_new: Tensor, logp_old: Tensor) -> Tensor:
    """KL(pi_old || pi_new) estimate ``mean((r - 1) - log r)``, inputs float32 [N].

    Unbiased and non-negative (Schulman's "k3"); ``r = exp(logp_new - logp_old)``.
    """
    log_ratio = logp_new - logp_old
    return (torch.exp(log_ratio) - 1.0 - log_ratio).mean()


def explained_variance(pred: Tensor, target: Tensor) -> float:
    """``1 - Var(target - pred) / Var(target)`` of float32 [N] tensors; NaN if Var = 0."""
    var = target.var()
    return float("nan") if var == 0 else float(1.0 - (target - pred).var() / var)


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of PPO (defaults: CleanRL's continuous-action PPO)."""

    num_envs: int = 16
    """Sub-environments of the vector env (B)."""
    num_steps: int = 128
    """Steps per sub-env per rollout (T); a rollout holds ``num_envs * num_steps`` samples."""
    total_steps: int = 1_000_000
    """Environment steps (over all sub-envs) of ``train``; also the horizon of ``anneal_lr``."""
    lr: float = 3e-4
    """Adam learning rate (initial one if ``anneal_lr``)."""
    gamma: float = 0.99
    """Discount; the paper's "loss coefficient lambda = 0.99"."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """Clip range epsilon of the surrogate (eq. 10)."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    update_epochs: int = 10
    """Passes over the rollout per update."""
    minibatch_size: int = 256
    """Samples per gradient step (the last minibatch of an epoch holds the remainder)."""
    target_kl: float | None = None
    """Stop the update before a gradient step whose minibatch approx KL exceeds this."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    anneal_lr: bool = True
    """Linear learning-rate decay to 0 at ``total_steps`` (set in ``train``)."""
    seed: int = 0
    """Seeds the network init, the sampling/minibatch generator and the first env reset."""
    hidden: int = 64
    """Width of both hidden layers of actor and critic."""
    activation: Activation = "tanh"
    """Hidden activation, ``tanh`` or ``relu``."""
    normalise_obs: bool = True
    """Running mean/std normalisation of the observations."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before GAE (episode statistics stay unscaled)."""
    init_log_std: float = 0.0
    """Initial log standard deviation of the Gaussian (magnitude) heads."""
    prior_mode: PriorMode = "none"
    """How a path prior enters the tree policy: ``product`` (logits + log P) or ``mixture``."""
    prior_alpha: float = 0.0
    """Initial mixture weight alpha (``mixture``). ``PPO.prior_alpha`` may be annealed, but
    only between iterations (e.g. in ``train``'s callback): collect and update must share it."""
    residual: bool = False
    """The policy's means are added to the prior's own action (``Advice.mean``): with the
    actor's last layer initialised near zero the first policy *is* the prior's."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps", "total_steps", "update_epochs", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} = {getattr(self, name)}: expected >= 1")
        if not 2 <= self.minibatch_size <= self.num_envs * self.num_steps:
            raise ValueError(f"PPOConfig.minibatch_size = {self.minibatch_size}: expected 2.."
                             f"{self.num_envs * self.num_steps} (num_envs * num_steps)")
        for name in ("lr", "clip", "max_grad_norm", "reward_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOConfig.{name} = {getattr(self, name)}: expected > 0")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"PPOConfig.{name} = {getattr(self, name)}: expected [0, 1]")
        for name in ("ent_coef", "vf_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"PPOConfig.{name} = {getattr(self, name)}: expected >= 0")
        if self.target_kl is not None and not self.target_kl > 0:
            raise ValueError(f"PPOConfig.target_kl = {self.target_kl}: expected > 0 or None")
        if self.prior_mode not in PRIOR_MODES:
            raise ValueError(f"PPOConfig.prior_mode = {self.prior_mode!r}: expected one of "
                             f"{PRIOR_MODES}")
        if not 0.0 <= self.prior_alpha <= 1.0:
            raise ValueError(f"PPOConfig.prior_alpha = {self.prior_alpha}: expected [0, 1]")

    @property
    def batch_size(self) -> int:
        """Samples per rollout, ``num_envs * num_steps``."""
        return self.num_envs * self.num_steps


def check_same_step_autoreset(envs: gym.vector.VectorEnv) -> None:
    """Raise ``ValueError`` unless ``envs`` auto-resets in ``SAME_STEP`` mode."""
    mode = envs.metadata.get("autoreset_mode")
    if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.SAME_STEP.value):
        raise ValueError(f"vector env autoreset_mode = {mode!r}: PPO.collect needs "
                         "gymnasium.vector.AutoresetMode.SAME_STEP (see agent.ppo's docstring)")


# --------------------------------------------------------------------------- algorithm
class PPO:
    """PPO agent: ``collect`` a rollout, ``update`` on it, or ``train`` does both in a loop.

    ``prior`` (tree actions, ``config.prior_mode != "none"``) maps raw observations float32
    [B, obs_dim] to path probabilities float32 [B, P]; its output is stored with the rollout
    so the update ratios use exactly the behaviour policy's probabilities.
    """

    def __init__(self, config: PPOConfig, observation_space: spaces.Space[Any],
                 action_space: spaces.Space[Any], prior: PriorFn | None = None) -> None:
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
            raise ValueError(f"observation space {observation_space}: expected Box(obs_dim,)")
        self.config = config
        self.spec = ActionSpec.from_space(action_space)
        self.obs_dim = int(observation_space.shape[0])
        if config.prior_mode != "none" and self.spec.kind != "tree":
            raise ValueError(f"PPOConfig.prior_mode = {config.prior_mode!r} needs tree "
                             f"actions, got {action_space}")
        if (config.prior_mode != "none" or config.residual) and prior is None:
            raise ValueError(f"PPOConfig.prior_mode = {config.prior_mode!r}, residual = "
                             f"{config.residual}: needs a prior")
        self.prior = prior if config.prior_mode != "none" or config.residual else None
        self.prior_alpha = config.prior_alpha
        # own RNG streams: the network init and sampling never touch global torch state
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.model = ActorCritic(self.obs_dim, self.spec.kind, self.spec.dim, config.hidden,
                                     config.activation, config.normalise_obs,
                                     config.init_log_std, self.spec.mag_dim)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr, eps=1e-5)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.global_step = 0
        self.num_updates = 0
        self.last_collect_s = self.last_update_s = 0.0
        self._next_obs: np.ndarray | None = None
        self._ep_return = np.zeros(config.num_envs)
        self._ep_length = np.zeros(config.num_envs, dtype=np.int64)

    # ------------------------------------------------------------------ policy
    def _distribution(self, x: Tensor, advice: Advice) -> Distribution:
        mode = self.config.prior_mode
        mean = advice.mean if self.config.residual else None
        if self.config.residual and mean is None:
            raise ValueError("residual policy: the prior gave no action to add to")
        if mode == "product":
            if advice.probs is None:
                raise ValueError("prior_mode 'product' needs prior probabilities")
            return self.model.distribution(x, log_prior=torch.log(advice.probs.clamp_min(1e-8)),
                                           prior_mean=mean)
        if mode == "mixture":
            return self.model.distribution(x, prior_probs=advice.probs,
                                           prior_alpha=self.prior_alpha, prior_mean=mean)
        return self.model.distribution(x, prior_mean=mean)

    def _advice(self, obs: Tensor) -> Advice:
        """The prior's advice on raw observations (all None without a prior)."""
        if self.prior is None:
            return Advice(None, None)
        out = self.prior(obs)
        if not isinstance(out, Advice):
            out = Advice(out, None)
        probs = None if out.probs is None else out.probs.detach().float()
        mean = None if out.mean is None else out.mean.detach().float()
        return Advice(probs, mean)

    def act(self, obs: np.ndarray, deterministic: bool = True
            ) -> np.ndarray | dict[str, Any]:
        """Env action for raw observation(s) float32 [obs_dim] or [B, obs_dim] (evaluation).

        Deterministic: the Gaussian mean / the most probable path and its mean magnitudes.
        Batched input gives a batched action (float32 [B, D] or the Dict batch); a single
        observation gives ``float32 [D]`` or ``{"path": int, "magnitude": float32 [R]}``.
        """
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = obs_t.ndim == 1
        if obs_t.shape[-1] != self.obs_dim or obs_t.ndim not in (1, 2):
            raise ValueError(f"act: observation shape {tuple(obs_t.shape)}: expected "
                             f"({self.obs_dim},) or (B, {self.obs_dim})")
        obs_t = obs_t.reshape(-1, self.obs_dim)
        with torch.no_grad():
            dist = self._distribution(self.model.normalise(obs_t), self._advice(obs_t))
            action = dist.mode() if deterministic else dist.sample(self.generator)
        env_action = self.spec.to_env(action)
        if not single:
            return env_action
        if isinstance(env_action, dict):
            return {"path": int(env_action["path"][0]), "magnitude": env_action["magnitude"][0]}
        return env_action[0]

    # ------------------------------------------------------------------ rollout
    def make_buffer(self) -> RolloutBuffer:
        """An empty buffer sized by the config."""
        cfg = self.config
        return RolloutBuffer(cfg.num_steps, cfg.num_envs, self.obs_dim, self.spec,
                             store_prior=cfg.prior_mode != "none", store_prior_mean=cfg.residual)

    def collect(self, envs: gym.vector.VectorEnv, buffer: RolloutBuffer) -> dict[str, float]:
        """Fill ``buffer`` with ``num_steps`` vector steps; returns ``rollout/`` metrics.

        One batched forward per vector step (plus a critic call on the final observations
        of truncated sub-envs). The first call resets ``envs`` (seeded), later calls go on
        from where the last rollout stopped. Observation statistics are updated with each
        step's batch before it is normalised, and the normalised batch is stored.
        """
        check_same_step_autoreset(envs)
        if envs.num_envs != buffer.num_envs or self.config.num_envs != envs.num_envs:
            raise ValueError(f"collect: envs.num_envs = {envs.num_envs}, buffer "
                             f"{buffer.num_envs}, config {self.config.num_envs}: expected equal")
        if self._next_obs is None:
            # a resumed run does not replay the first episodes of the original one
            self._next_obs, _ = envs.reset(seed=self.config.seed + self.global_step)
            self._ep_return[:] = 0.0
            self._ep_length[:] = 0
        obs = self._next_obs
        scale = self.config.reward_scale
        ep_returns: list[float] = []
        ep_lengths: list[int] = []
        successes: list[bool] = []
        start = time.perf_counter()
        for t in range(buffer.num_steps):
            obs_t = torch.as_tensor(obs, dtype=torch.float32)
            with torch.no_grad():
                self.model.update_obs_stats(obs_t)
                x = self.model.normalise(obs_t)
                advice = self._advice(obs_t)
                dist = self._distribution(x, advice)
                action = dist.sample(self.generator)
                logp = dist.log_prob(action)
                value = self.model.value(x)
            obs, reward, terminated, truncated, infos = envs.step(self.spec.to_env(action))
            final_value = torch.zeros(buffer.num_envs)
            bootstrap = truncated & ~terminated
            if bootstrap.any():
                final_obs = np.stack(infos["final_obs"][bootstrap]).astype(np.float32)
                with torch.no_grad():
                    x_final = self.model.normalise(torch.from_numpy(final_obs))
                    final_value[torch.from_numpy(bootstrap)] = self.model.value(x_final)
            buffer.store(t, x, action, logp, torch.as_tensor(reward * scale, dtype=torch.float32),
                         value, torch.as_tensor(terminated, dtype=torch.float32),
                         torch.as_tensor(truncated, dtype=torch.float32), final_value,
                         advice.probs if self.config.prior_mode != "none" else None,
                         advice.mean if self.config.residual else None)
            self._track_episodes(reward, terminated, truncated, infos, ep_returns, ep_lengths,
                                 successes)
        with torch.no_grad():
            x_next = self.model.normalise(torch.as_tensor(obs, dtype=torch.float32))
            buffer.last_value = self.model.value(x_next)
        self._next_obs = obs
        elapsed = time.perf_counter() - start
        self.global_step += buffer.num_steps * buffer.num_envs
        metrics = {"rollout/global_step": float(self.global_step),
                   "rollout/episodes": float(len(ep_returns)),
                   "rollout/collect_sps": buffer.num_steps * buffer.num_envs / elapsed}
        if ep_returns:
            metrics["rollout/ep_return_mean"] = float(np.mean(ep_returns))
            metrics["rollout/ep_length_mean"] = float(np.mean(ep_lengths))
        if successes:
            metrics["rollout/success_rate"] = float(np.mean(successes))
        return metrics

    def _track_episodes(self, reward: np.ndarray, terminated: np.ndarray,
                        truncated: np.ndarray, infos: dict[str, Any], ep_returns: list[float],
                        ep_lengths: list[int], successes: list[bool]) -> None:
        self._ep_return += reward
        self._ep_length += 1
        done = terminated | truncated
        if not done.any():
            return
        final_info = infos.get("final_info", {})
        has_success = "success" in final_info
        for i in np.flatnonzero(done):
            ep_returns.append(float(self._ep_return[i]))
            ep_lengths.append(int(self._ep_length[i]))
            if has_success and final_info["_success"][i]:
                successes.append(bool(final_info["success"][i]))
        self._ep_return[done] = 0.0
        self._ep_length[done] = 0

    # ------------------------------------------------------------------ update
    def update(self, buffer: RolloutBuffer) -> dict[str, float]:
        """``update_epochs`` passes of minibatch SGD on the rollout; returns metrics.

        ``losses/*`` are means over the gradient steps taken; with ``target_kl`` the update
        stops before the first step whose minibatch ``approx_kl`` exceeds it.
        """
        cfg = self.config
        advantages, returns = compute_gae(buffer.rewards, buffer.values, buffer.next_values(),
                                          buffer.terminated, buffer.truncated, cfg.gamma,
                                          cfg.gae_lambda)
        batch = buffer.flatten(advantages, returns)
        n = batch.logprobs.shape[0]
        sums = dict.fromkeys(("policy", "value", "entropy", "approx_kl", "clipfrac"), 0.0)
        steps = 0
        stopped = False
        for _ in range(cfg.update_epochs):
            for idx in minibatch_indices(n, cfg.minibatch_size, self.generator):
                mb = batch.take(idx)
                dist = self._distribution(mb.obs, Advice(mb.prior_probs, mb.prior_mean))
                logp = dist.log_prob(mb.actions)
                entropy = dist.entropy().mean()
                v = self.model.value(mb.obs)
                adv = mb.advantages
                if cfg.norm_adv and adv.numel() > 1:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = clipped_surrogate(logp, mb.logprobs, adv, cfg.clip)
                v_loss = value_loss(v, mb.returns)
                with torch.no_grad():
                    kl = float(approx_kl(logp, mb.logprobs))
                    clipfrac = float(((logp - mb.logprobs).exp().sub(1.0).abs() > cfg.clip)
                                     .float().mean())
                if cfg.target_kl is not None and kl > cfg.target_kl:
                    stopped = True
                    break
                loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                for key, val in (("policy", pg_loss.item()), ("value", v_loss.item()),
                                 ("entropy", entropy.item()), ("approx_kl", kl),
                                 ("clipfrac", clipfrac)):
                    sums[key] += val
                steps += 1
            if stopped:
                break
        self.num_updates += 1
        metrics = {f"losses/{k}": (v / steps if steps else float("nan")) for k, v in sums.items()}
        metrics["losses/gradient_steps"] = float(steps)
        metrics["losses/early_stop"] = float(stopped)
        metrics["losses/learning_rate"] = float(self.optimizer.param_groups[0]["lr"])
        metrics["losses/explained_variance"] = explained_variance(batch.values, batch.returns)
        metrics["rollout/reward_mean"] = float(buffer.rewards.mean()) / cfg.reward_scale
        metrics["rollout/value_mean"] = float(batch.values.mean())
        if self.model.log_std.numel():
            metrics["rollout/std_mean"] = float(self.model.log_std.detach().exp().mean())
        return metrics

    # ------------------------------------------------------------------ loop
    def _anneal_lr(self) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr_at(self.config, self.global_step)

    def iteration(self, envs: gym.vector.VectorEnv, buffer: RolloutBuffer
                  ) -> dict[str, float]:
        """One rollout and one update at this step's learning rate (``anneal_lr``): the one
        training iteration, used by ``train`` and by ``agent.train``. Its metrics add
        ``rollout/sps`` (env steps per second of the whole iteration); ``last_collect_s`` /
        ``last_update_s`` hold its two parts' wall times."""
        start = time.perf_counter()
        if self.config.anneal_lr:
            self._anneal_lr()
        metrics = self.collect(envs, buffer)
        mid = time.perf_counter()
        metrics.update(self.update(buffer))
        end = time.perf_counter()
        self.last_collect_s, self.last_update_s = mid - start, end - mid
        metrics["rollout/sps"] = buffer.num_steps * buffer.num_envs / (end - start)
        return metrics

    def train(self, envs: gym.vector.VectorEnv, total_steps: int | None = None,
              callback: Callback | None = None) -> list[dict[str, float]]:
        """``iteration`` until ``global_step >= total_steps`` (default the config's).

        ``callback(metrics)`` runs after each update; returning ``False`` stops training.
        Returns the metrics of every update.
        """
        total = self.config.total_steps if total_steps is None else total_steps
        buffer = self.make_buffer()
        history: list[dict[str, float]] = []
        while self.global_step < total:
            metrics = self.iteration(envs, buffer)
            history.append(metrics)
            if callback is not None and callback(metrics) is False:
                break
        return history

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything to resume training: networks (with obs statistics), optimiser, RNG,
        counters and the config (the env's state is not included: a resumed run resets it)."""
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(), "global_step": self.global_step,
                "num_updates": self.num_updates, "prior_alpha": self.prior_alpha,
                "config": asdict(self.config)}

    def rollout_state(self) -> dict[str, np.ndarray] | None:
        """Where ``collect`` continues: the pending observation batch and the running
        episode sums (None before the first ``collect``). A resume stores and restores it."""
        if self._next_obs is None:
            return None
        return {"obs": np.array(self._next_obs, dtype=np.float32),
                "ep_return": self._ep_return.copy(), "ep_length": self._ep_length.copy()}

    def set_rollout_state(self, obs: np.ndarray, ep_return: np.ndarray,
                          ep_length: np.ndarray) -> None:
        """Make the next ``collect`` continue from ``obs`` (envs already in that state)
        instead of resetting the envs."""
        self._next_obs = np.asarray(obs, dtype=np.float32)
        self._ep_return[:] = ep_return
        self._ep_length[:] = ep_length

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``'s output; the networks' shapes must match."""
        missing = {"model", "optimizer", "generator", "global_step", "num_updates"} - set(state)
        if missing:
            raise ValueError(f"PPO.load_state_dict: missing keys {sorted(missing)}")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.global_step = int(state["global_step"])
        self.num_updates = int(state["num_updates"])
        self.prior_alpha = float(state.get("prior_alpha", self.config.prior_alpha))
        self._next_obs = None  # the envs are reset by the next collect


def lr_at(config: PPOConfig, global_step: int) -> float:
    """Learning rate of ``anneal_lr`` after ``global_step`` env steps: linear to 0."""
    if not config.anneal_lr:
        return config.lr
    return config.lr * max(0.0, 1.0 - global_step / config.total_steps)


__all__ = ["PPO", "Advice", "PPOConfig", "approx_kl", "check_same_step_autoreset",
           "clipped_surrogate", "explained_variance", "lr_at", "value_loss"]
