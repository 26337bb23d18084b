"""The BoltExudyn FMU is a thin wrapper: same trajectory as the in-process model."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from twin.bolt_model import BoltModel, BoltPose, default_params
from twin.cosim import CoSimulation
from twin.fmu import CoSimFMU

OUTPUTS = ("theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm", "contact_force_n")
POSE = BoltPose(2.5, -1.0, 0.45, -0.1)
H = 0.01


def shaft(k: int) -> tuple[float, float]:
    """A move that pivots, slides and presses: exercises contact and friction."""
    f = min(1.0, k / 20)
    return -1.2 * f, 0.4 * f


@pytest.fixture()
def bolt(fmu_path) -> CoSimFMU:  # type: ignore[no-untyped-def]
    fmu = CoSimFMU(fmu_path("BoltExudyn"), "bolt")
    yield fmu
    fmu.close()


def start(fmu: CoSimFMU, pose: BoltPose, joint: dict[str, float] | None = None) -> None:
    params = {**dict(zip(("theta_xz0_deg", "theta_yz0_deg", "s_x0_mm", "s_y0_mm"), pose,
                         strict=True)), **(joint or {})}
    if fmu.instantiated:
        fmu.reset()
    else:
        fmu.instantiate()
    fmu.setup(0.0, params)


def fmu_run(fmu: CoSimFMU, steps: int, k0: int = 0) -> np.ndarray:
    rows = []
    for k in range(k0, k0 + steps):
        fmu.set_real(["shaft_x_mm", "shaft_y_mm"], shaft(k + 1))
        fmu.do_step(k * H, H)
        rows.append(fmu.get_real(list(OUTPUTS)))
    return np.array(rows)


def test_fmpy_validate_reports_nothing(fmu_path) -> None:  # type: ignore[no-untyped-def]
    assert validate_fmu(str(fmu_path("BoltExudyn"))) == []


def test_the_fmu_names_only_the_platform_its_contact_law_was_built_for(
        fmu_path) -> None:  # type: ignore[no-untyped-def]
    """pythonfmu packs its Windows wrapper too; the compiled law in the resources is this
    platform's alone, so no other platform's binary may tell a tool the FMU runs there."""
    import zipfile

    from fmpy import platform

    with zipfile.ZipFile(fmu_path("BoltExudyn")) as zf:
        binaries = [n for n in zf.namelist() if n.startswith("binaries/")]
        assert "resources/twin/bolt_contact.so" in zf.namelist()
    assert binaries == [f"binaries/{platform}/BoltExudyn.so"]


def test_fmu_trajectory_equals_in_process_model(bolt: CoSimFMU) -> None:
    start(bolt, POSE)
    via_fmu = fmu_run(bolt, 40)
    model = BoltModel(default_params())
    model.reset(POSE)
    rows = []
    for k in range(40):
        model.advance_to(k * H + H, shaft(k + 1))  # the FMU is told t_k + h as well
        rows.append([*model.pose(), sum(model.contact_forces_n())])
    np.testing.assert_allclose(via_fmu, np.array(rows), rtol=0, atol=1e-9)
    assert via_fmu[-1, 0] < 0.5 * POSE.theta_xz_deg  # the move did correct the tilt


def test_reset_gives_a_new_episode_without_reextracting(bolt: CoSimFMU) -> None:
    start(bolt, POSE)
    first = fmu_run(bolt, 10)
    unzip = bolt.unzip_dir
    start(bolt, BoltPose(0.0, 0.0, 0.3, 0.0))
    assert bolt.get_real(["s_x_mm"]) == pytest.approx([0.3])
    start(bolt, POSE)
    np.testing.assert_array_equal(fmu_run(bolt, 10), first)
    assert bolt.unzip_dir == unzip and Path(unzip).is_dir()


#: A second joint model for the FMUs' parameters (the spare models are kept per parameters).
SOFT = {"socket_stiffness_n_per_mm": 150.0, "friction_wall": 0.3}


def model_run(pose: BoltPose, steps: int, **overrides: float) -> np.ndarray:
    """``fmu_run`` on a freshly built in-process model."""
    model = BoltModel(default_params(**overrides))
    model.reset(pose)
    rows = []
    for k in range(steps):
        model.advance_to(k * H + H, shaft(k + 1))
        rows.append([*model.pose(), sum(model.contact_forces_n())])
    return np.array(rows)


def lockstep_run(fmus: list[CoSimFMU], steps: int) -> list[np.ndarray]:
    """``fmu_run`` of several FMUs at once, one communication step of each in turn."""
    rows: list[list[list[float]]] = [[] for _ in fmus]
    for k in range(steps):
        for fmu, out in zip(fmus, rows, strict=True):
            fmu.set_real(["shaft_x_mm", "shaft_y_mm"], shaft(k + 1))
            fmu.do_step(k * H, H)
            out.append(fmu.get_real(list(OUTPUTS)))
    return [np.array(r) for r in rows]


def test_resets_hand_the_model_on_and_never_share_a_live_one(
        fmu_path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    # PythonFMU answers fmi2Reset with a new slave instance; the one that goes hands its
    # model (and Exudyn system) to the next instance of the same joint. Two instances
    # alive at once, stepped in turns, reset in turns and switching between two joints,
    # must each still run exactly like a freshly built model.
    poses = [POSE, BoltPose(-1.0, 0.5, -0.2, 0.1), BoltPose(0.0, 0.0, 0.3, 0.0)]
    joints: list[dict[str, float]] = [{}, SOFT]
    fresh = {(i, j): model_run(pose, 8, **joint) for i, pose in enumerate(poses)
             for j, joint in enumerate(joints)}
    assert not np.array_equal(fresh[0, 0], fresh[0, 1])  # the joints differ in the run
    fmus = [CoSimFMU(fmu_path("BoltExudyn"), name) for name in ("a", "b")]
    module = sys.modules.get("BoltExudyn")
    built: list[object] = []  # what each system build placed

    joint_pairs = [(0, 0), (0, 1), (1, 1), (1, 0)]  # the same joint at once, and not

    def run_round(r: int) -> None:
        episodes = [((r + f) % 3, joint_pairs[r % 4][f]) for f in range(len(fmus))]
        for fmu, (i, j) in zip(fmus, episodes, strict=True):
            start(fmu, poses[i], joints[j])
        runs = lockstep_run(fmus, 8)
        for run, (i, j) in zip(runs, episodes, strict=True):
            np.testing.assert_array_equal(run, fresh[i, j])

    try:
        for r in range(8):  # every pair of joints: spares enough exist after
            run_round(r)
        module = sys.modules["BoltExudyn"]
        create = module.BoltModel._create
        monkeypatch.setattr(module.BoltModel, "_create",
                            lambda self, placed: (built.append(placed), create(self, placed)))
        for r in range(8, 16):
            run_round(r)
        assert built == []  # every reset reused a model of its joint
    finally:
        for fmu in fmus:
            fmu.close()
    assert 2 <= len(module._SPARE_MODELS) <= module._SPARE_MODELS.maxlen


def test_fmu_state_restore_continues_the_trajectory(bolt: CoSimFMU) -> None:
    sim = CoSimulation({"bolt": bolt}, [], H)
    sim.initialize({"bolt": dict(zip(("theta_xz0_deg", "theta_yz0_deg", "s_x0_mm", "s_y0_mm"),
                                     POSE, strict=True))})
    for k in range(10):
        sim.set_inputs("bolt", dict(zip(("shaft_x_mm", "shaft_y_mm"), shaft(k + 1),
                                        strict=True)))
        sim.step()
    snap = sim.snapshot()
    runs = []
    for _ in range(2):
        sim.restore(snap)
        rows = []
        for k in range(10, 15):
            sim.set_inputs("bolt", dict(zip(("shaft_x_mm", "shaft_y_mm"), shaft(k + 1),
                                            strict=True)))
            sim.step()
            rows.append(sim.outputs("bolt", OUTPUTS))
        runs.append(np.array(rows))
    assert sim.k == 15
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-7)


def test_a_state_restores_its_joint_into_an_instance_of_another(bolt: CoSimFMU) -> None:
    start(bolt, POSE, SOFT)
    fmu_run(bolt, 5)
    saved = bolt.get_state()
    start(bolt, POSE)  # the default joint: the instance's model is now another
    fmu_run(bolt, 3)
    bolt.set_state(saved)
    np.testing.assert_array_equal(fmu_run(bolt, 5, k0=5), model_run(POSE, 10, **SOFT)[5:])


FRESH_RUN = """
import sys
import numpy as np
from fmpy import simulate_fmu
shaft = np.array([(0.0, 0.0, 0.0), (0.2, -1.2, 0.4)],
                 dtype=[("time", float), ("shaft_x_mm", float), ("shaft_y_mm", float)])
res = simulate_fmu(sys.argv[1], stop_time=0.3, step_size=0.01, input=shaft,
                   start_values={"theta_xz0_deg": 2.5, "theta_yz0_deg": -1.0, "s_x0_mm": 0.45,
                                 "s_y0_mm": -0.1},
                   output=["theta_xz_deg", "contact_force_n"])
model = sys.modules["twin.bolt_model"]
print(model.__file__)
print(model._LIBRARY[0]._name)
print(max(res["contact_force_n"]), res["theta_xz_deg"][-1])
"""


def test_fmu_runs_from_its_own_files(fmu_path, tmp_path: Path  # type: ignore[no-untyped-def]
                                     ) -> None:
    """A fresh process (no twin imported, no build/ folder in reach): the model source and
    the compiled contact law both come from the FMU's resources."""
    fmu = tmp_path / "BoltExudyn.fmu"
    fmu.write_bytes(fmu_path("BoltExudyn").read_bytes())
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", FRESH_RUN, str(fmu)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    module, library, values = proc.stdout.strip().splitlines()[-3:]
    for path in (module, library):
        assert "resources/twin/" in path and not path.startswith(str(Path.cwd()))
    assert library.endswith("bolt_contact.so")
    max_force, tilt = map(float, values.split())
    assert max_force > 0.0 and tilt < 0.5 * POSE.theta_xz_deg  # contact, tilt corrected
