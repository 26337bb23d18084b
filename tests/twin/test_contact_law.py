"""The compiled contact law (twin/contact) against the Python reference ContactModel."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from twin.bolt_model import (
    CompiledContact,
    ContactModel,
    _rot_xyz_and_g,
    contact_library_path,
    default_params,
)
from twin.geometry import JointGeometry

N_STATES = 400


def random_contact_states(contact: ContactModel, n: int, seed: int = 0
                          ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(ref, q, q_t) with the shank within microns of the hole edges and the rim of the
    plate: every contact is clear, in its quadratic zone or beyond it, sliding or nearly
    sticking (speeds around the 1 mm/s friction regularisation)."""
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        radius = contact.clearance_m + rng.uniform(-5e-6, 12e-6)
        pose = np.array([radius * np.cos(phi), radius * np.sin(phi), rng.uniform(-6e-6, 6e-6),
                         *rng.uniform(-2e-3, 2e-3, 2), rng.uniform(-1, 1)])
        ref = pose * rng.uniform(0, 1, 6)  # split between reference and displacement
        q_t = np.concatenate([rng.normal(0, 3e-3, 3), rng.normal(0, 0.3, 3)])
        states.append((ref, pose - ref, q_t))
    return states


@pytest.fixture(scope="module")
def contact() -> ContactModel:
    return ContactModel.from_params(default_params())


@pytest.fixture(scope="module")
def compiled(contact: ContactModel) -> CompiledContact:
    return CompiledContact(contact)


def body_state(ref: np.ndarray, q: np.ndarray, q_t: np.ndarray
               ) -> tuple[list[float], list[list[float]], list[float], list[float]]:
    rot, g = _rot_xyz_and_g(*(ref[3:] + q[3:]))
    omega = list(np.asarray(g) @ q_t[3:])
    return list(ref[:3] + q[:3]), rot, list(q_t[:3]), omega


def test_the_library_is_the_built_one() -> None:
    assert contact_library_path().is_file()


def test_random_states_exercise_every_contact(contact: ContactModel) -> None:
    wall = bearing = both = 0
    for ref, q, q_t in random_contact_states(contact, N_STATES):
        w = contact.wrench(*body_state(ref, q, q_t))
        wall += any(w.wall_normal_n)
        bearing += any(w.bearing_normal_n)
        both += any(w.wall_normal_n) and any(w.bearing_normal_n)
    assert min(wall, bearing, both) > 0.2 * N_STATES
    assert wall < N_STATES and bearing < N_STATES  # clear states too


def test_compiled_wrench_equals_the_reference(contact: ContactModel,
                                              compiled: CompiledContact) -> None:
    for ref, q, q_t in random_contact_states(contact, N_STATES):
        state = body_state(ref, q, q_t)
        want, got = contact.wrench(*state), compiled.wrench(*state)
        scale = max(1.0, *np.abs(want.force), *(1e3 * np.abs(want.torque)))
        np.testing.assert_allclose(got.force, want.force, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(got.torque, want.torque, rtol=0, atol=1e-15 * scale)
        np.testing.assert_allclose(got.wall_normal_n, want.wall_normal_n, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(got.bearing_normal_n, want.bearing_normal_n, rtol=1e-12,
                                   atol=1e-12)


def test_compiled_generalized_force_equals_the_reference(contact: ContactModel,
                                                         compiled: CompiledContact) -> None:
    for ref, q, q_t in random_contact_states(contact, N_STATES, seed=1):
        compiled.set_reference(ref)
        want = np.array(contact.generalized(ref, q, q_t))
        got = np.array(compiled.generalized(list(q), list(q_t)))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, *np.abs(want)))


def test_deepest_penetration_equals_the_reference(contact: ContactModel,
                                                  compiled: CompiledContact) -> None:
    for ref, q, q_t in random_contact_states(contact, 100, seed=2):
        compiled.set_reference(ref)
        pos, rot, _, _ = body_state(ref, q, q_t)
        want = (max(contact.wall_penetration(pos, rot)),
                max(contact.bearing_penetration(pos, rot)))
        np.testing.assert_allclose(compiled.deepest_penetration(list(q)), want, rtol=0,
                                   atol=1e-18)


def central_jacobian(contact: ContactModel, ref: np.ndarray, q: np.ndarray, q_t: np.ndarray,
                     f_q: float, f_qt: float) -> np.ndarray:
    """-(f_q dF/dq + f_qt dF/dq_t) of the reference law by central differences."""
    jac = np.zeros((6, 6))
    for which, fac, eps in ((0, f_q, 1e-10), (1, f_qt, 1e-8)):
        if fac == 0.0:
            continue
        for i in range(6):
            plus, minus = [q.copy(), q_t.copy()], [q.copy(), q_t.copy()]
            plus[which][i] += eps
            minus[which][i] -= eps
            jac[:, i] -= fac * (np.array(contact.generalized(ref, *plus))
                                - np.array(contact.generalized(ref, *minus))) / (2 * eps)
    return jac


@pytest.mark.parametrize(("f_q", "f_qt"), [(1.0, 0.0), (0.0, 1.0), (4.2e-5, 8e-3)])
def test_jacobian_matches_central_differences_of_the_reference(
        contact: ContactModel, compiled: CompiledContact, f_q: float, f_qt: float) -> None:
    """Exudyn asks for -(f_q dF/dq + f_qt dF/dq_t); (4.2e-5, 8e-3) is Newmark's pair at
    h = 10 ms. The law is C1 except where a normal force or its damping ramp reaches zero
    or full, which random states miss: there a central difference is good to ~1e-8."""
    touching = 0
    for ref, q, q_t in random_contact_states(contact, 150, seed=3):
        compiled.set_reference(ref)
        jac = compiled.jacobian(list(q), list(q_t), f_q, f_qt).copy()
        fd = central_jacobian(contact, ref, q, q_t, f_q, f_qt)
        if np.abs(fd).max() == 0.0:
            assert np.abs(jac).max() == 0.0  # clear of every contact
            continue
        touching += 1
        np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
    assert touching > 100


def test_other_joints_and_parameters_compile_alike() -> None:
    geometry = JointGeometry.iso("M8", "fine")
    contact = replace(ContactModel.from_params(default_params(
        geometry, friction_wall=0.3, n_bearing_points=12, washer_stiffness_n_per_mm=500.0)),
        width_m=5e-6)
    compiled = CompiledContact(contact)
    for ref, q, q_t in random_contact_states(contact, 100, seed=4):
        compiled.set_reference(ref)
        want = np.array(contact.generalized(ref, q, q_t))
        got = np.array(compiled.generalized(list(q), list(q_t)))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, *np.abs(want)))


def test_the_model_moves_alike_with_either_law() -> None:
    """The standard move (tests/twin/test_bolt_model.py) with the compiled law and with the
    Python reference (finite-difference Jacobian, modified Newton): the Newton iterates
    differ, the trajectories agree to the Newton tolerance."""
    from test_bolt_model import STANDARD_MOVE, TILTED, run_move

    runs = [np.array(run_move(TILTED, STANDARD_MOVE, contact_law=law)[1])
            for law in ("compiled", "python")]
    np.testing.assert_allclose(runs[0][:, :2], runs[1][:, :2], rtol=0, atol=1e-5)  # deg
    np.testing.assert_allclose(runs[0][:, 2:], runs[1][:, 2:], rtol=0, atol=1e-6)  # mm


def test_compiled_outputs_equal_the_reference(contact: ContactModel,
                                              compiled: CompiledContact) -> None:
    for ref, q, q_t in random_contact_states(contact, 100, seed=5):
        compiled.set_reference(ref)
        pos, rot, vel, omega = body_state(ref, q, q_t)
        w = contact.wrench(pos, rot, vel, omega)
        want = (sum(w.wall_normal_n), sum(w.bearing_normal_n),
                max(contact.wall_penetration(pos, rot)),
                max(contact.bearing_penetration(pos, rot)))
        got = compiled.outputs(list(q), list(q_t))
        np.testing.assert_allclose(got[:2], want[:2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[2:], want[2:], rtol=0, atol=1e-18)
