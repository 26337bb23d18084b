"""Behaviour of the ServoXY FMU (C, FMI 2.0 co-simulation), driven through twin.fmu."""

from __future__ import annotations

import importlib.util
import math
import struct
import subprocess
import sys
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from twin.fmu import CoSimFMU, FMUCallFailed
from twin.servo import ServoXY

KP, V_MAX, A_MAX, SUBSTEP = 60.0, 20.0, 500.0, 1e-4  # the FMU's defaults
OUTPUTS = ("x_mm", "y_mm", "vx_mm_s", "vy_mm_s")


@pytest.fixture
def servo(servo_fmu_path: Path) -> Iterator[CoSimFMU]:
    with CoSimFMU(servo_fmu_path) as fmu:
        fmu.instantiate()
        yield fmu


def simulate(fmu: CoSimFMU, setpoints: Sequence[tuple[float, float]], h: float,
             t0: float = 0.0) -> np.ndarray:
    """One row (x, y, vx, vy) after each step; ``setpoints[k]`` is applied before step k."""
    inputs, outputs = fmu.refs(["x_set_mm", "y_set_mm"]), fmu.refs(OUTPUTS)
    rows = []
    for k, sp in enumerate(setpoints):
        fmu.write(inputs, sp)
        fmu.do_step(t0 + k * h, h)
        rows.append(list(fmu.read(outputs)))
    return np.array(rows)


def settle_time(x: np.ndarray, target: float, band: float, h: float) -> float:
    """First sample time after which x stays within target +- band (sample i is at (i+1) h)."""
    outside = np.flatnonzero(np.abs(x - target) > band)
    return (outside[-1] + 2) * h if outside.size else h


def test_fmpy_validate_reports_no_problems(servo_fmu_path: Path) -> None:
    assert validate_fmu(str(servo_fmu_path)) == []
    cli = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(servo_fmu_path)],
                         capture_output=True, text=True, check=True)
    assert "No problems found" in cli.stdout


def test_model_description_lists_the_interface(servo: CoSimFMU) -> None:
    expected = {"kp_per_s": "parameter", "v_max_mm_s": "parameter", "a_max_mm_s2": "parameter",
                "substep_s": "parameter", "x0_mm": "parameter", "y0_mm": "parameter",
                "x_set_mm": "input", "y_set_mm": "input", "x_mm": "output", "y_mm": "output",
                "vx_mm_s": "output", "vy_mm_s": "output"}
    assert {n: v.causality for n, v in servo.variables.items()} == expected
    assert servo.can_get_and_set_state
    starts = {v.name: float(v.start) for v in servo.model_description.modelVariables
              if v.start is not None}
    assert starts == {"kp_per_s": 60.0, "v_max_mm_s": 20.0, "a_max_mm_s2": 500.0,
                      "substep_s": 1e-4, "x0_mm": 0.0, "y0_mm": 0.0, "x_set_mm": 0.0,
                      "y_set_mm": 0.0}


def test_2mm_step_settles_at_the_trapezoid_time(servo: CoSimFMU) -> None:
    # Hand computation for a step S = 2 mm with kp = 60/s, v_max = 20 mm/s, a_max = 500 mm/s2:
    # accelerate at a_max to v_max: 0.04 s over v^2/(2a) = 0.4 mm; brake symmetric, 0.04 s and
    # 0.4 mm; cruise the other 1.2 mm at v_max: 0.06 s -> arrival at 0.14 s. The kp term
    # (kp|e| < sqrt(2 a |e|) below 2a/kp^2 = 0.28 mm) only asks for harder braking, which the
    # a_max slew refuses, so braking stays on the a_max parabola: the last 1 % (0.02 mm) takes
    # sqrt(2 * 0.02 / a_max) = 8.94 ms, so the 1 % band is entered at 0.14 - 0.00894 = 0.13106 s.
    servo.setup()
    h = SUBSTEP
    x = simulate(servo, [(2.0, 0.0)] * 3000, h)[:, 0]
    expected = 2 * V_MAX / A_MAX + (2.0 - V_MAX**2 / A_MAX) / V_MAX - math.sqrt(2 * 0.02 / A_MAX)
    assert expected == pytest.approx(0.131056, abs=1e-6)
    assert settle_time(x, 2.0, 0.02, h) == pytest.approx(expected, abs=5 * SUBSTEP)
    assert x.max() <= 2.0 + 1e-12  # never overshoots
    assert x[-1] == pytest.approx(2.0, abs=1e-12)


def test_kp_limited_step_settles_exponentially(servo: CoSimFMU) -> None:
    # kp = 5/s: kp|e| < sqrt(2 a |e|) for |e| < 2a/kp^2 = 40 mm, so after a short a_max ramp the
    # loop follows v = kp e. Ramp ends when a t = kp (S - a t^2 / 2):
    # t_j = (-a + sqrt(a^2 + 2 a kp^2 S)) / (a kp) = 19.09 ms at e_j = S - a t_j^2 / 2 = 1.909 mm;
    # then e = e_j exp(-kp (t - t_j)) reaches 0.02 mm at t_j + ln(e_j / 0.02) / kp = 0.9308 s.
    kp, step = 5.0, 2.0
    servo.setup(parameters={"kp_per_s": kp})
    h = 1e-3
    x = simulate(servo, [(step, 0.0)] * 1500, h)[:, 0]
    t_j = (-A_MAX + math.sqrt(A_MAX**2 + 2 * A_MAX * kp**2 * step)) / (A_MAX * kp)
    e_j = step - A_MAX * t_j**2 / 2
    expected = t_j + math.log(e_j / (0.01 * step)) / kp
    assert expected == pytest.approx(0.9308, abs=1e-4)
    assert settle_time(x, step, 0.01 * step, h) == pytest.approx(expected, abs=1e-3)
    assert np.all(np.diff(x) >= 0)  # monotonic approach


def test_velocity_and_acceleration_never_exceed_their_limits(servo: CoSimFMU) -> None:
    servo.setup()
    h = 1e-3  # 10 sub-steps per communication step
    rng = np.random.default_rng(7)
    # Jumps of up to +-5 mm every 20..80 ms, many of them reversing the motion mid-way.
    setpoints, x_set, y_set = [], 0.0, 0.0
    while len(setpoints) < 4000:
        x_set, y_set = rng.uniform(-5, 5, size=2)
        setpoints += [(x_set, y_set)] * int(rng.integers(20, 80))
    rows = simulate(servo, setpoints, h)
    v = rows[:, 2:]
    accel = np.diff(np.vstack([[0.0, 0.0], v]), axis=0) / h
    assert np.abs(v).max() <= V_MAX + 1e-9
    assert np.abs(v).max() == pytest.approx(V_MAX)  # the limit is actually reached
    assert np.abs(accel).max() <= A_MAX * (1 + 1e-9)
    assert np.abs(accel).max() == pytest.approx(A_MAX)


def test_axes_are_independent(servo: CoSimFMU, servo_fmu_path: Path) -> None:
    servo.setup(parameters={"y0_mm": -1.5})
    only_x = simulate(servo, [(2.0, -1.5)] * 400, 1e-3)
    assert np.all(only_x[:, 1] == -1.5) and np.all(only_x[:, 3] == 0.0)

    with CoSimFMU(servo_fmu_path) as other:
        other.instantiate()
        other.setup(parameters={"y0_mm": -1.5})
        both = simulate(other, [(2.0, 3.0)] * 400, 1e-3)
    assert np.array_equal(both[:, 0], only_x[:, 0])  # x is bit-for-bit unaffected by y
    assert both[-1, 1] == pytest.approx(3.0, abs=1e-9)


@pytest.mark.parametrize(("substep", "n"), [(1e-4, 10), (3e-4, 4), (1e-3, 1), (7e-4, 2)])
def test_communication_step_is_split_into_ceil_h_over_substep(servo: CoSimFMU, substep: float,
                                                              n: int) -> None:
    # From rest, n sub-steps of dt = h/n at full acceleration reach
    # x = sum_i (i a dt) dt = a h^2 (n + 1) / (2 n) and v = a h.
    servo.setup(parameters={"substep_s": substep})
    h = 1e-3
    x, _, vx, _ = simulate(servo, [(5.0, 0.0)], h)[0]
    assert x == pytest.approx(A_MAX * h**2 * (n + 1) / (2 * n), rel=1e-12)
    assert vx == pytest.approx(A_MAX * h, rel=1e-12)


def test_unset_setpoints_hold_the_initial_position(servo: CoSimFMU) -> None:
    servo.setup(parameters={"x0_mm": 1.5, "y0_mm": -2.0})
    assert servo.get_real(["x_set_mm", "y_set_mm"]) == [1.5, -2.0]
    servo.do_step(0.0, 0.01)
    assert servo.get_real(list(OUTPUTS)) == [1.5, -2.0, 0.0, 0.0]


def test_restored_state_reproduces_the_trajectory_exactly(servo: CoSimFMU) -> None:
    servo.setup()
    h = 1e-3
    simulate(servo, [(1.0, -1.0)] * 30, h)
    state = servo.get_state()
    plan = [(3.0, 0.5)] * 40 + [(-2.0, 2.0)] * 60
    first = simulate(servo, plan, h, t0=0.03)
    servo.set_state(state)
    second = simulate(servo, plan, h, t0=0.03)
    servo.set_state(state)  # a state can be restored more than once
    third = simulate(servo, plan, h, t0=0.03)
    servo.free_state(state)
    servo.free_state(state)  # second free is a no-op
    assert np.array_equal(first, second) and np.array_equal(first, third)
    assert not np.array_equal(first[0], first[-1])


def test_serialized_state_round_trips(servo_fmu_path: Path, tmp_path: Path) -> None:
    # Serialization is not wrapped by twin.fmu; exercise it through FMPy directly.
    md = read_model_description(str(servo_fmu_path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(servo_fmu_path), tmp_path),
                      modelIdentifier="ServoXY", instanceName="raw")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    x_set, x, vx = (servo_vr(md, n) for n in ("x_set_mm", "x_mm", "vx_mm_s"))

    def run(k0: int, k1: int) -> list[list[float]]:
        out = []
        for k in range(k0, k1):
            slave.doStep(k * 1e-3, 1e-3)
            out.append(slave.getReal([x, vx]))
        return out

    slave.setReal([x_set], [2.0])
    run(0, 20)
    state = slave.getFMUstate()
    blob = slave.serializeFMUstate(state)
    slave.freeFMUstate(state)
    expected = run(20, 40)
    restored = slave.deSerializeFMUstate(blob)
    slave.setFMUstate(restored)
    again = run(20, 40)
    slave.freeFMUstate(restored)
    with pytest.raises(FMICallException):
        slave.deSerializeFMUstate(b"x" * len(blob))  # not a ServoXY state
    # a ServoXY header over a corrupt life cycle (16-byte header, then int mode, double
    # time): refused, not restored (an out-of-range mode once crashed the next call)
    for offset, value in ((16, struct.pack("<i", 100_000_000)), (16, struct.pack("<i", 4)),
                          (24, struct.pack("<d", math.nan))):
        bad = blob[:offset] + value + blob[offset + len(value):]
        with pytest.raises(FMICallException):
            slave.deSerializeFMUstate(bad)
    for call in (lambda: slave.getReal([x, 999]), lambda: slave.setReal([x_set, 999], [1, 2])):
        with pytest.raises(FMICallException):  # an unknown value reference, named in the log
            call()
    assert slave.getReal([x_set]) == [2.0]  # the rejected set changed nothing
    slave.terminate()
    slave.freeInstance()
    assert again == expected
    assert expected[0] != expected[-1]


def servo_vr(md: object, name: str) -> int:
    return next(v.valueReference for v in md.modelVariables if v.name == name)


def test_nan_setpoint_fails_the_step_and_changes_nothing(servo: CoSimFMU) -> None:
    servo.setup()
    servo.set_real(["x_set_mm", "y_set_mm"], [1.0, 0.0])
    servo.do_step(0.0, 1e-3)
    before = servo.get_real(list(OUTPUTS))
    servo.set_real(["y_set_mm"], [math.nan])
    with pytest.raises(FMUCallFailed) as info:
        servo.do_step(1e-3, 1e-3)
    err = info.value
    assert (err.fmu, err.function, err.status) == ("ServoXY", "fmi2DoStep", 3)
    assert "ServoXY" in str(err) and "fmi2DoStep" in str(err) and "y_set_mm" in str(err)
    assert servo.get_real(list(OUTPUTS)) == before
    servo.set_real(["y_set_mm"], [0.0])
    servo.do_step(1e-3, 1e-3)  # still usable once the input is finite again
    assert servo.get_real(["x_mm"])[0] > before[0]


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan])
def test_non_positive_step_size_fails(servo: CoSimFMU, h: float) -> None:
    servo.setup()
    with pytest.raises(FMUCallFailed, match=r"ServoXY: fmi2DoStep returned Error.*h must be"):
        servo.do_step(0.0, h)


def test_more_than_1e9_substeps_fail_in_the_fmu_and_its_python_reference(
        servo: CoSimFMU) -> None:
    """Neither seems to hang on a sub-step far below the step (1e10 sub-steps here)."""
    servo.setup(parameters={"substep_s": 1e-12})
    with pytest.raises(FMUCallFailed, match=r"needs more than 1e9 sub-steps of 1e-12 s"):
        servo.do_step(0.0, 0.01)
    with pytest.raises(ValueError, match=r"needs more than 1e9 sub-steps of 1e-12 s"):
        ServoXY(substep_s=1e-12).step(0.01, 1.0, 0.0)


@pytest.mark.parametrize("name", ["kp_per_s", "v_max_mm_s", "a_max_mm_s2", "substep_s"])
def test_non_positive_limits_are_rejected_at_initialisation(servo: CoSimFMU, name: str) -> None:
    with pytest.raises(FMUCallFailed, match=rf"fmi2ExitInitializationMode.*{name} = 0"):
        servo.setup(parameters={name: 0.0})


def test_fixed_parameters_cannot_change_after_initialisation(servo: CoSimFMU) -> None:
    servo.setup()
    with pytest.raises(FMUCallFailed, match=r"fmi2SetReal.*kp_per_s has variability fixed"):
        servo.set_real(["kp_per_s"], [10.0])
    with pytest.raises(FMUCallFailed, match=r"x_mm is an output"):
        servo.set_real(["x_mm"], [10.0])


def test_reset_returns_to_the_post_instantiate_state(servo: CoSimFMU) -> None:
    servo.setup(parameters={"x0_mm": 5.0, "v_max_mm_s": 1.0})
    simulate(servo, [(0.0, 1.0)] * 100, 1e-3)
    servo.reset()
    servo.setup()  # defaults again: x0 = 0, v_max = 20
    assert servo.get_real(list(OUTPUTS)) == [0.0, 0.0, 0.0, 0.0]
    rows = simulate(servo, [(10.0, 0.0)] * 100, 1e-3)
    assert rows[:, 2].max() == pytest.approx(V_MAX)


def test_two_instances_do_not_share_state(servo: CoSimFMU, servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path, instance_name="second") as other:
        other.instantiate()
        servo.setup()
        other.setup(parameters={"x0_mm": 3.0})
        simulate(servo, [(1.0, 0.0)] * 150, 1e-3)
        assert other.get_real(["x_mm"]) == [3.0]
        assert servo.get_real(["x_mm"])[0] == pytest.approx(1.0, abs=1e-9)


# ------------------------------------------------------------------------------ fmus/build.py


def load_build_script() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "fmus" / "build.py"
    spec = importlib.util.spec_from_file_location("_build_under_test", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_build_script_builds_one_fmu_and_reports_failures(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    build = load_build_script()
    bolt_script = Path(build.FMUS_DIR) / "bolt_exudyn" / "build.py"
    assert ("BoltExudyn" in build.BUILDERS) == bolt_script.is_file()

    assert build.main(["--out", str(tmp_path), "--only", "ServoXY"]) == 0
    assert capsys.readouterr().out == f"ServoXY: {tmp_path / 'ServoXY.fmu'}\n"
    with zipfile.ZipFile(tmp_path / "ServoXY.fmu") as zf:
        assert set(zf.namelist()) == {"modelDescription.xml", "binaries/linux64/ServoXY.so",
                                      "sources/CMakeLists.txt", "sources/servo_xy.c",
                                      "sources/servo_xy.h", "sources/fmi2_skeleton.c",
                                      "sources/fmi2_skeleton.h", "sources/fmi2_fmu.cmake"}
    assert validate_fmu(str(tmp_path / "ServoXY.fmu")) == []

    def broken(out_dir: Path) -> Path:
        raise build.BuildError("compiler exploded")

    monkeypatch.setitem(build.BUILDERS, "Broken", broken)
    assert build.main(["--out", str(tmp_path), "--only", "Broken"]) == 1
    err = capsys.readouterr().err
    assert "Broken: FAILED: compiler exploded" in err and "1 of 1 FMU(s) failed" in err
    with pytest.raises(SystemExit) as exit_info:
        build.main(["--only", "Nope"])
    assert exit_info.value.code == 2
    assert "unknown FMU Nope; available: ServoXY" in capsys.readouterr().err
