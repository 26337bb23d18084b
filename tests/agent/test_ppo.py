"""PPO losses (hand-computed), auto-reset bootstrapping, learning and determinism."""

from __future__ import annotations

import copy
import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from tiny_env import TinyPostureEnv

from agent.buffer import compute_gae
from agent.networks import TreeAction
from agent.ppo import PPO, Advice, PPOConfig, approx_kl, clipped_surrogate, lr_at, value_loss

SAME_STEP = gym.vector.AutoresetMode.SAME_STEP


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_envs(n: int, **kwargs: Any) -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: TinyPostureEnv(**kwargs) for _ in range(n)],
                                    autoreset_mode=SAME_STEP)


# --------------------------------------------------------------------------- losses
def test_clipped_surrogate_by_hand() -> None:
    ratio = torch.tensor([0.5, 1.0, 1.5, 0.7, 1.3])
    adv = torch.tensor([1.0, 2.0, 1.0, -1.0, -2.0])
    logp_new = ratio.log().requires_grad_()
    # min(r A, clip(r, 0.8, 1.2) A): 0.5, 2.0, 1.2 (clipped), -0.8 (clipped), -2.6
    # mean = (0.5 + 2 + 1.2 - 0.8 - 2.6) / 5 = 0.06, loss = -0.06
    loss = clipped_surrogate(logp_new, torch.zeros(5), adv, clip=0.2)
    assert loss.item() == pytest.approx(-0.06)
    loss.backward()
    # d loss / d logp = -r A / 5 where unclipped, 0 where the clipped term is the minimum
    torch.testing.assert_close(logp_new.grad, torch.tensor([-0.1, -0.4, 0.0, 0.0, 0.52]))


def test_value_loss_and_approx_kl_by_hand() -> None:
    assert value_loss(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0])).item() == 1.25
    # r = 0.5: -0.5 + ln 2; r = 2: 1 - ln 2; mean = 0.25
    kl = approx_kl(torch.log(torch.tensor([0.5, 2.0])), torch.zeros(2))
    assert kl.item() == pytest.approx(0.25)
    assert approx_kl(torch.zeros(3), torch.zeros(3)).item() == 0.0


def test_lr_annealing_is_linear() -> None:
    cfg = PPOConfig(total_steps=1000, lr=1e-3)
    assert lr_at(cfg, 0) == 1e-3 and lr_at(cfg, 250) == pytest.approx(7.5e-4)
    assert lr_at(cfg, 2000) == 0.0


@pytest.mark.parametrize(("field", "value"), [("minibatch_size", 1), ("gamma", 1.5),
                                              ("prior_mode", "sum"), ("target_kl", 0.0)])
def test_config_rejects_bad_values(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=f"PPOConfig.{field}"):
        PPOConfig(**{field: value})


# --------------------------------------------------------------------------- auto-reset
class CountdownEnv(gym.Env[np.ndarray, np.ndarray]):
    """obs = (k, 1, 0, 0) after k steps; reward 1; ends after ``length`` steps."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    observation_space = spaces.Box(-10.0, 10.0, (4,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, length: int, terminate: bool) -> None:
        self.length, self.terminate, self.k = length, terminate, 0

    def _obs(self) -> np.ndarray:
        return np.array([self.k, 1.0, 0.0, 0.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.k = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.k += 1
        end = self.k >= self.length
        return self._obs(), 1.0, end and self.terminate, end and not self.terminate, {}


def test_collect_bootstraps_truncation_from_final_obs_and_termination_from_zero() -> None:
    # env 0 truncates after 3 steps (at t=2), env 1 terminates after 2 steps (t=1 and t=3)
    envs = gym.vector.SyncVectorEnv([lambda: CountdownEnv(3, terminate=False),
                                     lambda: CountdownEnv(2, terminate=True)],
                                    autoreset_mode=SAME_STEP)
    cfg = PPOConfig(num_envs=2, num_steps=4, minibatch_size=4, normalise_obs=False, gamma=0.9,
                    gae_lambda=1.0)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    buf = ppo.make_buffer()
    metrics = ppo.collect(envs, buf)

    def v(k: float) -> float:
        return ppo.model.value(torch.tensor([[k, 1.0, 0.0, 0.0]])).item()

    assert v(3) != pytest.approx(v(0))  # else the test could not tell them apart
    # stored observations: the reset obs follows a done step
    assert buf.obs[:, 0, 0].tolist() == [0.0, 1.0, 2.0, 0.0]
    assert buf.obs[:, 1, 0].tolist() == [0.0, 1.0, 0.0, 1.0]
    assert buf.truncated[:, 0].tolist() == [0, 0, 1, 0]
    assert buf.terminated[:, 1].tolist() == [0, 1, 0, 1]
    next_v = buf.next_values()
    # env 0, t=2: V of the final obs k=3 (not of the reset obs k=0 stored at t=3)
    assert next_v[2, 0].item() == pytest.approx(v(3), abs=1e-6)
    assert buf.final_values[2, 0].item() == pytest.approx(v(3), abs=1e-6)
    # env 1: terminated steps bootstrap from 0
    assert next_v[1, 1].item() == 0.0 and next_v[3, 1].item() == 0.0
    # other steps: the next stored state, and after the rollout the current obs (k=1 / k=0)
    assert next_v[0, 0].item() == pytest.approx(v(1), abs=1e-6)
    assert buf.last_value.tolist() == pytest.approx([v(1), v(0)], abs=1e-6)
    # the GAE of env 0, t=2 (gamma 0.9, lambda 1): A = 1 + 0.9 V(k=3) - V(k=2)
    adv, _ = compute_gae(buf.rewards, buf.values, next_v, buf.terminated, buf.truncated,
                         0.9, 1.0)
    assert adv[2, 0].item() == pytest.approx(1 + 0.9 * v(3) - v(2), abs=1e-5)
    # episodes: env 0 one of length 3; env 1 two of length 2
    assert metrics["rollout/episodes"] == 3.0
    assert metrics["rollout/ep_length_mean"] == pytest.approx(7 / 3)
    assert metrics["rollout/ep_return_mean"] == pytest.approx(7 / 3)


def test_collect_refuses_next_step_autoreset() -> None:
    envs = gym.vector.SyncVectorEnv([lambda: CountdownEnv(3, terminate=False)])
    ppo = PPO(PPOConfig(num_envs=1, num_steps=4, minibatch_size=4),
              envs.single_observation_space, envs.single_action_space)
    with pytest.raises(ValueError, match="SAME_STEP"):
        ppo.collect(envs, ppo.make_buffer())


# --------------------------------------------------------------------------- tree actions, prior
def test_tree_actions_reach_the_vector_env_as_dict_batches() -> None:
    envs = tiny_envs(3)
    ppo = PPO(PPOConfig(num_envs=3, num_steps=5, minibatch_size=15),
              envs.single_observation_space, envs.single_action_space)
    buf = ppo.make_buffer()
    ppo.collect(envs, buf)
    assert buf.paths.dtype == torch.int64 and set(buf.paths.unique().tolist()) <= {0, 1, 2, 3}
    metrics = ppo.update(buf)
    assert {"losses/policy", "losses/value", "losses/entropy", "losses/approx_kl",
            "losses/clipfrac"} <= set(metrics)
    assert all(math.isfinite(metrics[k]) for k in metrics if k.startswith("losses/"))
    action = ppo.act(np.zeros(4, np.float32))
    assert isinstance(action["path"], int) and action["magnitude"].shape == (1,)
    batched = ppo.act(np.zeros((2, 4), np.float32))
    assert batched["path"].shape == (2,) and batched["magnitude"].shape == (2, 1)


def test_mixture_prior_with_alpha_one_always_takes_the_prior_path() -> None:
    envs = tiny_envs(2)

    def prior(obs: torch.Tensor) -> torch.Tensor:
        return torch.tensor([0.0, 0.0, 1.0, 0.0]).expand(obs.shape[0], 4)

    cfg = PPOConfig(num_envs=2, num_steps=6, minibatch_size=6, prior_mode="mixture",
                    prior_alpha=1.0)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space, prior=prior)
    buf = ppo.make_buffer()
    ppo.collect(envs, buf)
    assert buf.paths.eq(2).all()
    assert buf.prior_probs is not None and buf.prior_probs[..., 2].eq(1.0).all()
    # log pi(path) = log 1 = 0, so the stored log-prob is that of the magnitude alone
    dist = ppo.model.distribution(buf.obs.reshape(-1, 4))
    mag = torch.distributions.Normal(dist.mean[:, 2], ppo.model.log_std[2].exp())
    torch.testing.assert_close(buf.logprobs.reshape(-1),
                               mag.log_prob(buf.magnitudes.reshape(-1, 1)).sum(-1).detach())
    assert math.isfinite(ppo.update(buf)["losses/policy"])


def test_prior_mode_needs_prior_and_tree() -> None:
    env = TinyPostureEnv("tree")
    with pytest.raises(ValueError, match="needs a prior"):
        PPO(PPOConfig(prior_mode="product"), env.observation_space, env.action_space)
    flat = TinyPostureEnv("flat")
    with pytest.raises(ValueError, match="tree"):
        PPO(PPOConfig(prior_mode="product"), flat.observation_space, flat.action_space,
            prior=lambda obs: obs)


# --------------------------------------------------------------------------- learning
def _evaluate(ppo: PPO, episodes: int = 64) -> tuple[float, float]:
    """Mean return and success rate of the stochastic policy on fixed seeds."""
    env = TinyPostureEnv("tree")
    returns, successes = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        total, done, info = 0.0, False, {}
        while not done:
            obs, reward, terminated, truncated, info = env.step(ppo.act(obs, deterministic=False))
            total += reward
            done = terminated or truncated
        returns.append(total)
        successes.append(info["success"])
    return float(np.mean(returns)), float(np.mean(successes))


def test_ppo_learns_the_tiny_posture_task() -> None:
    # ~4 s on one thread. Untrained: return about -5.5, success about 0.05.
    cfg = PPOConfig(num_envs=8, num_steps=64, total_steps=25_000, lr=3e-3, minibatch_size=128,
                    update_epochs=4, init_log_std=-1.0, seed=0)
    envs = tiny_envs(8)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    before, _ = _evaluate(ppo)
    history = ppo.train(envs)
    after, success = _evaluate(ppo)
    assert before < -4.0
    assert after > -1.0 and success >= 0.6, (after, success)
    assert history[-1]["rollout/global_step"] == ppo.global_step >= 25_000


def _short_run(seed: int) -> PPO:
    cfg = PPOConfig(num_envs=4, num_steps=32, total_steps=256, minibatch_size=64,
                    update_epochs=2, seed=seed)
    envs = tiny_envs(4)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    ppo.train(envs)
    return ppo


def test_same_seed_gives_same_parameters() -> None:
    a, b, c = _short_run(7), _short_run(7), _short_run(8)
    for (name, pa), pb in zip(a.model.state_dict().items(), b.model.state_dict().values(),
                              strict=True):
        assert torch.equal(pa, pb), name
    assert not torch.equal(a.model.actor[0].weight, c.model.actor[0].weight)


def test_state_dict_round_trip_resumes_the_same_update() -> None:
    envs = tiny_envs(4)
    cfg = PPOConfig(num_envs=4, num_steps=32, total_steps=10_000, minibatch_size=64, seed=3)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    buf = ppo.make_buffer()
    ppo.collect(envs, buf)
    ppo.update(buf)
    ppo.collect(envs, buf)
    saved = copy.deepcopy(ppo.state_dict())
    resumed = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    resumed.load_state_dict(saved)
    assert resumed.global_step == ppo.global_step == 256
    ppo.update(buf)
    resumed.update(buf)  # same buffer, restored optimiser moments and minibatch RNG
    for pa, pb in zip(ppo.model.parameters(), resumed.model.parameters(), strict=True):
        assert torch.equal(pa, pb)
    with pytest.raises(ValueError, match="missing keys"):
        resumed.load_state_dict({"model": saved["model"]})


def test_a_residual_policy_adds_its_means_to_the_prior_action_and_stores_it() -> None:
    envs = tiny_envs(2)
    base = torch.tensor([0.1, -0.2, 0.3, 0.4]).reshape(1, 4, 1)

    def prior(obs: torch.Tensor) -> Advice:
        return Advice(None, base.expand(obs.shape[0], 4, 1) * obs[:, :1, None])

    cfg = PPOConfig(num_envs=2, num_steps=6, minibatch_size=6, residual=True)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space, prior=prior)
    buf = ppo.make_buffer()
    ppo.collect(envs, buf)
    assert buf.prior_mean is not None and buf.prior_probs is None
    raw = buf.prior_mean.reshape(-1, 4, 1)
    # the stored log-probs are those of N(prior + actor mean, std) of the stored prior
    dist = ppo.model.distribution(buf.obs.reshape(-1, 4), prior_mean=raw)
    actions = TreeAction(buf.paths.reshape(-1), buf.magnitudes.reshape(-1, 1))
    torch.testing.assert_close(dist.log_prob(actions).detach(), buf.logprobs.reshape(-1))
    plain = ppo.model.distribution(buf.obs.reshape(-1, 4))
    torch.testing.assert_close(dist.mean, plain.mean + raw)
    assert math.isfinite(ppo.update(buf)["losses/policy"])
    with pytest.raises(ValueError, match="needs a prior"):
        PPO(cfg, envs.single_observation_space, envs.single_action_space)
