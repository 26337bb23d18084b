"""Prior network of the probabilistic tree: measured state -> probability of each path.

Paper 4.1.2 and section 5: a 3-layer fully connected network (ReLU, ReLU, softmax) maps
the state ``(theta_yz, theta_xz, S_y, S_x)`` to the probabilities of the four tree paths
(``twin.env.TREE_PATHS``), trained with cross-entropy on 4000 samples labelled by the
prior-knowledge rule (19), validated on 1000 (the paper reports 70.9 % after 50 epochs).

Labels come from the scripted rule ``twin.policies.rule_action`` (rotate about the axis of
the larger tilt while a tilt exceeds half the tolerance, else translate the larger offset).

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
from twin.env import OBS_LIMITS, TREE_PATHS
from twin.policies import rule_action
from twin.scenario import FEASIBILITY_MARGIN_MM, Scenario, load_default_scenario

LabelSource = Literal["measured", "true"]
LABEL_SOURCES: tuple[str, ...] = ("measured", "true")
N_FEATURES = 4
N_PATHS = len(TREE_PATHS)
#: Share of training states drawn mid-correction (the rest are initial poses).
MID_CORRECTION_SHARE = 0.5
#: Mid-correction errors are the initial ones times 10**U(-SHRINK_DECADES, 0).
SHRINK_DECADES = 2.0
CHECKPOINT_FORMAT = "bolttwin.prior"
CHECKPOINT_VERSION = 1


def prior_scales(scenario: Scenario) -> np.ndarray:
    """Input scales, float32 [4] in observation order: the clearance's max tilt (deg) for
    both angles, the radial clearance (mm) for both offsets, so inputs are O(1)."""
    geo = scenario.geometry()
    t, c = geo.max_tilt_deg, geo.radial_clearance_mm
    return np.array([t, t, c, c], dtype=np.float32)


class PriorNet(nn.Module):
    """Measured state (float [B, 4], observation order) -> path probabilities [B, 4].

    ``Linear-ReLU-Linear-ReLU-Linear-softmax``; inputs are divided by ``scales`` (a buffer,
    so it travels with the ``state_dict``).
    """

    def __init__(self, scales: Sequence[float] | np.ndarray | torch.Tensor,
                 hidden: int = 64) -> None:
        super().__init__()
        if isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1:
            raise ValueError(f"hidden = {hidden!r}: expected a positive int")
        s = torch.as_tensor(np.asarray(scales, dtype=np.float32)).reshape(-1)
        if s.numel() != N_FEATURES or not bool(torch.all(torch.isfinite(s) & (s > 0))):
            raise ValueError(f"scales = {s.tolist()}: expected {N_FEATURES} positive finite "
                             "values (theta_yz, theta_xz, s_y, s_x)")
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
        """Path probabilities [B, 4] (rows sum to 1) of a state batch [B, 4]."""
        return torch.softmax(self.logits(obs), dim=-1)


# --- data --------------------------------------------------------------------------------

def rule_paths(states: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Path the prior-knowledge rule picks for each state (float [n, 4]) -> int64 [n]."""
    return np.array([rule_action(s, scenario)["path"] for s in states], dtype=np.int64)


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
    """``n`` true states and their vision measurements, float64 [n, 4] each, in
    observation order ``(theta_yz, theta_xz, s_y, s_x)``.

    Mixture: with probability ``1 - MID_CORRECTION_SHARE`` an initial pose of the scenario,
    else that pose shrunk as in mid-correction (see ``_mid_correction``); feasible in the
    clearance either way. Measured = true + Gaussian vision noise (``scenario.sensing``),
    clipped to the observation box like ``BoltPostureEnv``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n = {n!r}: expected a positive number of samples")
    true = np.empty((n, N_FEATURES))
    for k in range(n):
        pose = scenario.sample_initial_pose(rng)
        if rng.random() < MID_CORRECTION_SHARE:
            pose = _mid_correction(pose, rng, scenario)
        t_xz, t_yz, s_x, s_y = pose
        true[k] = (t_yz, t_xz, s_y, s_x)  # pose order -> observation order
    sn = scenario.sensing
    sigma = np.array([sn.vision_noise_deg, sn.vision_noise_deg,
                      sn.vision_noise_mm, sn.vision_noise_mm])
    measured = np.clip(true + sigma * rng.standard_normal((n, N_FEATURES)),
                       -OBS_LIMITS, OBS_LIMITS)
    return true, measured


def _labels(true: np.ndarray, measured: np.ndarray, scenario: Scenario,
            label_source: str) -> np.ndarray:
    if label_source not in LABEL_SOURCES:
        raise ValueError(f"label_source = {label_source!r}: expected one of {LABEL_SOURCES}")
    return rule_paths(measured if label_source == "measured" else true, scenario)


def make_prior_dataset(scenario: Scenario, n: int, rng: np.random.Generator,
                       label_source: LabelSource = "measured"
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Training data: measured states X float32 [n, 4] and rule paths y int64 [n].

    States as in :func:`draw_prior_states`; ``y`` is the rule on the measured state
    (``label_source="measured"``) or on the true state (``"true"``).
    """
    true, measured = draw_prior_states(scenario, n, rng)
    return measured.astype(np.float32), _labels(true, measured, scenario, label_source)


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


def train_prior(scenario: Scenario, seed: int, n_train: int = 4000, n_val: int = 1000,
                epochs: int = 50, lr: float = 1e-3, batch_size: int = 64, hidden: int = 64,
                label_source: LabelSource = "measured", num_threads: int = 1
                ) -> tuple[PriorNet, PriorReport]:
    """Train a :class:`PriorNet` with Adam and cross-entropy; deterministic for a seed.

    Data from ``np.random.default_rng(seed)`` (train, then validation states); weights
    from ``torch.manual_seed(seed)``. Torch runs on ``num_threads`` threads meanwhile (the
    previous setting is restored): results are bit-identical for the same thread count.
    """
    _check_positive(n_train=n_train, n_val=n_val, epochs=epochs, lr=lr,
                    batch_size=batch_size, num_threads=num_threads)
    rng = np.random.default_rng(seed)
    tr_true, tr_meas = draw_prior_states(scenario, n_train, rng)
    va_true, va_meas = draw_prior_states(scenario, n_val, rng)
    y_tr = _labels(tr_true, tr_meas, scenario, label_source)
    y_va = _labels(va_true, va_meas, scenario, label_source)
    y_va_true = rule_paths(va_true, scenario)
    ceiling = float(np.mean(rule_paths(va_meas, scenario) == y_va_true))

    x_tr, x_va = (torch.as_tensor(a, dtype=torch.float32) for a in (tr_meas, va_meas))
    t_tr, t_va, t_va_true = (torch.as_tensor(a) for a in (y_tr, y_va, y_va_true))
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        torch.manual_seed(seed)
        net = PriorNet(prior_scales(scenario), hidden)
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


# --- checkpoints -------------------------------------------------------------------------

def save_prior(path: str | Path, net: PriorNet, report: PriorReport) -> None:
    """Write ``net`` and ``report`` to ``path`` as a plain dict (``torch.save``)."""
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": {"hidden": net.hidden, "n_features": N_FEATURES, "n_paths": N_PATHS},
                "state_dict": net.state_dict(), "report": dataclasses.asdict(report)},
               Path(path))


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
    print(f"paths: {list(TREE_PATHS)}; n_train 4000, n_val 1000, 50 epochs, seed {args.seed}")
    for source in LABEL_SOURCES if args.labels == "both" else (args.labels,):
        net, report = train_prior(scenario, args.seed, label_source=source)
        print(_summary(report))
        if args.out is not None:
            save_prior(args.out, net, report)
            print(f"saved {args.out}")


if __name__ == "__main__":
    main()
