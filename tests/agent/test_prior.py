"""Prior network: output distribution, rule labels, data mixture, determinism, the paper-
sized training on the default scenario, and checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agent.prior import (
    MID_CORRECTION_SHARE,
    SHRINK_DECADES,
    PriorNet,
    _mid_correction,
    draw_prior_states,
    load_prior,
    make_prior_dataset,
    prior_scales,
    rule_paths,
    save_prior,
    train_prior,
)
from twin.scenario import FEASIBILITY_MARGIN_MM, SensingConfig, load_default_scenario

torch.set_num_threads(1)
SCENARIO = load_default_scenario()
NO_NOISE = SCENARIO.model_copy(
    update={"sensing": SensingConfig(vision_noise_mm=0.0, vision_noise_deg=0.0)})
SMALL = {"n_train": 200, "n_val": 50, "epochs": 2, "batch_size": 32}


# --- network ---------------------------------------------------------------------------


def test_output_is_a_distribution_over_four_paths() -> None:
    torch.manual_seed(0)
    net = PriorNet(prior_scales(SCENARIO))
    probs = net(torch.randn(7, 4) * torch.tensor([3.0, 3.0, 0.6, 0.6]))
    assert probs.shape == (7, 4)
    assert bool((probs >= 0).all())
    torch.testing.assert_close(probs.sum(dim=-1), torch.ones(7))


def test_inputs_are_divided_by_the_stored_scales() -> None:
    scales = prior_scales(SCENARIO)
    geo = SCENARIO.geometry()
    np.testing.assert_allclose(scales, [geo.max_tilt_deg, geo.max_tilt_deg,
                                        geo.radial_clearance_mm, geo.radial_clearance_mm],
                               rtol=1e-6)
    np.testing.assert_allclose(scales, [4.289, 4.289, 0.75, 0.75], atol=1e-3)  # M12 medium
    net = PriorNet(scales, hidden=8)
    assert "scales" in net.state_dict()
    x = torch.tensor([[4.289, -2.0, 0.75, 0.1]])
    torch.testing.assert_close(net.logits(x), net.layers(x / torch.as_tensor(scales)))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"scales": [1.0, 1.0, 1.0]}, "4 positive finite"),
    ({"scales": [1.0, 0.0, 1.0, 1.0]}, "4 positive finite"),
    ({"scales": [1.0] * 4, "hidden": 0}, "positive int"),
])
def test_bad_network_config_raises(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PriorNet(**kwargs)


# --- labels and data ---------------------------------------------------------------------


def test_rule_paths_per_root_in_pose_order() -> None:
    # (theta_xz, theta_yz, s_x, s_y); tilt threshold = 0.5 * 0.25 deg, per root.
    states = np.array([[2.0, 2.0, 0.0, 0.0],    # both tilted: rotate both -> (M_y, M_x) = 0
                       [2.0, 0.1, 0.0, 0.3],    # only xz tilted -> (M_y, T_y) = 1
                       [0.1, -2.0, 0.3, 0.0],   # only yz tilted -> (T_x, M_x) = 2
                       [0.05, 0.05, -0.3, 0.1],  # upright -> (T_x, T_y) = 3
                       [0.13, 0.0, 0.5, 0.5]])  # just above the threshold in xz -> 1
    np.testing.assert_array_equal(rule_paths(states, SCENARIO), [0, 1, 2, 3, 1])


def test_dataset_shapes_noise_and_labels() -> None:
    rng = np.random.default_rng(1)
    true, measured = draw_prior_states(SCENARIO, 4000, rng)
    assert true.shape == measured.shape == (4000, 4)
    # Vision noise per feature: 0.05 deg on angles, 0.1 mm on offsets.
    np.testing.assert_allclose((measured - true).std(axis=0), [0.05, 0.05, 0.1, 0.1],
                               rtol=0.06)
    geo = SCENARIO.geometry()
    assert all(geo.pose_is_feasible(*t, margin_mm=FEASIBILITY_MARGIN_MM) for t in true)
    # Mixture: share 1/2 initial poses, 1/2 with tilts times u = 10**U(-2, 0), so for an
    # initial max tilt M: P(u M < 0.3) = clip((log10(0.3 / M) + 2) / 2, 0, 1).
    rng_init = np.random.default_rng(9)
    m = np.array([np.abs(SCENARIO.sample_initial_pose(rng_init)[:2]).max()
                  for _ in range(4000)])
    p_shrunk = np.clip((np.log10(0.3 / m) + SHRINK_DECADES) / SHRINK_DECADES, 0.0, 1.0)
    expected = ((1 - MID_CORRECTION_SHARE) * np.mean(m < 0.3)
                + MID_CORRECTION_SHARE * p_shrunk.mean())
    small = np.mean(np.abs(true[:, :2]).max(axis=1) < 0.3)
    assert small == pytest.approx(expected, abs=0.03)
    assert 0.3 < small < 0.45  # vs ~1 % among initial poses alone
    x, y = make_prior_dataset(SCENARIO, 500, np.random.default_rng(2))
    assert x.dtype == np.float32 and x.shape == (500, 4)
    assert y.dtype == np.int64 and set(np.unique(y)) == {0, 1, 2, 3}
    scales = prior_scales(SCENARIO)  # X is scale-free: the rule reads it back in deg/mm
    np.testing.assert_array_equal(y, rule_paths(x * scales, SCENARIO))  # labels: rule on X


def test_true_labels_and_zero_noise() -> None:
    _, y_m = make_prior_dataset(SCENARIO, 300, np.random.default_rng(3), "true")
    true, _ = draw_prior_states(SCENARIO, 300, np.random.default_rng(3))
    np.testing.assert_array_equal(y_m, rule_paths(true, SCENARIO))
    # Without vision noise the measurement is the true state: both label sources agree.
    x0, y0 = make_prior_dataset(NO_NOISE, 300, np.random.default_rng(4))
    x1, y1 = make_prior_dataset(NO_NOISE, 300, np.random.default_rng(4), "true")
    np.testing.assert_array_equal(x0, x1)
    np.testing.assert_array_equal(y0, y1)
    with pytest.raises(ValueError, match="label_source"):
        make_prior_dataset(SCENARIO, 10, np.random.default_rng(0), "noisy")  # type: ignore[arg-type]


def test_mid_correction_shrinks_tilt_and_offset_independently() -> None:
    rng = np.random.default_rng(5)
    pose = (2.0, -1.0, 0.3, 0.2)  # (theta_xz, theta_yz, s_x, s_y)
    for _ in range(200):
        t_xz, t_yz, s_x, s_y = _mid_correction(pose, rng, SCENARIO)
        u_t, u_s = t_xz / 2.0, s_x / 0.3
        assert 10 ** -SHRINK_DECADES <= u_t <= 1.0 and 10 ** -SHRINK_DECADES <= u_s <= 1.0
        assert t_yz == pytest.approx(-1.0 * u_t) and s_y == pytest.approx(0.2 * u_s)
    assert MID_CORRECTION_SHARE == 0.5


# --- training ----------------------------------------------------------------------------


def test_same_seed_same_weights_other_seed_differs() -> None:
    net_a, rep_a = train_prior(SCENARIO, seed=7, **SMALL)
    net_b, rep_b = train_prior(SCENARIO, seed=7, **SMALL)
    net_c, _ = train_prior(SCENARIO, seed=8, **SMALL)
    for (k, a), b in zip(net_a.state_dict().items(), net_b.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert rep_a == rep_b
    assert not torch.equal(net_a.layers[0].weight, net_c.layers[0].weight)
    assert len(rep_a.history) == 2 and rep_a.history[-1]["epoch"] == 2
    assert sum(rep_a.class_counts) == 200


@pytest.mark.parametrize("bad", [{"epochs": 0}, {"n_train": -1}, {"lr": 0.0},
                                 {"batch_size": 1.5}, {"label_source": "noisy"}])
def test_bad_training_arguments_raise(bad: dict) -> None:
    with pytest.raises(ValueError):
        train_prior(SCENARIO, seed=0, **{**SMALL, **bad})


def test_paper_sized_training_on_the_default_scenario() -> None:
    # The paper's sizes: 4000 train, 1000 validation, 50 epochs (about 4 s on one core).
    net, rep = train_prior(SCENARIO, seed=0)
    assert (rep.n_train, rep.n_val, rep.epochs, len(rep.history)) == (4000, 1000, 50, 50)
    # Labels are the rule on the measured input, a deterministic function of it: the fit is
    # near perfect (0.970 at seed 0); the loss falls.
    assert rep.val_accuracy > 0.93
    assert rep.val_accuracy == rep.history[-1]["val_accuracy"]
    assert rep.train_accuracy > 0.93
    assert rep.history[-1]["train_loss"] < 0.5 * rep.history[0]["train_loss"]
    # Against the rule on the true state the net can only match the rule on the noisy
    # measurement: both sit at the label-noise ceiling (0.826 at seed 0).
    assert 0.7 < rep.label_noise_ceiling < 0.95
    assert abs(rep.val_accuracy_true - rep.label_noise_ceiling) < 0.03
    # Every path is represented: rotations dominate, translations ~ 1/4 of the labels.
    assert min(rep.class_counts) > 300
    assert net.training is False


def test_no_noise_ceiling_is_one() -> None:
    _, rep = train_prior(NO_NOISE, seed=0, **SMALL)
    assert rep.label_noise_ceiling == 1.0


# --- checkpoints ---------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path: Path) -> None:
    net, rep = train_prior(SCENARIO, seed=3, **SMALL)
    path = tmp_path / "prior.pt"
    save_prior(path, net, rep)
    net2, rep2 = load_prior(path)
    x = torch.tensor([[0.5, -2.0, 0.1, 0.3], [0.01, 0.02, -0.4, 0.05]])
    assert torch.equal(net(x), net2(x))
    assert rep2 == rep
    assert torch.equal(net2.scales, net.scales)


def test_corrupt_or_missing_file_raises_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"this is not a torch checkpoint")
    with pytest.raises(ValueError, match=r"corrupt\.pt.*not a readable torch file"):
        load_prior(bad)
    with pytest.raises(ValueError, match=r"absent\.pt.*no such file"):
        load_prior(tmp_path / "absent.pt")


def test_foreign_or_incompatible_checkpoint_raises(tmp_path: Path) -> None:
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match=r"other\.pt.*not a prior checkpoint"):
        load_prior(other)
    net, rep = train_prior(SCENARIO, seed=0, **{**SMALL, "hidden": 8})
    path = tmp_path / "mismatch.pt"
    save_prior(path, net, rep)
    data = torch.load(path, weights_only=True)
    data["config"]["hidden"] = 16  # weights are 8 wide
    torch.save(data, path)
    with pytest.raises(ValueError, match=r"mismatch\.pt.*incompatible weights"):
        load_prior(path)
