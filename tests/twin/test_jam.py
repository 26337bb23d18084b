"""Hard pushes into the hole wall end as jams, not as solver failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_bolt_model import STANDARD_MOVE, TILTED

import twin.bolt_model as bolt_model
from twin.bolt_model import BoltModel, BoltModelError, BoltPose, default_params
from twin.env import BoltPostureEnv
from twin.geometry import JointGeometry
from twin.plant import model_params
from twin.scenario import load_scenario

GEO = JointGeometry.iso()
H = 0.01

#: A random full-scale push (bench/jam_soak.py, episode 1694 of seed 0). With Exudyn's
#: default Newton limits (25 iterations, initial residual adapted when it grows) Newton
#: wandered through the step to 0.11 s and accepted a root with the bolt flipped through the
#: wall (846 um penetration); the next step gave up.
FLIP_POSE = BoltPose(0.49781008787052716, -1.8314013115846817, 0.36009718256727796,
                     -0.49091654954065655)
FLIP_SHAFT = [(0.01, 0.105, 0.105), (0.02, 0.305, 0.297684605),
              (0.03, 0.495615162, 0.350738418), (0.04, 0.543717206, 0.350738418),
              (0.05, 0.543717206, 0.350738418), (0.06, 0.469687199, 0.245738418),
              (0.07, 0.447044769, 0.045738418), (0.08, 0.444291978, -0.134003556),
              (0.09, 0.443957303, -0.164243746), (0.1, 0.443916615, -0.164243746),
              (0.11, 0.5489041, -0.059243746), (0.12, 0.677968486, 0.140756254)]


def plausible(model: BoltModel) -> bool:
    out = model.outputs()
    tilt = max(abs(out.pose.theta_xz_deg), abs(out.pose.theta_yz_deg))
    return (out.wall_penetration_mm < 0.02 and out.bearing_penetration_mm < 0.02
            and tilt < GEO.max_tilt_deg + 0.5)


def test_the_push_that_flipped_the_bolt_stays_physical() -> None:
    model = BoltModel(default_params())
    model.reset(FLIP_POSE)
    for t, x, y in FLIP_SHAFT:
        model.advance_to(t, (x, y))
        assert plausible(model), model.outputs()
    assert model.outputs().wall_force_n > 5.0  # pressed against the wall


def standard_move(fail_call: int | None) -> tuple[np.ndarray, list[int]]:
    """End pose of the standard move, the solve attempt number ``fail_call`` reported as a
    give-up; also the sub-step count of every attempt."""
    model = BoltModel(default_params())
    model.reset(TILTED)
    solve, calls = model._solve, []

    def solve_or_fail(t_end_s: float, n: int) -> str:
        calls.append(n)
        return "injected give-up" if len(calls) == fail_call else solve(t_end_s, n)

    model._solve = solve_or_fail  # type: ignore[method-assign]
    for k in range(1, 41):
        f = min(1.0, k / 20)
        model.advance_to(k * H, (f * STANDARD_MOVE[0], f * STANDARD_MOVE[1]))
    return np.array(model.outputs().pose), calls


def test_a_failed_step_is_integrated_again_with_finer_steps() -> None:
    """The 10th step's first try fails: that step is redone from its start with 8 sub-steps
    and the settled end state is the same."""
    plain, calls = standard_move(None)
    assert calls == [1] * 40
    retried, calls = standard_move(10)
    assert calls == [1] * 10 + [8] + [1] * 30
    change = np.abs(np.array(TILTED) - plain)
    assert np.all(np.abs(retried - plain) <= 1e-6 * change + 1e-12)


def test_a_step_implausible_at_every_refinement_raises(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    model = BoltModel(default_params())
    model.reset(FLIP_POSE)
    monkeypatch.setattr(bolt_model, "IMPLAUSIBLE_PENETRATION_M", -1.0)  # everything is
    with pytest.raises(BoltModelError, match=r"64 sub-steps.*implausible"):
        model.advance_to(0.01, (0.1, 0.1))


@pytest.mark.parametrize("plant", ["inprocess", "fmu"])
def test_full_scale_pushes_end_as_jams(plant: str, fmu_dir) -> None:  # type: ignore[no-untyped-def]
    """Diagonal full-scale shaft moves (the corners of the action box) from random poses:
    every episode ends by the task's own rules, none by a plant error."""
    env = BoltPostureEnv(action_type="shaft", plant=plant)  # type: ignore[arg-type]
    rng = np.random.default_rng(7)
    outcomes = []
    for seed in range(12):
        env.reset(seed=seed)
        for _ in range(env.max_steps):
            action = rng.choice([-1.0, 1.0], 2).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            assert info["wall_penetration_mm"] < 0.02
            if terminated or truncated:
                break
        outcomes.append(info["failure"])
    env.close()
    assert "plant_error" not in outcomes
    assert outcomes.count("jam") >= 8


GASKET = Path(__file__).resolve().parents[2] / "scenarios" / "m16_coarse_gasket.yaml"


def random_tree_failures(seeds: range) -> tuple[list[str | None], float]:
    """Uniform random tree actions on the M16 gasket joint (in-process): each episode's
    failure and the deepest bearing compression seen (mm)."""
    env = BoltPostureEnv(load_scenario(str(GASKET)), plant="inprocess")
    failures, deepest = [], 0.0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        for _ in range(env.max_steps):
            action = {"path": int(rng.integers(4)),
                      "magnitude": rng.uniform(-1.0, 1.0, 2).astype(np.float32)}
            _, _, terminated, truncated, info = env.step(action)
            if not info["failure"]:
                bolt = env.plant.bolt  # type: ignore[attr-defined]
                deepest = max(deepest, bolt.bearing_penetration_mm())
            if terminated or truncated:
                break
        failures.append(info["failure"])
    env.close()
    return failures, deepest


def test_the_implausible_depth_of_a_bearing_point_follows_its_stiffness() -> None:
    # Steel: 1 kN at 10 kN/mm is 0.1 mm, the wall's depth (the default twin is unchanged).
    assert BoltModel(default_params()).implausible_depths_m() == (1e-4, 1e-4)
    # The 2 mm gasket (0.24 kN/mm a point): 1 kN would be 4.1 mm, past its thickness.
    soft = BoltModel(model_params(load_scenario(str(GASKET))))
    assert bolt_model.IMPLAUSIBLE_BEARING_FORCE_N / soft.contact.k_bearing == pytest.approx(
        4.1e-3)
    assert soft.implausible_depths_m() == (1e-4, pytest.approx(2e-3))


def test_a_compressed_gasket_is_a_contact_state_not_a_solver_failure(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Random tree actions on the M16 gasket joint press the soft gasket by more than
    0.1 mm (24 N a bearing point): the episodes end by the task's rules. With the depth
    limit the wall has (0.1 mm, 2 kN there) the same episodes ended as plant errors."""
    failures, deepest = random_tree_failures(range(4))
    assert "plant_error" not in failures and deepest > 0.1
    monkeypatch.setattr(bolt_model, "IMPLAUSIBLE_BEARING_FORCE_N", 0.0)
    assert "plant_error" in random_tree_failures(range(4))[0]
