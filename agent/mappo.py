"""MAPPO (model-driven adaptive PPO) and its ablations: configurations of one PPO code path.

MAPPO here is single-agent: PPO (``agent.ppo``) with the probabilistic tree's action set
(``action_type="tree"``: a leaf under each root, one magnitude per root), a prior on the
path choice, and the adaptive cosine reward of the twin (``episode.reward = "adaptive"``).
Each ingredient is a switch of ``AlgoConfig``; every entry of ``ALGORITHMS`` builds the same
``PPO`` class and differs only in those switches:

* ``prior``: how the prior enters the path choice: ``none``, ``mixture``
  (``alpha P + (1 - alpha) pi_theta``, alpha annealed) or ``product`` (``pi_theta P``);
* ``prior_source``: ``network`` (the paper's prior network, trained on the rule's labels)
  or ``model`` (``agent.prior.ModelPrior``: the contact-aware controller, path *and*
  magnitudes, from the observation);
* ``residual``: the warm start. The policy's magnitude means are added to the model's
  magnitudes, and its path logits to ``log P`` (product), with the actor's last layer
  initialised near zero: the first policy is the model's controller (plus exploration
  noise), and PPO learns corrections. Chosen over behaviour cloning (a second training
  phase on data the rollouts then leave; the clone is never exactly the model) and over a
  KL penalty to the prior (a coefficient to tune, and the policy still starts random):
  the residual starts *at* the model at step 0, costs nothing, and keeps the model's
  geometry in every joint, which is what lets one policy hold on joints it never saw.
* ``history``, ``estimate``: what the policy observes (``twin.observation``).

Why PPO may ratio the mixture (or the product)
----------------------------------------------
PPO's surrogate needs ``pi_old(a|s)`` of the policy that *sampled* ``a`` and ``pi_new(a|s)``
of the same family. With the mixture the behaviour policy over paths is
``pi(f|s) = alpha P_tree(f|s) + (1 - alpha) pi_theta(f|s)`` (``path_log_probs``); that is
an exact probability of what is sampled, so the ratio is a ratio of two members of one
family that differ only in theta, provided that

* ``P_tree(f|s)`` is the same number in both: ``PPO.collect`` stores the prior's output
  per step in the rollout buffer and ``PPO.update`` reuses the stored tensor instead of
  calling the prior again (the prior is frozen anyway); the model's magnitudes of a
  residual policy likewise;
* ``alpha`` is the same in both: ``train`` anneals ``PPO.prior_alpha`` only *between*
  rollouts (before ``collect``), so one rollout and its update share one alpha.

The gradient then flows through the ``(1 - alpha) pi_theta`` part only. As alpha goes to 0
the behaviour policy becomes ``pi_theta``. The product ``softmax(logits + log P_tree)`` is
a member of a fixed family in theta for a stored ``P_tree`` too, so it ratios the same way;
it is not annealed (alpha does not enter it).

Alpha starts at the prior network's validation accuracy (``prior_alpha_start=None``; the
paper's "about 70.9 % guided") and falls linearly to 0 over ``prior_anneal_fraction`` of
the training steps.

Hyper-parameters (``TWIN_PPO``) are one set for every algorithm, so a comparison changes
one switch at a time: 8 envs x 128 steps per rollout (1024 samples, about 30 episodes of
at most 40 steps), gamma 0.99 (the paper's), GAE lambda 0.95, 10 epochs of 4 minibatches
of 256, clip 0.2, Adam 1e-3 constant, tanh 64-64 networks (the paper's 3 layers), initial
magnitude std exp(-0.5) = 0.61 (a full-scale move is 0.6 mm or 2 deg, errors are tenths of
a mm: std 1 would clip half the samples), rewards unscaled. Measured on the default
scenario (MAPPO, 4 envs x 64 steps, 30k steps, one seed): Adam 3e-4 decayed to 0 with
rewards x 0.1 moved the policy by KL ~1e-3 per update and ended at a rollout return of
-3.9; 1e-3 constant with unscaled rewards reached -1.8 (KL ~2e-2). No entropy bonus: the flat
Gaussian and the tree's categorical have entropies of different scales, and a coefficient
tuned for one would favour it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from agent.ppo import PPO, PRIOR_MODES, PPOConfig, PriorMode
from agent.prior import ModelPrior, PriorNet, PriorReport, train_prior
from twin.actions import action_space
from twin.observation import OBS_BOUND, ObservationLayout
from twin.rewards import REWARDS
from twin.scenario import Scenario

AlgoActionType = Literal["tree", "flat", "shaft"]
ALGO_ACTION_TYPES: tuple[str, ...] = ("tree", "flat", "shaft")
PriorSource = Literal["network", "model"]
PRIOR_SOURCES: tuple[str, ...] = ("network", "model")
#: Prior training set sizes and epochs of the paper (section 5): 4000 / 1000 / 50.
PAPER_PRIOR_SIZES: tuple[int, int, int] = (4000, 1000, 50)

#: PPO hyper-parameters shared by every algorithm on the twin (see the module docstring).
TWIN_PPO = PPOConfig(
    num_envs=8, num_steps=128, total_steps=200_000, lr=1e-3, gamma=0.99, gae_lambda=0.95,
    clip=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, update_epochs=10,
    minibatch_size=256, target_kl=None, norm_adv=True, anneal_lr=False, hidden=64,
    activation="tanh", normalise_obs=True, reward_scale=1.0, init_log_std=-0.5)
#: A residual policy starts at the model's controller: exploration noise of std
#: exp(-2) = 0.14 of full scale (0.08 mm, 0.27 deg) and a gentler step.
TWIN_RESIDUAL_PPO = dataclasses.replace(TWIN_PPO, init_log_std=-2.0, lr=3e-4)


@dataclass(frozen=True)
class AlgoConfig:
    """One algorithm: the switches of MAPPO plus the PPO hyper-parameters."""

    name: str
    action_type: AlgoActionType
    """``tree`` (four root-to-leaf paths + magnitude), ``flat`` (the six primitives) or
    ``shaft`` (the raw shaft move: the chain a policy FMU can run, see ``agent.export``)."""
    prior: PriorMode
    """How the prior enters the path choice: ``none``, ``mixture`` or ``product``."""
    reward: str
    """Reward of the twin (``twin.rewards.REWARDS``): ``adaptive``, ``linear``, ..."""
    prior_source: PriorSource = "network"
    """Where the prior comes from: ``network`` (trained on the rule's labels, the paper's)
    or ``model`` (the contact-aware controller, ``agent.prior.ModelPrior``)."""
    residual: bool = False
    """Warm start: the policy's magnitudes are a residual on the model prior's."""
    move_cost: float | None = None
    """Reward cost per move (``episode.move_cost``: cycle time) for training; None keeps
    each scenario's own."""
    history: int = 1
    """Vision frames and moves in the observation (``twin.observation``)."""
    estimate: bool = True
    """Whether the observation carries the station's pose estimate."""
    prior_alpha_start: float | None = None
    """Initial mixture weight; None: the prior's validation accuracy."""
    prior_anneal_fraction: float = 0.5
    """Fraction of the training steps over which alpha falls linearly to 0."""
    ppo: PPOConfig = field(default_factory=lambda: TWIN_PPO)

    def __post_init__(self) -> None:
        where = f"AlgoConfig {self.name!r}"
        if self.action_type not in ALGO_ACTION_TYPES:
            raise ValueError(f"{where}: action_type = {self.action_type!r}: expected one of "
                             f"{ALGO_ACTION_TYPES}")
        if self.prior not in PRIOR_MODES:
            raise ValueError(f"{where}: prior = {self.prior!r}: expected one of {PRIOR_MODES}")
        if self.prior != "none" and self.action_type != "tree":
            raise ValueError(f"{where}: prior = {self.prior!r} needs action_type 'tree'")
        if self.prior_source not in PRIOR_SOURCES:
            raise ValueError(f"{where}: prior_source = {self.prior_source!r}: expected one of "
                             f"{PRIOR_SOURCES}")
        if self.residual and (self.prior_source != "model" or self.action_type != "tree"):
            raise ValueError(f"{where}: residual needs prior_source 'model' and tree actions")
        ObservationLayout(self.history, self.estimate)  # raises for a bad history
        if self.move_cost is not None and not 0.0 <= self.move_cost <= 1.0:
            raise ValueError(f"{where}: move_cost = {self.move_cost}: expected None or a "
                             "number in [0, 1]")
        if self.reward not in REWARDS:
            raise ValueError(f"{where}: reward = {self.reward!r}: expected one of "
                             f"{tuple(REWARDS)}")
        if self.prior_alpha_start is not None and not 0.0 <= self.prior_alpha_start <= 1.0:
            raise ValueError(f"{where}: prior_alpha_start = {self.prior_alpha_start}: "
                             "expected None or a number in [0, 1]")
        if not 0.0 < self.prior_anneal_fraction <= 1.0:
            raise ValueError(f"{where}: prior_anneal_fraction = {self.prior_anneal_fraction}: "
                             "expected a number in (0, 1]")

    def alpha_at(self, alpha_start: float, global_step: int, total_steps: int) -> float:
        """Mixture weight after ``global_step`` of ``total_steps``: linear to 0 at
        ``prior_anneal_fraction * total_steps`` (0 without a mixture prior)."""
        if self.prior != "mixture":
            return 0.0
        horizon = self.prior_anneal_fraction * total_steps
        return float(alpha_start * max(0.0, 1.0 - global_step / horizon))

    @property
    def layout(self) -> ObservationLayout:
        """What the policy observes."""
        return ObservationLayout(self.history, self.estimate)

    @property
    def uses_prior(self) -> bool:
        """Whether the agent needs a prior (path prior or residual base)."""
        return self.prior != "none" or self.residual

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON and ``torch.load(weights_only=True)`` safe)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AlgoConfig:
        """Inverse of ``to_dict``; ``ValueError`` on unknown or missing fields."""
        try:
            return cls(**{**data, "ppo": PPOConfig(**data["ppo"])})
        except (KeyError, TypeError) as exc:
            raise ValueError(f"algorithm config {data!r}: {exc}") from None


def _algo(name: str, action_type: AlgoActionType, prior: PriorMode, reward: str,
          source: PriorSource = "network", residual: bool = False,
          move_cost: float | None = None) -> AlgoConfig:
    return AlgoConfig(name=name, action_type=action_type, prior=prior, reward=reward,
                      prior_source=source, residual=residual, move_cost=move_cost,
                      ppo=TWIN_RESIDUAL_PPO if residual else TWIN_PPO)


#: MAPPO's cost per move. Without it the residual policy, level with the model at first,
#: drifted after ~30k steps on the default joint into lingering near the goal (held-out
#: 100 % / 4.1 moves -> 87 % / 8.5 moves at 40k, seed 0); 0.02 and 0.05 kept 95-96 % /
#: 5.6 moves there (docs/RESULTS.md, learning benchmark).
MAPPO_MOVE_COST = 0.05


#: The algorithms of the experiments. ``ppo``, ``ppo_tree``, ``ppo_adaptive`` and
#: ``mappo_paper`` are the paper's comparison (PPO, + tree and prior network, + adaptive
#: reward, both); ``mappo`` is the model-driven MAPPO: tree, the contact-aware prior as a
#: product of experts and the residual warm start, adaptive reward.
ALGORITHMS: dict[str, AlgoConfig] = {a.name: a for a in (
    _algo("ppo", "flat", "none", "linear"),
    _algo("ppo_tree", "tree", "mixture", "linear"),
    _algo("ppo_adaptive", "flat", "none", "adaptive"),
    _algo("mappo_paper", "tree", "mixture", "adaptive"),
    _algo("mappo", "tree", "product", "adaptive", "model", residual=True,
          move_cost=MAPPO_MOVE_COST),
    # ablations: the tree without a prior, the prior network as a product of experts, the
    # model prior on the path only (no warm start), the warm start without the path prior
    _algo("mappo_noprior", "tree", "none", "adaptive"),
    _algo("mappo_product", "tree", "product", "adaptive"),
    _algo("mappo_noresidual", "tree", "product", "adaptive", "model"),
    _algo("mappo_residual_only", "tree", "none", "adaptive", "model", residual=True),
    # deployable as a plain-C policy FMU (with --no-estimate): raw shaft moves, no prior
    _algo("ppo_shaft", "shaft", "none", "adaptive"),
)}


def get_algorithm(name: str) -> AlgoConfig:
    """``ALGORITHMS[name]``; ``ValueError`` listing the known names."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"algorithm {name!r}: expected one of {', '.join(ALGORITHMS)}"
                         ) from None


def env_spaces(action_type: str, layout: ObservationLayout | None = None
               ) -> tuple[spaces.Box, spaces.Space[Any]]:
    """Observation and action space of ``BoltPostureEnv`` (no plant is built)."""
    size = (layout or ObservationLayout()).size
    obs = spaces.Box(-OBS_BOUND, OBS_BOUND, (size,), dtype=np.float32)
    return obs, action_space(action_type)


def make_agent(algo: AlgoConfig, scenarios: Scenario | list[Scenario], seed: int, *,
               prior: tuple[PriorNet, PriorReport] | None = None,
               prior_sizes: tuple[int, int, int] = PAPER_PRIOR_SIZES,
               observation_space: spaces.Space[Any] | None = None,
               action_space: spaces.Space[Any] | None = None
               ) -> tuple[PPO, PriorReport | None]:
    """The PPO agent of ``algo``, seeded with ``seed``, wired with its prior.

    ``prior_source="network"``: a prior network is trained here on ``scenarios``
    (``train_prior`` with ``prior_sizes`` = (train samples, validation samples, epochs),
    same seed, one thread) unless ``prior`` passes a trained one (a resumed run loads its
    ``prior.pt``). ``"model"``: ``ModelPrior`` on the algorithm's observation layout.
    Spaces default to ``BoltPostureEnv``'s.
    """
    default_obs, default_act = env_spaces(algo.action_type, algo.layout)
    obs_space = observation_space or default_obs
    act_space = action_space or default_act
    report: PriorReport | None = None
    prior_fn: Any = None
    alpha = 0.0
    if algo.uses_prior and algo.prior_source == "model":
        prior_fn = ModelPrior(algo.layout)
        alpha = 1.0 if algo.prior_alpha_start is None else algo.prior_alpha_start
    elif algo.uses_prior:
        if prior is None:
            n_train, n_val, epochs = prior_sizes
            net, report = train_prior(scenarios, seed, n_train=n_train, n_val=n_val,
                                      epochs=epochs)
        else:
            net, report = prior
        prior_fn = net
        if report is not None:
            alpha = (report.val_accuracy if algo.prior_alpha_start is None
                     else algo.prior_alpha_start)
    if algo.prior != "mixture":
        alpha = 0.0
    config = dataclasses.replace(algo.ppo, seed=seed, prior_mode=algo.prior,
                                 prior_alpha=float(alpha), residual=algo.residual)
    return PPO(config, obs_space, act_space, prior=prior_fn), report


__all__ = ["ALGORITHMS", "PAPER_PRIOR_SIZES", "TWIN_PPO", "TWIN_RESIDUAL_PPO", "AlgoConfig",
           "env_spaces", "get_algorithm", "make_agent"]
