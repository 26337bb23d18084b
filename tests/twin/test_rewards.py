"""Reward mechanisms and posture loss: hand-computed values, clipping, monotonicity."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from twin.geometry import JointGeometry
from twin.rewards import (
    HIERARCHICAL_LEVELS,
    LOSS_MAX,
    REWARDS,
    Normalisation,
    adaptive,
    get_reward,
    hierarchical,
    linear,
    normalised_error,
    posture_loss,
    sparse,
)

GEO = JointGeometry.iso()  # M12, ISO 273 medium (13.5 mm), 20 mm plate


# --- normalisation and loss -------------------------------------------------------------


def test_the_scalar_loss_is_posture_loss_to_the_last_bit() -> None:
    """``Normalisation.loss`` (the environment's per-step path) sums the squares in
    NumPy's order: the same float as ``posture_loss``."""
    rng = np.random.default_rng(0)
    for norm in (Normalisation.paper(GEO), Normalisation.clearance(GEO)):
        for _ in range(20_000):
            v = rng.uniform(-1, 1, 4) * 10.0 ** rng.uniform(-5, 1, 4)
            a, b, c, d = (float(x) for x in v)
            assert norm.loss(a, b, c, d) == posture_loss(a, b, c, d, norm)


def test_normalised_error_order_and_scale() -> None:
    err = normalised_error(1.0, -2.0, 0.3, -0.6, theta_max_deg=4.0, s_max_mm=0.75)
    assert err.shape == (4,)
    np.testing.assert_allclose(err, [0.25, -0.5, 0.4, -0.8])


def test_normalised_error_is_vectorised() -> None:
    theta = np.array([[0.0, 1.0, 2.0]])
    err = normalised_error(theta, 2 * theta, 0.1, np.zeros(3), 2.0, 0.5)
    assert err.shape == (1, 3, 4)
    np.testing.assert_allclose(err[0, 2], [1.0, 2.0, 0.2, 0.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_normalisation_scales_must_be_positive(bad: float) -> None:
    with pytest.raises(ValueError, match="theta_max_deg"):
        normalised_error(1.0, 1.0, 0.0, 0.0, bad, 1.0)
    with pytest.raises(ValueError, match="s_max_mm"):
        Normalisation(theta_max_deg=1.0, s_max_mm=bad)


def test_paper_normalisation_on_default_geometry() -> None:
    norm = Normalisation.paper(GEO)
    assert norm.theta_max_deg == 90.0
    assert norm.s_max_mm == pytest.approx(6.75)  # hole radius
    assert Normalisation.from_name("paper", GEO) == norm


def test_clearance_normalisation_on_default_geometry() -> None:
    norm = Normalisation.clearance(GEO)
    assert norm.theta_max_deg == pytest.approx(math.degrees(math.atan(1.5 / 20.0)))
    assert norm.s_max_mm == pytest.approx(0.75)
    assert Normalisation.from_name("clearance", GEO) == norm
    with pytest.raises(ValueError, match="'paper' or 'clearance'"):
        Normalisation.from_name("unit", GEO)


def test_posture_loss_hand_computed() -> None:
    norm = Normalisation(theta_max_deg=4.0, s_max_mm=0.5)
    # (2/4, 0, 0.3/0.5, 0.4/0.5) = (0.5, 0, 0.6, 0.8): norm sqrt(0.25 + 0.36 + 0.64) = 1.118
    loss = posture_loss(2.0, 0.0, 0.3, -0.4, norm)
    assert isinstance(loss, float)
    assert loss == pytest.approx(math.sqrt(1.25))
    assert posture_loss(0.0, 0.0, 0.0, 0.0, norm) == 0.0


def test_posture_loss_vectorised() -> None:
    norm = Normalisation(theta_max_deg=1.0, s_max_mm=1.0)
    loss = posture_loss(np.array([3.0, 0.0]), np.zeros(2), np.zeros(2), np.array([4.0, 1.0]),
                        norm)
    np.testing.assert_allclose(loss, [5.0, 1.0])


def test_paper_loss_is_tiny_for_realistic_errors() -> None:
    # METHOD.md's note: 3 deg and 0.4 mm give a paper loss far below 1 but O(1) by clearance.
    args = (3.0, 3.0, 0.4, 0.4)
    paper = posture_loss(*args, Normalisation.paper(GEO))
    clearance = posture_loss(*args, Normalisation.clearance(GEO))
    assert paper == pytest.approx(math.hypot(3 / 90, 3 / 90, 0.4 / 6.75, 0.4 / 6.75))
    assert paper < 0.1 < 1.0 < clearance


# --- reward mechanisms ------------------------------------------------------------------


def test_adaptive_hand_computed() -> None:
    assert adaptive(0.0) == 0.0
    assert adaptive(2.0) == pytest.approx(-1.0)
    assert adaptive(1.0, loss_max=2.0) == pytest.approx(math.cos(math.pi / 4) - 1.0)
    assert adaptive(0.5, loss_max=1.0) == pytest.approx(math.cos(math.pi / 4) - 1.0)
    assert LOSS_MAX == 2.0


def test_adaptive_clips_to_zero_and_loss_max() -> None:
    assert adaptive(-0.3) == 0.0
    assert adaptive(5.0) == adaptive(2.0)
    assert adaptive(math.inf) == pytest.approx(-1.0)


def test_linear_hand_computed_and_clipped() -> None:
    assert linear(0.0) == 0.0
    assert linear(0.5, loss_max=2.0) == -0.25
    assert linear(2.0) == -1.0
    assert linear(9.0) == -1.0
    assert linear(-1.0) == 0.0


def test_sparse_rewards_only_success() -> None:
    assert sparse(0.0, success=True) == 1.0
    assert sparse(0.0, success=False) == 0.0
    assert sparse(1.5, True) == 1.0
    assert sparse(0.01) == 0.0


def test_hierarchical_levels() -> None:
    assert hierarchical(0.0) == 0.0
    assert hierarchical(0.19) == 0.0  # below 10 % of L_max = 2
    assert hierarchical(0.2) == pytest.approx(-1 / 3)
    assert hierarchical(0.59) == pytest.approx(-1 / 3)
    assert hierarchical(0.6) == pytest.approx(-2 / 3)
    assert hierarchical(1.2) == -1.0
    assert hierarchical(2.0) == -1.0
    assert hierarchical(10.0) == -1.0
    assert hierarchical(0.5, loss_max=1.0) == pytest.approx(-2 / 3)
    assert len(HIERARCHICAL_LEVELS) == 4


@pytest.mark.parametrize("name", ["adaptive", "linear", "hierarchical"])
def test_shaped_rewards_are_monotone_and_bounded(name: str) -> None:
    reward = get_reward(name)
    values = [reward(loss) for loss in np.linspace(-0.5, 3.0, 201)]
    assert all(b <= a for a, b in itertools.pairwise(values))
    assert max(values) == 0.0
    assert min(values) == pytest.approx(-1.0)


def test_adaptive_is_strictly_decreasing_inside_range() -> None:
    values = [adaptive(loss) for loss in np.linspace(0.0, 2.0, 101)]
    assert all(b < a for a, b in itertools.pairwise(values))


def test_adaptive_flatter_than_linear_near_goal() -> None:
    # Cosine shape: small penalties near the goal, growing slope far from it.
    assert adaptive(0.2) > linear(0.2)
    assert adaptive(1.8) - adaptive(2.0) > linear(1.8) - linear(2.0)


@pytest.mark.parametrize("name", sorted(REWARDS))
def test_rewards_reject_nan_and_bad_loss_max(name: str) -> None:
    reward = REWARDS[name]
    with pytest.raises(ValueError, match="nan"):
        reward(math.nan)
    with pytest.raises(ValueError, match="loss_max"):
        reward(0.1, False, 0.0)


def test_registry_and_lookup() -> None:
    assert set(REWARDS) == {"adaptive", "linear", "sparse", "hierarchical"}
    assert get_reward("adaptive") is adaptive
    with pytest.raises(ValueError, match="adaptive, linear, sparse, hierarchical"):
        get_reward("dense")


@pytest.mark.parametrize("name", sorted(REWARDS))
def test_rewards_return_python_floats(name: str) -> None:
    assert type(REWARDS[name](np.float64(0.3), True)) is float
