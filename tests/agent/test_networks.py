"""Networks and action distributions against torch.distributions and hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch.distributions import Categorical, Normal

from agent.networks import (
    ActionSpec,
    ActorCritic,
    DiagGaussian,
    RunningNorm,
    TreeAction,
    TreeDistribution,
    mlp,
    path_log_probs,
)

B, P, R = 5, 4, 2


@pytest.fixture
def tree_params() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, TreeAction]:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(B, P, generator=g)
    mean = torch.randn(B, P, R, generator=g)
    log_std = torch.tensor([[-0.5, 0.1], [0.0, -0.2], [0.3, 0.0], [-1.0, 0.4]])
    action = TreeAction(torch.tensor([0, 3, 1, 2, 3]), torch.randn(B, R, generator=g))
    return logits, mean, log_std, action


class _PathNormal:
    """Independent normals of the chosen path's magnitudes (torch's reference)."""

    def __init__(self, mean: torch.Tensor, log_std: torch.Tensor, path: torch.Tensor) -> None:
        self.normal = Normal(mean[torch.arange(len(path)), path], log_std.exp()[path])

    def log_prob(self, magnitude: torch.Tensor) -> torch.Tensor:
        return self.normal.log_prob(magnitude).sum(-1)


def _normal_of_path(mean: torch.Tensor, log_std: torch.Tensor, path: torch.Tensor
                    ) -> _PathNormal:
    return _PathNormal(mean, log_std, path)


def _gauss_entropy_by_path(log_std: torch.Tensor) -> torch.Tensor:
    return Normal(torch.zeros(P, R), log_std.exp()).entropy().sum(-1)  # [P]


def test_mlp_has_three_orthogonal_layers() -> None:
    net = mlp(4, 64, 3, "relu", out_gain=0.01)
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(4, 64), (64, 64), (64, 3)]
    assert isinstance(net[1], torch.nn.ReLU)
    w = linear[1].weight  # square hidden layer: W W^T = gain^2 I with gain sqrt(2)
    torch.testing.assert_close(w @ w.T, 2.0 * torch.eye(64), atol=1e-5, rtol=0)
    out = linear[2].weight  # rows orthonormal times 0.01
    torch.testing.assert_close(out @ out.T, 1e-4 * torch.eye(3), atol=1e-8, rtol=0)
    assert all(torch.all(m.bias == 0) for m in linear)
    with pytest.raises(ValueError, match="activation"):
        mlp(4, 8, 2, "gelu")  # type: ignore[arg-type]


def test_diag_gaussian_matches_torch_normal() -> None:
    mean = torch.tensor([[0.0, 1.0], [2.0, -1.0]])
    log_std = torch.tensor([0.0, math.log(2.0)])
    action = torch.tensor([[1.0, 1.0], [2.0, 3.0]])
    dist = DiagGaussian(mean, log_std)
    ref = Normal(mean, log_std.exp())
    torch.testing.assert_close(dist.log_prob(action), ref.log_prob(action).sum(-1))
    torch.testing.assert_close(dist.entropy(), ref.entropy().sum(-1))
    # by hand, row 0: log N(1|0,1) + log N(1|1,2) = -0.5 - log sqrt(2 pi) - log 2 - log sqrt(2 pi)
    assert dist.log_prob(action)[0].item() == pytest.approx(
        -0.5 - math.log(2.0) - math.log(2.0 * math.pi))


def test_tree_log_prob_and_entropy_match_torch(tree_params) -> None:
    logits, mean, log_std, action = tree_params
    dist = TreeDistribution(logits, mean, log_std)
    cat = Categorical(logits=logits)
    expected = cat.log_prob(action.path) + _normal_of_path(mean, log_std, action.path).log_prob(
        action.magnitude)
    torch.testing.assert_close(dist.log_prob(action), expected)
    expected_h = cat.entropy() + (cat.probs * _gauss_entropy_by_path(log_std)).sum(-1)
    torch.testing.assert_close(dist.entropy(), expected_h)


def test_tree_with_log_prior_is_categorical_of_summed_logits(tree_params) -> None:
    logits, mean, log_std, action = tree_params
    prior = torch.softmax(torch.randn(B, P, generator=torch.Generator().manual_seed(1)), -1)
    dist = TreeDistribution(logits, mean, log_std, log_prior=prior.log())
    cat = Categorical(logits=logits + prior.log())
    expected = cat.log_prob(action.path) + _normal_of_path(mean, log_std, action.path).log_prob(
        action.magnitude)
    torch.testing.assert_close(dist.log_prob(action), expected)
    expected_h = cat.entropy() + (cat.probs * _gauss_entropy_by_path(log_std)).sum(-1)
    torch.testing.assert_close(dist.entropy(), expected_h)


def test_tree_mixture_log_prob_is_log_of_mixed_probabilities(tree_params) -> None:
    logits, mean, log_std, action = tree_params
    prior = torch.softmax(torch.randn(B, P, generator=torch.Generator().manual_seed(1)), -1)
    alpha = 0.7
    dist = TreeDistribution(logits, mean, log_std, prior_probs=prior, prior_alpha=alpha)
    mixed = alpha * prior + (1 - alpha) * torch.softmax(logits, -1)
    rows = torch.arange(B)
    expected = mixed[rows, action.path].log() + _normal_of_path(
        mean, log_std, action.path).log_prob(action.magnitude)
    torch.testing.assert_close(dist.log_prob(action), expected)
    cat = Categorical(probs=mixed)
    torch.testing.assert_close(dist.entropy(),
                               cat.entropy() + (mixed * _gauss_entropy_by_path(log_std)).sum(-1))


def test_mixture_by_hand_and_gradient_is_finite() -> None:
    # softmax([0, ln 3]) = [1/4, 3/4]; prior [1, 0]; alpha 1/2 -> [5/8, 3/8]
    logits = torch.tensor([[0.0, math.log(3.0)]], requires_grad=True)
    log_p = path_log_probs(logits, prior_probs=torch.tensor([[1.0, 0.0]]), prior_alpha=0.5)
    torch.testing.assert_close(log_p, torch.tensor([[math.log(5 / 8), math.log(3 / 8)]]))
    log_p[0, 1].backward()  # d log(q_1 / 2) / d logits = e_1 - q = [-1/4, 1/4]
    torch.testing.assert_close(logits.grad, torch.tensor([[-0.25, 0.25]]))
    # alpha = 1: the prior alone, zero prior probability stays finite (no NaN)
    only_prior = path_log_probs(logits.detach(), prior_probs=torch.tensor([[1.0, 0.0]]),
                                prior_alpha=1.0)
    assert only_prior[0, 0].item() == pytest.approx(0.0) and torch.isfinite(only_prior).all()


def test_prior_arguments_are_checked() -> None:
    logits = torch.zeros(2, P)
    with pytest.raises(ValueError, match="not both"):
        path_log_probs(logits, log_prior=torch.zeros(2, P), prior_probs=torch.full((2, P), 0.25))
    with pytest.raises(ValueError, match="prior_alpha"):
        path_log_probs(logits, prior_probs=torch.full((2, P), 0.25), prior_alpha=1.5)
    with pytest.raises(ValueError, match="shape"):
        path_log_probs(logits, log_prior=torch.zeros(2, 3))


def test_tree_samples_follow_the_path_probabilities() -> None:
    logits = torch.log(torch.tensor([[0.1, 0.2, 0.3, 0.4]])).expand(20000, P)
    mean = torch.tensor([[[-1.0, 5.0], [0.0, 6.0], [1.0, 7.0], [2.0, 8.0]]]).expand(20000, P, R)
    dist = TreeDistribution(logits, mean, torch.full((P, R), math.log(0.1)))
    action = dist.sample(torch.Generator().manual_seed(0))
    freq = torch.bincount(action.path, minlength=P).float() / 20000
    torch.testing.assert_close(freq, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.015, rtol=0)
    # the magnitudes are drawn around the chosen path's means, one per root
    offset = action.magnitude - mean[0, action.path]
    assert offset.abs().max().item() < 0.6 and abs(offset.std().item() - 0.1) < 0.01
    assert dist.mode().path.tolist() == [3] * 20000
    torch.testing.assert_close(dist.mode().magnitude[0], torch.tensor([2.0, 8.0]))


def test_running_norm_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    chunks = [rng.normal(3.0, 2.0, size=(n, 2)).astype(np.float32) for n in (5, 17, 1)]
    norm = RunningNorm(2)
    for c in chunks:
        norm.update(torch.from_numpy(c))
    data = np.concatenate(chunks)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-5)
    x = torch.tensor([[3.0, 3.0]])
    expected = (x.numpy() - data.mean(0)) / np.sqrt(data.var(0) + 1e-8)
    np.testing.assert_allclose(norm(x).numpy(), expected, rtol=1e-5)
    assert set(dict(norm.named_buffers())) == {"mean", "var", "count"}


def test_action_spec_from_spaces_and_to_env() -> None:
    tree = ActionSpec.from_space(spaces.Dict({"path": spaces.Discrete(4),
                                              "magnitude": spaces.Box(-1, 1, (2,))}))
    assert (tree.kind, tree.dim, tree.low, tree.high) == ("tree", 4, (-1.0, -1.0), (1.0, 1.0))
    assert tree.mag_dim == 2
    sent = tree.to_env(TreeAction(torch.tensor([2, 0]),
                                  torch.tensor([[1.7, 0.2], [-0.3, -4.0]])))
    assert sent["path"].dtype == np.int64 and sent["path"].tolist() == [2, 0]
    assert sent["magnitude"].dtype == np.float32
    np.testing.assert_allclose(sent["magnitude"], [[1.0, 0.2], [-0.3, -1.0]])  # clipped when sent
    box = ActionSpec.from_space(spaces.Box(-2.0, 2.0, (1,)))
    np.testing.assert_allclose(box.to_env(torch.tensor([[3.0], [-0.5]])), [[2.0], [-0.5]])
    with pytest.raises(ValueError, match="expected Box"):
        ActionSpec.from_space(spaces.Discrete(3))


def test_actor_critic_shapes_and_prior_only_for_tree() -> None:
    tree = ActorCritic(4, "tree", 4, hidden=16, mag_dim=2)
    x = tree.normalise(torch.zeros(3, 4))
    dist = tree.distribution(x)
    assert isinstance(dist, TreeDistribution) and dist.mean.shape == (3, 4, 2)
    assert tree.log_std.shape == (4, 2) and tree.value(x).shape == (3,)
    # a residual adds the prior's magnitudes to the actor's means
    base = torch.arange(24, dtype=torch.float32).reshape(3, 4, 2)
    torch.testing.assert_close(tree.distribution(x, prior_mean=base).mean, dist.mean + base)
    box = ActorCritic(3, "box", 2, hidden=16, normalise_obs=False)
    assert isinstance(box.distribution(torch.zeros(3, 3)), DiagGaussian)
    with pytest.raises(ValueError, match="tree"):
        box.distribution(torch.zeros(3, 3), log_prior=torch.zeros(3, 2))
    with pytest.raises(ValueError, match="action_kind"):
        ActorCritic(3, "discrete", 2)  # type: ignore[arg-type]
