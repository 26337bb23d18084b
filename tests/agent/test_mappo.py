"""MAPPO and its baselines are configurations of one PPO; the mixture ratios the stored prior;
the model-driven prior gives path and magnitudes and the residual policy starts at it."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny_env import TinyPostureEnv

from agent.mappo import (
    ALGORITHMS,
    TWIN_PPO,
    TWIN_RESIDUAL_PPO,
    AlgoConfig,
    get_algorithm,
    make_agent,
)
from agent.networks import TreeAction
from agent.ppo import PPO, Advice, PPOConfig
from agent.prior import ModelPrior, PriorNet
from twin.actions import ROTATE, TRANSLATE
from twin.controllers import geometric_action
from twin.env import BoltPostureEnv
from twin.scenario import load_default_scenario

SMALL_PRIOR = (400, 100, 5)


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize(("name", "kind", "dim", "prior", "reward"), [
    ("ppo", "box", 6, "none", "linear"),
    ("ppo_tree", "tree", 4, "mixture", "linear"),
    ("ppo_adaptive", "box", 6, "none", "adaptive"),
    ("mappo_paper", "tree", 4, "mixture", "adaptive"),
])
def test_the_four_algorithms_are_one_ppo_with_different_switches(
        name: str, kind: str, dim: int, prior: str, reward: str) -> None:
    algo = ALGORITHMS[name]
    assert (algo.prior, algo.reward) == (prior, reward)
    ppo, report = make_agent(algo, load_default_scenario(), seed=5, prior_sizes=SMALL_PRIOR)
    assert type(ppo) is PPO
    assert (ppo.spec.kind, ppo.spec.dim) == (kind, dim)
    # same hyper-parameters; only the seed and the prior switches are set per agent
    assert ppo.config == dataclasses.replace(TWIN_PPO, seed=5, prior_mode=prior,
                                             prior_alpha=ppo.config.prior_alpha)
    if prior == "none":
        assert report is None and ppo.prior is None and ppo.prior_alpha == 0.0
    else:
        assert isinstance(ppo.prior, PriorNet) and report is not None
        assert report.n_train == 400 and report.epochs == 5
        # alpha starts at the prior's validation accuracy
        assert ppo.prior_alpha == pytest.approx(report.val_accuracy)
        assert 0.25 < ppo.prior_alpha <= 1.0


def test_the_algorithms_share_two_sets_of_hyper_parameters() -> None:
    # one set for learners from scratch, one (smaller noise and step) for residual policies
    for algo in ALGORITHMS.values():
        assert algo.ppo == (TWIN_RESIDUAL_PPO if algo.residual else TWIN_PPO), algo.name
    assert TWIN_PPO.gamma == 0.99 and TWIN_PPO.batch_size == 8 * 128
    assert dataclasses.replace(TWIN_RESIDUAL_PPO, init_log_std=TWIN_PPO.init_log_std,
                               lr=TWIN_PPO.lr) == TWIN_PPO


def test_model_driven_mappo_is_tree_product_residual_adaptive() -> None:
    algo = ALGORITHMS["mappo"]
    assert (algo.action_type, algo.prior, algo.prior_source, algo.residual, algo.reward) == (
        "tree", "product", "model", True, "adaptive")
    ppo, report = make_agent(algo, load_default_scenario(), seed=1)
    assert report is None and isinstance(ppo.prior, ModelPrior)
    assert ppo.config.residual and ppo.config.prior_mode == "product"


def test_alpha_is_annealed_linearly_to_zero_over_the_fraction() -> None:
    mappo = dataclasses.replace(ALGORITHMS["mappo_paper"], prior_anneal_fraction=0.5)
    assert mappo.alpha_at(0.8, 0, 1000) == 0.8
    assert mappo.alpha_at(0.8, 250, 1000) == pytest.approx(0.4)
    assert mappo.alpha_at(0.8, 500, 1000) == 0.0 and mappo.alpha_at(0.8, 900, 1000) == 0.0
    assert ALGORITHMS["mappo_product"].alpha_at(0.8, 0, 1000) == 0.0  # no mixture, no alpha


def test_algo_config_round_trip_and_bad_values() -> None:
    for algo in ALGORITHMS.values():
        assert AlgoConfig.from_dict(algo.to_dict()) == algo
    with pytest.raises(ValueError, match="prior = 'mixture' needs action_type 'tree'"):
        AlgoConfig("x", "flat", "mixture", "adaptive")
    with pytest.raises(ValueError, match="reward = 'cosine'"):
        AlgoConfig("x", "tree", "none", "cosine")
    with pytest.raises(ValueError, match="prior_anneal_fraction = 0"):
        AlgoConfig("x", "tree", "mixture", "adaptive", prior_anneal_fraction=0)
    with pytest.raises(ValueError, match="residual needs prior_source 'model'"):
        AlgoConfig("x", "tree", "product", "adaptive", residual=True)
    with pytest.raises(ValueError, match="history"):
        AlgoConfig("x", "tree", "none", "adaptive", history=0)
    with pytest.raises(ValueError, match="expected one of ppo, ppo_tree"):
        get_algorithm("sac")


def test_mixture_log_probs_are_those_of_the_stored_prior() -> None:
    seen: list[torch.Tensor] = []

    def prior(obs: torch.Tensor) -> torch.Tensor:  # state-dependent, so rows differ
        seen.append(obs.clone())
        return torch.softmax(torch.stack((obs[:, 1], obs[:, 3], obs[:, 0], obs[:, 2]), 1), 1)

    envs = gym.vector.SyncVectorEnv([lambda: TinyPostureEnv("tree") for _ in range(2)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    cfg = PPOConfig(num_envs=2, num_steps=8, minibatch_size=16, prior_mode="mixture",
                    prior_alpha=0.7)
    ppo = PPO(cfg, envs.single_observation_space, envs.single_action_space, prior=prior)
    buf = ppo.make_buffer()
    ppo.collect(envs, buf)
    raw = torch.stack(seen)  # [T, B, 4]: what the prior saw, one call per step
    torch.testing.assert_close(buf.prior_probs, prior(raw.reshape(-1, 4)).reshape(8, 2, 4))
    n = 16
    actions = TreeAction(buf.paths.reshape(n), buf.magnitudes.reshape(n, 1))
    stored = buf.prior_probs.reshape(n, 4)
    logp = ppo._distribution(buf.obs.reshape(n, 4), Advice(stored, None)).log_prob(actions)
    torch.testing.assert_close(logp, buf.logprobs.reshape(n))  # the ratio starts at 1
    # a different prior would give other old log-probs: the stored one is what matters
    uniform = torch.full((n, 4), 0.25)
    other = ppo._distribution(buf.obs.reshape(n, 4), Advice(uniform, None)).log_prob(actions)
    assert (other - logp).abs().max() > 0.05


# --------------------------------------------------------------------------- model prior
def _observations(n: int = 12) -> tuple[BoltPostureEnv, np.ndarray]:
    env = BoltPostureEnv(plant="inprocess")
    rows = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        rows.append(obs)
        for _ in range(3):  # on to nearly upright states (the controller then translates)
            obs, _, terminated, truncated, _ = env.step(geometric_action(
                env.layout.best_estimate(obs), env.layout.context(obs)))
            if terminated or truncated:
                break
            rows.append(obs)
    return env, np.stack(rows)


def test_the_model_prior_is_the_geometric_controller() -> None:
    env, obs = _observations()
    advice = ModelPrior(env.layout)(torch.as_tensor(obs))
    assert advice.probs is not None and advice.mean is not None
    assert advice.probs.shape == (len(obs), 4) and advice.mean.shape == (len(obs), 4, 2)
    torch.testing.assert_close(advice.probs.sum(1), torch.ones(len(obs)))
    for row, probs, mean in zip(obs, advice.probs, advice.mean, strict=True):
        action = geometric_action(env.layout.best_estimate(row), env.layout.context(row))
        assert int(probs.argmax()) == action["path"]
        assert float(probs.max()) == pytest.approx(1 - 3 * 0.02)
        np.testing.assert_allclose(mean[action["path"]], action["magnitude"], rtol=1e-5)
        # the rotation leaves of the mixed actions carry the rotation's magnitudes
        np.testing.assert_allclose(mean[1, 0], mean[ROTATE, 0], rtol=1e-6)
        np.testing.assert_allclose(mean[1, 1], mean[TRANSLATE, 1], rtol=1e-6)
    assert {int(p.argmax()) for p in advice.probs} == {ROTATE, TRANSLATE}
    env.close()


def test_the_residual_policy_starts_at_the_model() -> None:
    env, obs = _observations()
    ppo, _ = make_agent(ALGORITHMS["mappo"], load_default_scenario(), seed=3)
    actions = ppo.act(obs, deterministic=True)
    for row, path, magnitude in zip(obs, actions["path"], actions["magnitude"], strict=True):
        want = geometric_action(env.layout.best_estimate(row), env.layout.context(row))
        assert path == want["path"]
        # the actor's last layer starts near zero (gain 0.01): a residual of a few 1e-3
        np.testing.assert_allclose(magnitude, want["magnitude"], atol=0.03)
    # without the residual the same path prior would leave the magnitudes to the network
    ppo_nores, _ = make_agent(ALGORITHMS["mappo_noresidual"], load_default_scenario(), seed=3)
    plain = ppo_nores.act(obs, deterministic=True)
    np.testing.assert_array_equal(plain["path"], actions["path"])
    assert np.abs(plain["magnitude"]).max() < 0.05
    env.close()
