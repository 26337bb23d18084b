"""Actor-critic networks and action distributions of the PPO agent (paper sections 2.2, 4.1).

Two action kinds, named after the environment's action spaces (``twin.env``):

* ``box``: a continuous vector (``flat``, ``shaft``, Pendulum). Diagonal Gaussian with a
  state-independent log-std; actions are sampled unbounded and clipped only on their way to
  the environment (``ActionSpec.to_env``), the log-prob is that of the unclipped sample
  (as CleanRL's ``ppo_continuous_action.py``).
* ``tree``: one tree action ``f`` (a leaf under each root of the probabilistic tree) plus
  one signed magnitude per root. Categorical over the ``P`` actions and an ``R``-dimensional
  diagonal Gaussian magnitude *per action* (``TreeDistribution``).

The categorical part can be combined with a prior's path probabilities in two ways,
chosen by arguments: a product of experts (``log_prior`` added to the logits) or a mixture
with weight ``prior_alpha`` (``path_log_probs``); a prior's magnitudes can be the base the
actor's means are added to (``prior_mean``: a residual policy). The agent package never
imports FMI code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor, nn

ActionKind = Literal["tree", "box"]
Activation = Literal["tanh", "relu"]
ACTION_KINDS: tuple[str, ...] = ("tree", "box")
_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
#: Entropy of a unit normal, 0.5 log(2 pi e); add log(std) for N(mu, std).
_NORMAL_ENTROPY_0 = 0.5 + _LOG_SQRT_2PI
#: Floor for log-probabilities: finite, so 0 * log 0 and gradients stay free of NaN.
_LOG_FLOOR = torch.finfo(torch.float32).min


def mlp(in_dim: int, hidden: int, out_dim: int, activation: Activation = "tanh",
        out_gain: float = 1.0) -> nn.Sequential:
    """Three linear layers ``in -> hidden -> hidden -> out`` (the paper's 3-layer nets).

    Orthogonal init as CleanRL: gain sqrt(2) on the hidden layers, ``out_gain`` on the last
    (0.01 for a policy head keeps the initial policy near uniform / zero-mean), zero biases.
    """
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation = {activation!r}: expected one of {tuple(_ACTIVATIONS)}")
    for name, size in (("in_dim", in_dim), ("hidden", hidden), ("out_dim", out_dim)):
        if size < 1:
            raise ValueError(f"mlp {name} = {size}: expected a positive integer")
    act = _ACTIVATIONS[activation]
    layers = [nn.Linear(in_dim, hidden), act(), nn.Linear(hidden, hidden), act(),
              nn.Linear(hidden, out_dim)]
    linear = [m for m in layers if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linear):
        nn.init.orthogonal_(layer.weight, out_gain if i == len(linear) - 1 else math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


# --------------------------------------------------------------------------- distributions
class TreeAction(NamedTuple):
    """A batch of tree actions."""

    path: Tensor
    """int64 [B]: index of the tree action."""
    magnitude: Tensor
    """float32 [B, R]: signed magnitudes, one per root (unclipped sample)."""


Action = Tensor | TreeAction


def normal_log_prob(x: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Element-wise log N(x | mean, exp(log_std)^2); broadcastable float32 tensors."""
    z = (x - mean) * torch.exp(-log_std)
    return -0.5 * z * z - log_std - _LOG_SQRT_2PI


class DiagGaussian:
    """Diagonal Gaussian over Box actions: mean float32 [B, D], log_std [D] or [B, D]."""

    def __init__(self, mean: Tensor, log_std: Tensor) -> None:
        self.mean = mean
        self.log_std = log_std.expand_as(mean)

    def sample(self, generator: torch.Generator | None = None) -> Tensor:
        """Unbounded sample, float32 [B, D]."""
        noise = torch.randn(self.mean.shape, generator=generator, dtype=self.mean.dtype)
        return self.mean + torch.exp(self.log_std) * noise

    def mode(self) -> Tensor:
        """The mean, float32 [B, D] (deterministic action)."""
        return self.mean

    def log_prob(self, action: Tensor) -> Tensor:
        """float32 [B]: sum over the D independent components."""
        return normal_log_prob(action, self.mean, self.log_std).sum(-1)

    def entropy(self) -> Tensor:
        """float32 [B]: sum_d (0.5 log(2 pi e) + log_std_d)."""
        return (_NORMAL_ENTROPY_0 + self.log_std).sum(-1)


def path_log_probs(logits: Tensor, log_prior: Tensor | None = None,
                   prior_probs: Tensor | None = None, prior_alpha: float = 0.0) -> Tensor:
    """Log-probabilities of the behaviour policy over the tree paths, float32 [B, P].

    ``logits`` float32 [B, P] are the actor's. At most one way of using the prior:

    * product of experts, ``log_prior`` float32 [B, P]:
      ``log pi(f|s) = log_softmax(logits + log_prior)_f``, i.e.
      ``pi ∝ pi_theta · P_prior`` when ``log_prior = log P_prior``;
    * mixture, ``prior_probs`` float32 [B, P] (rows sum to 1) and ``prior_alpha`` in [0, 1]:
      ``pi(f|s) = alpha P_prior(f|s) + (1 - alpha) softmax(logits)_f``, computed as
      ``logsumexp(log alpha + log P_prior, log(1 - alpha) + log_softmax(logits))``.

    Both are exact probabilities of the distribution that is sampled, so the PPO ratio
    ``exp(log pi_new - log pi_old)`` is correct as long as the same prior tensor (and alpha)
    is used for the old and the new log-prob.
    """
    if log_prior is not None and prior_probs is not None:
        raise ValueError("path_log_probs: give log_prior (product) or prior_probs (mixture), "
                         "not both")
    if not 0.0 <= prior_alpha <= 1.0:
        raise ValueError(f"prior_alpha = {prior_alpha}: expected a number in [0, 1]")
    if log_prior is not None:
        _check_prior_shape("log_prior", log_prior, logits)
        return torch.log_softmax(logits + log_prior, dim=-1).clamp_min(_LOG_FLOOR)
    log_q = torch.log_softmax(logits, dim=-1)
    if prior_probs is None or prior_alpha == 0.0:
        return log_q.clamp_min(_LOG_FLOOR)
    _check_prior_shape("prior_probs", prior_probs, logits)
    log_mix_prior = math.log(prior_alpha) + torch.log(prior_probs).clamp_min(_LOG_FLOOR)
    log_mix_policy = (math.log1p(-prior_alpha) if prior_alpha < 1.0 else _LOG_FLOOR) + log_q
    both = torch.stack((log_mix_prior, log_mix_policy.clamp_min(_LOG_FLOOR)))
    return torch.logsumexp(both, dim=0)


def _check_prior_shape(name: str, prior: Tensor, logits: Tensor) -> None:
    if prior.shape != logits.shape:
        raise ValueError(f"{name} has shape {tuple(prior.shape)}: expected the logits' shape "
                         f"{tuple(logits.shape)} (batch, paths)")


class TreeDistribution:
    """Hybrid distribution of a tree action: f ~ Cat(pi), magnitude ~ N(mu_f, diag std_f^2).

    ``logits`` float32 [B, P]; ``mean`` float32 [B, P, R]; ``log_std`` float32 [P, R]
    (state-independent, one per action and root). The prior arguments are those of
    ``path_log_probs``.

    * joint log-prob: ``log pi(f|s) + sum_r log N(m_r | mu_fr(s), std_fr)``;
    * entropy: ``H(Cat(pi)) + sum_f pi(f|s) sum_r H(N(mu_fr, std_fr))`` (exact).
    """

    def __init__(self, logits: Tensor, mean: Tensor, log_std: Tensor,
                 log_prior: Tensor | None = None, prior_probs: Tensor | None = None,
                 prior_alpha: float = 0.0) -> None:
        if mean.ndim != 3 or mean.shape[:2] != logits.shape:
            raise ValueError(f"TreeDistribution: mean shape {tuple(mean.shape)}: expected "
                             f"(batch, paths, roots) with (batch, paths) = {tuple(logits.shape)}")
        self.log_p = path_log_probs(logits, log_prior, prior_probs, prior_alpha)
        self.mean = mean
        self.log_std = log_std.expand_as(mean)

    @property
    def probs(self) -> Tensor:
        """float32 [B, P]: path probabilities of the behaviour policy."""
        return torch.exp(self.log_p)

    def _of(self, x: Tensor, path: Tensor) -> Tensor:
        """Rows of ``x`` [B, P, R] at ``path`` int64 [B] -> [B, R]."""
        return x.gather(1, path.view(-1, 1, 1).expand(-1, 1, x.shape[2])).squeeze(1)

    def sample(self, generator: torch.Generator | None = None) -> TreeAction:
        path = torch.multinomial(self.probs, 1, generator=generator).squeeze(1)  # int64 [B]
        mean = self._of(self.mean, path)
        std = torch.exp(self._of(self.log_std, path))
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        return TreeAction(path, mean + std * noise)

    def mode(self) -> TreeAction:
        """Most probable path and its mean magnitudes (deterministic action)."""
        path = self.log_p.argmax(-1)
        return TreeAction(path, self._of(self.mean, path))

    def log_prob(self, action: TreeAction) -> Tensor:
        """float32 [B]."""
        log_mag = normal_log_prob(action.magnitude, self._of(self.mean, action.path),
                                  self._of(self.log_std, action.path)).sum(-1)
        return self.log_p.gather(1, action.path.unsqueeze(1)).squeeze(1) + log_mag

    def entropy(self) -> Tensor:
        """float32 [B]."""
        p = self.probs
        h_cat = -(p * self.log_p).sum(-1)
        return h_cat + (p * (_NORMAL_ENTROPY_0 + self.log_std).sum(-1)).sum(-1)


Distribution = DiagGaussian | TreeDistribution


# --------------------------------------------------------------------------- action spec
@dataclass(frozen=True)
class ActionSpec:
    """What the agent needs to know of an environment's action space."""

    kind: ActionKind
    """``box`` (continuous vector) or ``tree`` (path + magnitudes)."""
    dim: int
    """``box``: size of the action vector; ``tree``: number of tree actions P."""
    low: tuple[float, ...]
    """Lower clip bounds of the sent action (``tree``: of the magnitudes, length R)."""
    high: tuple[float, ...]
    """Upper clip bounds, as ``low``."""

    @property
    def mag_dim(self) -> int:
        """``tree``: magnitudes per action R (one per root); ``box``: the vector size."""
        return len(self.low)

    @classmethod
    def from_space(cls, space: spaces.Space[Any]) -> ActionSpec:
        """``Box(D,)`` -> box; ``Dict(path=Discrete(P), magnitude=Box(R,))`` -> tree."""
        if isinstance(space, spaces.Box) and len(space.shape) == 1:
            return cls("box", int(space.shape[0]), tuple(map(float, space.low)),
                       tuple(map(float, space.high)))
        if (isinstance(space, spaces.Dict) and set(space.spaces) == {"path", "magnitude"}
                and isinstance(space["path"], spaces.Discrete)
                and isinstance(space["magnitude"], spaces.Box)
                and len(space["magnitude"].shape) == 1):
            mag = space["magnitude"]
            return cls("tree", int(space["path"].n), tuple(map(float, mag.low)),
                       tuple(map(float, mag.high)))
        raise ValueError(f"action space {space}: expected Box(D,) or "
                         "Dict(path=Discrete(P), magnitude=Box(R,))")

    def to_env(self, action: Action) -> np.ndarray | dict[str, np.ndarray]:
        """Batched env action, clipped to the bounds: float32 [B, D] or for ``tree``
        ``{"path": int64 [B], "magnitude": float32 [B, R]}`` (a vector env's Dict batch)."""
        low, high = np.asarray(self.low, np.float32), np.asarray(self.high, np.float32)
        if isinstance(action, TreeAction):
            return {"path": action.path.numpy().astype(np.int64),
                    "magnitude": np.clip(action.magnitude.numpy(), low, high)}
        return np.clip(action.numpy(), low, high)


# --------------------------------------------------------------------------- networks
class RunningNorm(nn.Module):
    """Running mean/variance of observations (Chan's parallel update), stored as buffers.

    ``forward`` maps float32 [N, D] to ``clip((x - mean) / sqrt(var + eps), -clip, clip)``.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.clip, self.eps = clip, eps
        # float64: the count grows to millions of samples
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(0.0, dtype=torch.float64))

    def update(self, x: Tensor) -> None:
        """Fold a batch float32 [N, D] into the statistics."""
        x = x.detach().to(torch.float64)
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta * delta * self.count * n / total
        self.mean += delta * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: Tensor) -> Tensor:
        mean, std = self.mean.float(), torch.sqrt(self.var + self.eps).float()
        return ((x - mean) / std).clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs, with an optional observation normaliser.

    The networks take *normalised* observations ``x = normalise(obs)``; the PPO code
    stores ``x`` in its buffer so the update sees exactly what the rollout saw.

    ``action_kind="box"``: actor outputs the mean [B, action_dim]; ``"tree"``: actor
    outputs ``action_dim`` path logits and ``action_dim * mag_dim`` magnitude means (one
    set per tree action).
    """

    def __init__(self, obs_dim: int, action_kind: ActionKind, action_dim: int, hidden: int = 64,
                 activation: Activation = "tanh", normalise_obs: bool = True,
                 init_log_std: float = 0.0, mag_dim: int = 1) -> None:
        super().__init__()
        if action_kind not in ACTION_KINDS:
            raise ValueError(f"action_kind = {action_kind!r}: expected one of {ACTION_KINDS}")
        self.action_kind = action_kind
        self.action_dim = action_dim
        self.mag_dim = mag_dim
        out = action_dim if action_kind == "box" else action_dim * (1 + mag_dim)
        self.actor = mlp(obs_dim, hidden, out, activation, out_gain=0.01)
        self.critic = mlp(obs_dim, hidden, 1, activation, out_gain=1.0)
        shape = (action_dim,) if action_kind == "box" else (action_dim, mag_dim)
        self.log_std = nn.Parameter(torch.full(shape, float(init_log_std)))
        self.obs_norm: RunningNorm | None = RunningNorm(obs_dim) if normalise_obs else None

    def normalise(self, obs: Tensor) -> Tensor:
        """float32 [B, obs_dim] -> network input of the same shape (identity if off)."""
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def update_obs_stats(self, obs: Tensor) -> None:
        """Fold raw observations float32 [B, obs_dim] into the normaliser (no-op if off)."""
        if self.obs_norm is not None:
            self.obs_norm.update(obs)

    def value(self, x: Tensor) -> Tensor:
        """V(s), float32 [B], of normalised observations float32 [B, obs_dim]."""
        return self.critic(x).squeeze(-1)

    def distribution(self, x: Tensor, log_prior: Tensor | None = None,
                     prior_probs: Tensor | None = None, prior_alpha: float = 0.0,
                     prior_mean: Tensor | None = None) -> Distribution:
        """pi(.|s) of normalised observations float32 [B, obs_dim].

        The path prior arguments (tree only) are those of ``path_log_probs``;
        ``prior_mean`` (tree: float32 [B, P, R]; box: [B, D]) is added to the actor's
        means (a residual on a prior's action).
        """
        out = self.actor(x)
        if self.action_kind == "box":
            if log_prior is not None or prior_probs is not None:
                raise ValueError("a path prior needs action_kind='tree'")
            return DiagGaussian(out if prior_mean is None else out + prior_mean, self.log_std)
        p = self.action_dim
        mean = out[:, p:].reshape(-1, p, self.mag_dim)
        if prior_mean is not None:
            mean = mean + prior_mean
        return TreeDistribution(out[:, :p], mean, self.log_std, log_prior, prior_probs,
                                prior_alpha)
