"""Priors of the probabilistic tree: the paper's prior network, and the model-driven prior.

**Prior network** (paper 4.1.2 and section 5): a 3-layer fully connected network (ReLU,
ReLU, softmax) maps the measured state to the probabilities of the four tree actions
(``twin.actions.TREE_ACTIONS``), trained with cross-entropy on 4000 samples labelled by the
prior-knowledge rule (19), validated on 1000 (the paper reports 70.9 % after 50 epochs).
Its input is the scale-free pose at the head of the observation (``theta_xz, theta_yz`` /
max tilt, ``s_x, s_y`` / clearance: the estimate, or the newest frame), so one network
serves every joint.

Labels come from the scripted rule ``twin.controllers.rule_action`` (per root: rotate while
that tilt exceeds half the tolerance, else translate that offset).

What the accuracy means here: with ``label_source="measured"`` (the default) the label is
the rule on the very measurement the network sees, a deterministic function of its input,
so a good fit approaches 100 %. The vision noise shows up as disagreement with the rule on
the *true* state: the report gives that rule-vs-rule agreement (``label_noise_ceiling``)
and the network's agreement with the true-state rule (``val_accuracy_true``).
``label_source="true"`` trains on the true-state rule instead, so the softmax estimates
the probability that each path is the right one given the noisy measurement.

Run ``python -m agent.prior`` for the paper-sized training on the default scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agent.checkpoint import read_checkpoint
from agent.ppo import Advice
from agent.runfiles import save_torch
from twin.actions import TREE_ACTIONS
from twin.controllers import geometric_batch, rule_action
from twin.env import joint_context
from twin.kinematics import Pose
from twin.observation import ObservationLayout
from twin.scenario import FEASIBILITY_MARGIN_MM, Scenario, load_default_scenario

LabelSource = Literal["measured", "true"]
LABEL_SOURCES: tuple[str, ...] = ("measured", "true")
N_FEATURES = 4
N_PATHS = len(TREE_ACTIONS)
#: Share of training states drawn mid-correction (the rest are initial poses).
MID_CORRECTION_SHARE = 0.5
#: Mid-correction errors are the initial ones times 10**U(-SHRINK_DECADES, 0).
SHRINK_DECADES = 2.0
CHECKPOINT_FORMAT = "bolttwin.prior"
CHECKPOINT_VERSION = 1


def prior_scales(scenario: Scenario) -> np.ndarray:
    """Scale-free units of a pose, float32 [4] in pose order: the clearance's max tilt (deg)
    for both angles, the radial clearance (mm) for both offsets (as the observation)."""
    return joint_context(scenario).pose_scales().astype(np.float32)


class PriorNet(nn.Module):
    """Scale-free measured pose (float [B, 4], pose order) -> path probabilities [B, 4].

    ``Linear-ReLU-Linear-ReLU-Linear-softmax``; inputs are divided by ``scales`` (a buffer,
    so it travels with the ``state_dict``; ones for scale-free inputs). Called with a whole
    observation batch [B, obs_dim] it reads the pose at its head (``forward``).
    """

    def __init__(self, scales: Sequence[float] | np.ndarray | torch.Tensor,
                 hidden: int = 64) -> None:
        super().__init__()
        if isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1:
            raise ValueError(f"hidden = {hidden!r}: expected a positive int")
        s = torch.as_tensor(np.asarray(scales, dtype=np.float32)).reshape(-1)
        if s.numel() != N_FEATURES or not bool(torch.all(torch.isfinite(s) & (s > 0))):
            raise ValueError(f"scales = {s.tolist()}: expected {N_FEATURES} positive finite "
                             "values (theta_xz, theta_yz, s_x, s_y)")
        self.hidden = hidden
        self.register_buffer("scales", s.clone())
        self.layers = nn.Sequential(
            nn.Linear(N_FEATURES, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, N_PATHS))

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Unnormalised log-probabilities [B, 4] of a state batch [B, 4]."""
        return self.layers(obs / self.scales)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Path probabilities [B, 4] (rows sum to 1) of a state batch [B, 4], or of an
        observation batch [B, obs_dim] (its first four values: the scale-free pose)."""
        return torch.softmax(self.logits(obs[..., :N_FEATURES]), dim=-1)


# --- data --------------------------------------------------------------------------------

def rule_paths(states: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Tree action the rule picks for each pose (float [n, 4], pose order, deg/mm) ->
    int64 [n]."""
    ctx = joint_context(scenario)
    return np.array([rule_action(Pose(*map(float, st)), ctx)["path"] for st in states],
                    dtype=np.int64)


def _mid_correction(pose: tuple[float, float, float, float], rng: np.random.Generator,
                    scenario: Scenario) -> tuple[float, float, float, float]:
    """A pose part-way through a correction: tilts and offsets shrunk independently.

    A proportional corrector shrinks an error by a roughly constant factor per step, so it
    spends about as many steps per decade of error: the factor is log-uniform over
    ``SHRINK_DECADES`` decades (3 deg -> 0.03 deg, 0.6 mm -> 6 um: below the vision noise).
    Independent factors, since the rule removes the tilt before it touches the offsets.
    """
    u_tilt, u_off = 10.0 ** rng.uniform(-SHRINK_DECADES, 0.0, size=2)
    t_xz, t_yz, s_x, s_y = pose
    shrunk = (t_xz * u_tilt, t_yz * u_tilt, s_x * u_off, s_y * u_off)
    feasible = scenario.geometry().pose_is_feasible(*shrunk, margin_mm=FEASIBILITY_MARGIN_MM)
    return shrunk if feasible else pose  # a shrunk tilt can rarely push the tip outwards


def draw_prior_states(scenario: Scenario, n: int, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` true states and their vision measurements, float64 [n, 4] each, in pose
    order ``(theta_xz, theta_yz, s_x, s_y)`` (deg, mm).

    Mixture: with probability ``1 - MID_CORRECTION_SHARE`` an initial pose of the scenario,
    else that pose shrunk as in mid-correction (see ``_mid_correction``); feasible in the
    clearance either way. Measured = true + Gaussian vision noise (``scenario.sensing``).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n = {n!r}: expected a positive number of samples")
    true = np.empty((n, N_FEATURES))
    for k in range(n):
        pose = scenario.sample_initial_pose(rng)
        if rng.random() < MID_CORRECTION_SHARE:
            pose = _mid_correction(pose, rng, scenario)
        true[k] = pose
    sn = scenario.sensing
    sigma = np.array([sn.frame_noise_deg, sn.frame_noise_deg,
                      sn.frame_noise_mm, sn.frame_noise_mm])
    return true, true + sigma * rng.standard_normal((n, N_FEATURES))


def _labels(true: np.ndarray, measured: np.ndarray, scenario: Scenario,
            label_source: str) -> np.ndarray:
    if label_source not in LABEL_SOURCES:
        raise ValueError(f"label_source = {label_source!r}: expected one of {LABEL_SOURCES}")
    return rule_paths(measured if label_source == "measured" else true, scenario)


def make_prior_dataset(scenario: Scenario, n: int, rng: np.random.Generator,
                       label_source: LabelSource = "measured"
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Training data: scale-free measured states X float32 [n, 4] and rule paths y int64 [n].

    States as in :func:`draw_prior_states`; ``y`` is the rule on the measured state
    (``label_source="measured"``) or on the true state (``"true"``).
    """
    true, measured = draw_prior_states(scenario, n, rng)
    x = measured / prior_scales(scenario)
    return x.astype(np.float32), _labels(true, measured, scenario, label_source)


# --- training ----------------------------------------------------------------------------

@dataclass(frozen=True)
class PriorReport:
    """Outcome of :func:`train_prior` (plain Python values, so it goes into a checkpoint)."""

    seed: int
    n_train: int
    n_val: int
    epochs: int
    val_accuracy: float
    """Final network vs the validation labels."""
    train_accuracy: float
    """Final network vs the training labels."""
    history: list[dict[str, float]]
    """Per epoch: ``epoch``, ``train_loss`` and ``train_accuracy`` (running, over the
    epoch's batches) and ``val_accuracy`` (after the epoch)."""
    label_noise_ceiling: float = math.nan
    """Rule on measured vs rule on true validation states: how often acting on the
    measurement picks the path the true state calls for."""
    val_accuracy_true: float = math.nan
    """Final network vs the rule on the true validation states."""
    label_source: str = "measured"
    class_counts: list[int] = dataclasses.field(default_factory=list)
    """Training labels per path (0..3)."""
    hidden: int = 64
    lr: float = 1e-3
    batch_size: int = 64


def _check_positive(**values: Any) -> None:
    for name, v in values.items():
        ok = (isinstance(v, int) and not isinstance(v, bool) and v >= 1) if name != "lr" \
            else (isinstance(v, int | float) and math.isfinite(v) and v > 0)
        if not ok:
            raise ValueError(f"{name} = {v!r}: expected a positive "
                             f"{'number' if name == 'lr' else 'int'}")


def _accuracy(net: PriorNet, x: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        return float((net.logits(x).argmax(dim=-1) == y).float().mean())


def _split(n: int, k: int) -> list[int]:
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def _dataset(scenarios: Sequence[Scenario], n: int, rng: np.random.Generator,
             label_source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scale-free measured states [n, 4], their labels, the true-state rule's labels and
    the measured-state rule's labels (the last two for the label-noise ceiling), ``n``
    split evenly over ``scenarios``."""
    parts = []
    for scenario, size in zip(scenarios, _split(n, len(scenarios)), strict=True):
        if size == 0:
            continue
        true, meas = draw_prior_states(scenario, size, rng)
        parts.append((meas / prior_scales(scenario), _labels(true, meas, scenario, label_source),
                      rule_paths(true, scenario), rule_paths(meas, scenario)))
    return tuple(np.concatenate(cols) for cols in zip(*parts, strict=True))  # type: ignore


def train_prior(scenarios: Scenario | Sequence[Scenario], seed: int, n_train: int = 4000,
                n_val: int = 1000, epochs: int = 50, lr: float = 1e-3, batch_size: int = 64,
                hidden: int = 64, label_source: LabelSource = "measured", num_threads: int = 1
                ) -> tuple[PriorNet, PriorReport]:
    """Train a :class:`PriorNet` with Adam and cross-entropy; deterministic for a seed.

    Data from ``np.random.default_rng(seed)`` (train, then validation states, split evenly
    over the scenarios); weights from ``torch.manual_seed(seed)``. Torch runs on
    ``num_threads`` threads meanwhile (the previous setting is restored): results are
    bit-identical for the same thread count.
    """
    _check_positive(n_train=n_train, n_val=n_val, epochs=epochs, lr=lr,
                    batch_size=batch_size, num_threads=num_threads)
    if isinstance(label_source, str) and label_source not in LABEL_SOURCES:
        raise ValueError(f"label_source = {label_source!r}: expected one of {LABEL_SOURCES}")
    group = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    if not group:
        raise ValueError("train_prior: expected at least one scenario")
    rng = np.random.default_rng(seed)
    x_tr_np, y_tr, _, _ = _dataset(group, n_train, rng, label_source)
    x_va_np, y_va, y_va_true, y_va_meas = _dataset(group, n_val, rng, label_source)
    ceiling = float(np.mean(y_va_meas == y_va_true))

    x_tr, x_va = (torch.as_tensor(a, dtype=torch.float32) for a in (x_tr_np, x_va_np))
    t_tr, t_va, t_va_true = (torch.as_tensor(a) for a in (y_tr, y_va, y_va_true))
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        torch.manual_seed(seed)
        net = PriorNet(np.ones(N_FEATURES), hidden)  # the inputs are scale-free already
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        history: list[dict[str, float]] = []
        for epoch in range(1, epochs + 1):
            loss_sum, correct = 0.0, 0
            for idx in np.array_split(rng.permutation(n_train), math.ceil(n_train / batch_size)):
                xb, yb = x_tr[idx], t_tr[idx]
                logits = net.logits(xb)
                # Cross-entropy of the softmax output, computed from logits for stability.
                loss = F.cross_entropy(logits, yb)
                opt.zero_grad()
                loss.backward()
                opt.step()
                loss_sum += loss.item() * len(idx)
                correct += int((logits.argmax(dim=-1) == yb).sum())
            history.append({"epoch": epoch, "train_loss": loss_sum / n_train,
                            "train_accuracy": correct / n_train,
                            "val_accuracy": _accuracy(net, x_va, t_va)})
        report = PriorReport(
            seed=seed, n_train=n_train, n_val=n_val, epochs=epochs,
            val_accuracy=history[-1]["val_accuracy"],
            train_accuracy=_accuracy(net, x_tr, t_tr), history=history,
            label_noise_ceiling=ceiling, val_accuracy_true=_accuracy(net, x_va, t_va_true),
            label_source=label_source,
            class_counts=[int(v) for v in np.bincount(y_tr, minlength=N_PATHS)],
            hidden=hidden, lr=float(lr), batch_size=batch_size)
    finally:
        torch.set_num_threads(prev_threads)
    net.eval()
    return net, report


# --- the model-driven prior --------------------------------------------------------------

#: Probability the model-driven prior leaves to each tree action it does not choose, so
#: that the policy can still learn to prefer another (a product of experts cannot undo 0).
MODEL_PRIOR_FLOOR = 0.02


class ModelPrior:
    """The contact-aware controller (``twin.controllers.geometric_action``) as a prior: path
    probabilities *and* magnitudes, from the observation alone (estimate and context).

    ``__call__(obs)`` with raw observations float32 [B, obs_dim] laid out by ``layout``
    returns ``Advice(probs [B, 4], mean [B, 4, 2])``: ``probs`` puts ``1 - 3 floor`` on the
    controller's tree action and ``floor`` on each other; ``mean`` holds per tree action
    the magnitudes the model asks for under each root: the rotation it plans (rotation
    leaves) and the translation to the centre (translation leaves), so a residual policy
    that takes another path still starts from the model's magnitudes for it. The batch is
    computed at once (``twin.controllers.geometric_batch``).
    """

    def __init__(self, layout: ObservationLayout, floor: float = MODEL_PRIOR_FLOOR) -> None:
        if not 0.0 < floor < 1.0 / N_PATHS:
            raise ValueError(f"floor = {floor}: expected 0 < floor < {1.0 / N_PATHS}")
        self.layout, self.floor = layout, floor

    def __call__(self, obs: torch.Tensor) -> Advice:
        rows = obs.detach().cpu().numpy().astype(np.float64)
        estimates, contexts = self.layout.decode_batch(rows)
        paths, rotate, translate = geometric_batch(estimates, contexts)
        by_leaf = {"M_y": rotate[:, 0], "M_x": rotate[:, 1], "T_x": translate[:, 0],
                   "T_y": translate[:, 1]}
        mean = np.stack([np.stack([by_leaf[x], by_leaf[y]], axis=1) for x, y in TREE_ACTIONS],
                        axis=1)  # [N, 4 tree actions, 2 roots]
        probs = torch.full((len(rows), N_PATHS), self.floor)
        probs[torch.arange(len(rows)), torch.as_tensor(paths)] = 1.0 - (N_PATHS - 1) * self.floor
        return Advice(probs, torch.from_numpy(mean.astype(np.float32)))


# --- checkpoints -------------------------------------------------------------------------

def save_prior(path: str | Path, net: PriorNet, report: PriorReport) -> None:
    """Write ``net`` and ``report`` to ``path`` as a plain dict (``torch.save``, atomic)."""
    data = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "config": {"hidden": net.hidden, "n_features": N_FEATURES, "n_paths": N_PATHS},
            "state_dict": net.state_dict(), "report": dataclasses.asdict(report)}
    save_torch(Path(path), data)


def load_prior(path: str | Path) -> tuple[PriorNet, PriorReport]:
    """Read a checkpoint of :func:`save_prior`; ``ValueError`` naming the file and the
    problem when it is missing, unreadable or not a compatible prior checkpoint."""
    data = read_checkpoint(path, "prior checkpoint", CHECKPOINT_FORMAT,
                           ("config", "state_dict", "report"), CHECKPOINT_VERSION)

    def fail(problem: str) -> ValueError:
        return ValueError(f"prior checkpoint {str(path)!r}: {problem}")

    config, state = data["config"], data["state_dict"]
    expected = {"n_features": N_FEATURES, "n_paths": N_PATHS}
    if not isinstance(config, dict) or any(config.get(k) != v for k, v in expected.items()):
        raise fail(f"config {config!r} does not match {expected} (4 features, 4 paths)")
    try:
        net = PriorNet(state["scales"], hidden=config["hidden"])
        net.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise fail(f"incompatible weights ({type(exc).__name__}: {exc})") from exc
    try:
        report = PriorReport(**data["report"])
    except TypeError as exc:
        raise fail(f"incompatible report ({exc})") from exc
    net.eval()
    return net, report


# --- command line ------------------------------------------------------------------------

def _summary(report: PriorReport) -> str:
    return (f"labels from the rule on the {report.label_source} state: "
            f"val accuracy {report.val_accuracy:.3f} (train {report.train_accuracy:.3f}); "
            f"vs the true-state rule {report.val_accuracy_true:.3f}; label-noise ceiling "
            f"{report.label_noise_ceiling:.3f}; train labels per path {report.class_counts}")


def main(argv: Sequence[str] | None = None) -> None:
    """Train on the default scenario with the paper's sizes and print the reports."""
    parser = argparse.ArgumentParser(prog="python -m agent.prior", description=main.__doc__)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--labels", choices=(*LABEL_SOURCES, "both"), default="both")
    parser.add_argument("--out", type=Path, help="save the checkpoint here (one label source)")
    args = parser.parse_args(argv)
    if args.out is not None and args.labels == "both":
        parser.error("--out needs --labels measured or --labels true")
    scenario = load_default_scenario()
    print(f"tree actions: {list(TREE_ACTIONS)}; n_train 4000, n_val 1000, 50 epochs, "
          f"seed {args.seed}")
    for source in LABEL_SOURCES if args.labels == "both" else (args.labels,):
        net, report = train_prior(scenario, args.seed, label_source=source)
        print(_summary(report))
        if args.out is not None:
            save_prior(args.out, net, report)
            print(f"saved {args.out}")


if __name__ == "__main__":
    main()
