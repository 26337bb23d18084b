"""twin.fmu: file checks, typed errors, life cycle, fast path, FMU state, FMI 2.0 and 3.0."""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
import zipfile
from collections.abc import Callable
from pathlib import Path

import fmpy
import pytest
from fmpy.fmi3 import FMU3Slave

from twin.fmu import (
    CoSimFMU,
    FMUCallError,
    FMUCallFailed,
    FMUDiscard,
    FMUError,
    FMUFatal,
    FMUFileError,
    FMUVariableError,
    call_error,
)

CS_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="{version}" modelName="Tiny" guid="{{tiny}}">
  {kind}
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input"><Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""


def make_zip(path: Path, files: dict[str, str | bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return path


def tiny_fmu(tmp_path: Path, kind: str, binaries: dict[str, bytes], version: str = "2.0") -> Path:
    xml = CS_XML.format(version=version, kind=kind)
    return make_zip(tmp_path / "tiny.fmu", {"modelDescription.xml": xml, **binaries})


def modified_servo(servo_fmu_path: Path, tmp_path: Path, old: str, new: str) -> Path:
    """Copy of the servo FMU with one string replaced in its modelDescription.xml."""
    out = tmp_path / "ServoXY.fmu"
    with zipfile.ZipFile(servo_fmu_path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                assert old.encode() in data
                data = data.replace(old.encode(), new.encode())
            dst.writestr(item, data)
    return out


# ------------------------------------------------------------------------------ file errors


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.fmu"
    with pytest.raises(FMUFileError, match="file not found") as info:
        CoSimFMU(path)
    assert str(path) in str(info.value) and info.value.path == path


def test_not_a_zip(tmp_path: Path) -> None:
    path = tmp_path / "junk.fmu"
    path.write_bytes(b"this is not a zip archive" * 10)
    with pytest.raises(FMUFileError, match=r"junk\.fmu: not a valid zip archive"):
        CoSimFMU(path)


def test_corrupt_member_is_detected(servo_fmu_path: Path, tmp_path: Path) -> None:
    data = bytearray(servo_fmu_path.read_bytes())
    data[len(data) // 4: len(data) // 4 + 8] = b"\xff" * 8  # inside the deflated binary
    path = tmp_path / "broken.fmu"
    path.write_bytes(bytes(data))
    with pytest.raises(FMUFileError, match=r"broken\.fmu: corrupt zip archive"):
        CoSimFMU(path)


@pytest.mark.parametrize("keep", [5000, 0.5, -10])
def test_a_binary_cut_short_is_an_error_not_a_crash(servo_fmu_path: Path, tmp_path: Path,
                                                    keep: float) -> None:
    """A .so re-zipped after a partial copy loads, then kills the process with SIGBUS when
    a missing page is touched (every command died with 'Bus error', folders left behind);
    its ELF headers tell it is short before it is loaded."""
    path = tmp_path / "short.fmu"
    with zipfile.ZipFile(servo_fmu_path) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename.endswith(".so"):
                data = data[:int(keep * len(data)) if isinstance(keep, float) else keep]
            dst.writestr(item, data)
    fmu = CoSimFMU(path)
    try:
        with pytest.raises(FMUFileError, match=r"short\.fmu: cannot load the binary \("
                                               r"binaries/linux64/ServoXY\.so is cut short: "
                                               r"its ELF headers reach byte \d+, the file has "
                                               r"\d+ \(a damaged"):
            fmu.instantiate()
    finally:
        fmu.close()


def test_a_library_in_the_resources_cut_short_is_an_error_not_a_crash(
        fmu_dir: Path, tmp_path: Path) -> None:
    """The bolt FMU loads its compiled contact law from its resources: cut short, it killed
    the training workers with SIGBUS (and train ended in a raw EOFError)."""
    path = tmp_path / "short.fmu"
    with zipfile.ZipFile(fmu_dir / "BoltExudyn.fmu") as src, \
            zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename.startswith("resources/") and item.filename.endswith(".so"):
                data = data[:5000]
            dst.writestr(item, data)
    fmu = CoSimFMU(path)
    try:
        with pytest.raises(FMUFileError, match=r"cannot load the binary \(resources/twin/"
                                               r"bolt_contact\.so is cut short"):
            fmu.instantiate()
    finally:
        fmu.close()


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(FMUFileError, match="is a directory"):
        CoSimFMU(tmp_path)


def test_no_model_description(tmp_path: Path) -> None:
    path = make_zip(tmp_path / "empty.fmu", {"binaries/linux64/x.so": b""})
    with pytest.raises(FMUFileError, match=r"empty\.fmu: no modelDescription\.xml"):
        CoSimFMU(path)


def test_model_exchange_only(tmp_path: Path) -> None:
    path = tiny_fmu(tmp_path, '<ModelExchange modelIdentifier="Tiny"/>',
                    {"binaries/linux64/Tiny.so": b"\x7fELF"})
    with pytest.raises(FMUFileError,
                       match=r"tiny\.fmu: not a co-simulation FMU \(only Model Exchange\)"):
        CoSimFMU(path)


def test_no_binary_for_this_platform(tmp_path: Path) -> None:
    path = tiny_fmu(tmp_path, '<CoSimulation modelIdentifier="Tiny"/>',
                    {"binaries/win64/Tiny.dll": b"MZ"})
    with pytest.raises(FMUFileError) as info:
        CoSimFMU(path)
    message = str(info.value)
    assert "tiny.fmu" in message and "no binary for platform linux64" in message
    assert "binaries/linux64/Tiny.so" in message and "binaries for: win64" in message


def test_unsupported_fmi_version(tmp_path: Path) -> None:
    xml = ('<?xml version="1.0"?><fmiModelDescription fmiVersion="1.0" modelName="Old" '
           'modelIdentifier="Old" guid="{x}" numberOfContinuousStates="0" '
           'numberOfEventIndicators="0"><ModelVariables/></fmiModelDescription>')
    path = make_zip(tmp_path / "old.fmu", {"modelDescription.xml": xml})
    with pytest.raises(FMUFileError, match=r"old\.fmu: unsupported FMI version 1\.0"):
        CoSimFMU(path)


def test_unreadable_model_description(tmp_path: Path) -> None:
    path = make_zip(tmp_path / "bad.fmu", {"modelDescription.xml": "<fmiModelDescription"})
    with pytest.raises(FMUFileError, match=r"bad\.fmu: cannot read modelDescription\.xml"):
        CoSimFMU(path)


# ------------------------------------------------------------------------------ variables


def test_variables_and_require_variable(servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path) as fmu:
        assert fmu.variables["x_set_mm"] == (6, "input", "Real")
        assert fmu.require_variable("x_mm", "output", "Float64").value_reference == 8
        with pytest.raises(FMUVariableError, match=r"ServoXY\.fmu: ServoXY has no variable "
                                                   r"'z_mm' \(output variables: vx_mm_s"):
            fmu.require_variable("z_mm", "output")
        with pytest.raises(FMUFileError, match=r"'x_mm' of ServoXY has causality 'output', "
                                               r"expected 'input'"):
            fmu.require_variable("x_mm", "input")
        with pytest.raises(FMUVariableError, match="type Real, expected Integer"):
            fmu.require_variable("x_mm", type="Integer")


# ------------------------------------------------------------------------------ typed errors


@pytest.mark.parametrize(("status", "cls", "name"), [
    (2, FMUDiscard, "Discard"), (3, FMUCallFailed, "Error"), (4, FMUFatal, "Fatal"),
    (5, FMUCallFailed, "Pending"), (9, FMUCallFailed, "status 9")])
def test_call_error_class_follows_status(status: int, cls: type, name: str) -> None:
    err = call_error("ServoXY", "fmi2DoStep", status)
    assert type(err) is cls and isinstance(err, FMUCallError) and isinstance(err, FMUError)
    assert str(err) == f"ServoXY: fmi2DoStep returned {name}"
    err.component, err.time = "servo", 0.25
    assert str(err) == f"servo (ServoXY): fmi2DoStep returned {name} at t = 0.25 s"


def test_fmpy_call_exception_becomes_typed_error(servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path) as fmu:
        fmu.instantiate()
        with pytest.raises(FMUCallFailed) as info:
            fmu.setup(parameters={"a_max_mm_s2": -1.0})  # rejected by fmi2ExitInitializationMode
    err = info.value
    assert (err.fmu, err.function, err.status) == ("ServoXY", "fmi2ExitInitializationMode", 3)
    assert "a_max_mm_s2 = -1 must be finite and > 0" in str(err)


def test_failed_instantiation_reports_the_fmu_message(servo_fmu_path: Path,
                                                      tmp_path: Path) -> None:
    path = modified_servo(servo_fmu_path, tmp_path, "{6b50b0af", "{00000000")
    with CoSimFMU(path) as fmu, pytest.raises(FMUCallFailed,
                                              match=r"fmi2Instantiate.*GUID does not match"):
        fmu.instantiate()
    assert not fmu.instantiated


def test_fmu_messages_reach_the_python_logger(servo_fmu_path: Path,
                                              caplog: pytest.LogCaptureFixture) -> None:
    with CoSimFMU(servo_fmu_path, instance_name="logged") as fmu:
        fmu.instantiate(logging_on=True)
        with caplog.at_level(logging.DEBUG, logger="twin.fmu"):
            fmu.setup()
            fmu.set_real(["x_set_mm"], [math.inf])
            with pytest.raises(FMUCallFailed):
                fmu.do_step(0.0, 1e-3)
    records = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert (logging.DEBUG, "logged [OK] logEvents: fmi2ExitInitializationMode: start at (0, 0) "
                           "mm") in records
    assert any(level == logging.ERROR and "x_set_mm = inf" in text for level, text in records)


# ------------------------------------------------------------------------------ life cycle


def test_a_pythonfmu_model_that_raises_is_quoted_in_the_error(
        fmu_path: Callable[[str], Path]) -> None:
    """PythonFMU tells only a logging instance why the model raised: its FMUs are
    instantiated with logging on, so the error quotes the model's own message (with
    logging off it said only "returned Fatal"), and a reset FMU sets up again."""
    with CoSimFMU(fmu_path("BoltExudyn")) as fmu:
        fmu.instantiate()
        with pytest.raises(FMUFatal, match=r"weight_moment_every_pose = 0\.5: expected 0"):
            fmu.setup(0.0, {"weight_moment_every_pose": 0.5})
        for call in (lambda: fmu.setup(0.0, {}), lambda: fmu.do_step(0.0, 0.01),
                     fmu.get_state):  # the dead instance is never called again
            with pytest.raises(FMUError, match="cannot be called again; call reset"):
                call()
        fmu.reset()
        fmu.setup(0.0, {"weight_moment_every_pose": 1.0})
        assert fmu.phase == "stepping"
        fmu.do_step(0.0, 0.01)


def test_unknown_parameter_is_rejected_before_any_fmi_call(servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path) as fmu:
        fmu.instantiate()
        with pytest.raises(FMUVariableError, match="no variable 'kp'"):
            fmu.setup(parameters={"kp": 1.0})
        with pytest.raises(FMUVariableError, match="'x_mm' of ServoXY has causality 'output'"):
            fmu.setup(parameters={"x_mm": 1.0})
        fmu.setup(parameters={"kp_per_s": 1.0})  # still a fresh instance
        assert fmu.get_real(["kp_per_s"]) == [1.0]


def test_life_cycle_errors_and_double_free(servo_fmu_path: Path) -> None:
    fmu = CoSimFMU(servo_fmu_path)
    with pytest.raises(FMUError, match="ServoXY: not instantiated"):
        fmu.do_step(0.0, 1e-3)
    with pytest.raises(FMUError, match="not instantiated"):
        fmu.get_real(["x_mm"])
    fmu.instantiate()
    with pytest.raises(FMUError, match="already instantiated"):
        fmu.instantiate()
    step = fmu.do_step  # a stale reference must not call into the freed library
    fmu.setup()
    with pytest.raises(FMUError, match="setup\\(\\) needs a freshly instantiated"):
        fmu.setup()
    fmu.terminate()
    fmu.terminate()
    fmu.free()
    fmu.free()
    with pytest.raises(FMUError, match="not instantiated"):
        step(0.0, 1e-3)
    fmu.instantiate()  # the extraction is still there
    fmu.setup()
    fmu.close()
    fmu.close()
    assert not fmu.unzip_dir.exists()
    with pytest.raises(FMUError, match="closed"):
        fmu.instantiate()


def test_zip_is_extracted_once_for_every_episode(servo_fmu_path: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real_extract = fmpy.extract
    monkeypatch.setattr(fmpy, "extract", lambda *a, **k: calls.append(a) or real_extract(*a, **k))
    unzip = tmp_path / "unzipped"
    fmu = CoSimFMU(servo_fmu_path, unzip_dir=unzip)
    binary = unzip / "binaries" / "linux64" / "ServoXY.so"
    stamp = binary.stat().st_mtime_ns
    fmu.instantiate()
    for _ in range(3):
        fmu.setup()
        fmu.do_step(0.0, 1e-3)
        fmu.reset()
    fmu.free()
    fmu.instantiate()
    fmu.close()
    assert len(calls) == 1
    assert binary.stat().st_mtime_ns == stamp
    assert unzip.is_dir()  # a caller-provided folder is left in place


def test_fast_path_matches_named_access(servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path) as fmu:
        fmu.instantiate()
        fmu.setup(parameters={"x0_mm": 0.5})
        inputs, outputs = fmu.refs(["x_set_mm", "y_set_mm"]), fmu.refs(["x_mm", "vx_mm_s"])
        fmu.write(inputs, [1.5, 0.0])
        assert fmu.get_real(["x_set_mm", "y_set_mm"]) == [1.5, 0.0]
        inputs.values[1] = -1.0  # write() without values sends the buffer as it is
        fmu.write(inputs)
        assert fmu.get_real(["y_set_mm"]) == [-1.0]
        fmu.do_step(0.0, 1e-3)
        buffer = fmu.read(outputs)
        assert buffer is outputs.values
        assert list(buffer) == fmu.get_real(["x_mm", "vx_mm_s"])
        assert list(buffer) == pytest.approx([0.5 + 500 * 1e-6 * 11 / 20, 0.5])


def test_state_needs_canGetAndSetFMUstate(servo_fmu_path: Path, tmp_path: Path) -> None:
    path = modified_servo(servo_fmu_path, tmp_path, 'canGetAndSetFMUstate="true"',
                          'canGetAndSetFMUstate="false"')
    with CoSimFMU(path) as fmu:
        fmu.instantiate()
        fmu.setup()
        with pytest.raises(FMUError, match="canGetAndSetFMUstate"):
            fmu.get_state()


def test_set_state_restores_the_life_cycle_phase(servo_fmu_path: Path) -> None:
    with CoSimFMU(servo_fmu_path) as fmu:
        fmu.instantiate()
        fmu.setup()
        fmu.set_real(["x_set_mm"], [1.0])
        fmu.do_step(0.0, 0.05)
        state = fmu.get_state()
        x = fmu.get_real(["x_mm"])
        fmu.reset()
        assert fmu.phase == "instantiated"
        fmu.set_state(state)  # skips initialisation entirely
        assert fmu.phase == "stepping" and fmu.get_real(["x_mm"]) == x
        fmu.do_step(0.05, 0.05)
        fmu.free_state(state)
        with pytest.raises(FMUError, match="freed FMU state"):
            fmu.set_state(state)


# ------------------------------------------------------------------------------ FMI 3.0

FMI3_C = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
/* y' = k u, integrated per step; asks to terminate once y >= 10. */
typedef struct { double r[4]; } State;  /* time, k, u, y */
typedef struct { State s; fmi3LogMessageCallback log; fmi3InstanceEnvironment env; } Inst;

const char* fmi3GetVersion(void) { return fmi3Version; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference req[], size_t nreq,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback iu) {
    Inst *c;
    if (strcmp(token, "{tiny3}") != 0) return NULL;
    c = calloc(1, sizeof(Inst));
    c->s.r[1] = 2.0; c->log = log; c->env = env;
    return c;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol,
    fmi3Float64 t0, fmi3Boolean sd, fmi3Float64 stop) { ((Inst*)c)->s.r[0] = t0; return fmi3OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    memset(&((Inst*)c)->s, 0, sizeof(State)); ((Inst*)c)->s.r[1] = 2.0; return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
    fmi3Float64 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] > 3) return fmi3Error;
        v[i] = ((Inst*)c)->s.r[vr[i]];
    }
    return fmi3OK; }
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
    const fmi3Float64 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] > 3) return fmi3Error;
        ((Inst*)c)->s.r[vr[i]] = v[i];
    }
    return fmi3OK; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
    fmi3Boolean *ev, fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    Inst *i = c;
    if (!(h > 0)) {
        i->log(i->env, fmi3Discard, "logStatusDiscard", "h must be > 0");
        return fmi3Discard;
    }
    i->s.r[3] += i->s.r[1] * i->s.r[2] * h; i->s.r[0] = t + h;
    *ev = fmi3False; *early = fmi3False; *last = t + h; *term = i->s.r[3] >= 10.0;
    return fmi3OK; }
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s) {
    if (!*s) *s = malloc(sizeof(State)); memcpy(*s, &((Inst*)c)->s, sizeof(State)); return fmi3OK; }
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s) {
    memcpy(&((Inst*)c)->s, s, sizeof(State)); return fmi3OK; }
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s) { free(*s); *s = NULL; return fmi3OK; }
"""

FMI3_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Tiny3" instantiationToken="{tiny3}">
  <CoSimulation modelIdentifier="Tiny3" canGetAndSetFMUState="true"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="k" valueReference="1" causality="parameter" variability="fixed" start="2"/>
    <Float64 name="u" valueReference="2" causality="input" start="0"/>
    <Float64 name="y" valueReference="3" causality="output"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="3"/>
    <InitialUnknown valueReference="3"/>
  </ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def fmi3_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny FMI 3.0 co-simulation FMU compiled here (every other fmi3* symbol is a stub)."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is needed to build the FMI 3.0 test FMU")
    tmp = tmp_path_factory.mktemp("fmi3")
    # FMPy binds every fmi3* function of FMU3Slave at load time, so each needs a symbol.
    wanted = sorted(name for name in dir(FMU3Slave) if name.startswith("fmi3"))
    stubs = "".join(f"int {name}(void) {{ return 3; }}\n" for name in wanted
                    if f" {name}(" not in FMI3_C)
    (tmp / "tiny3.c").write_text(FMI3_C)
    (tmp / "stubs.c").write_text(stubs)
    binary = tmp / "Tiny3.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-w", f"-I{headers}", "-o", str(binary),
                    str(tmp / "tiny3.c"), str(tmp / "stubs.c")], check=True)
    return make_zip(tmp / "Tiny3.fmu", {"modelDescription.xml": FMI3_XML,
                                        f"binaries/{fmpy.platform_tuple}/Tiny3.so":
                                            binary.read_bytes()})


def test_fmi3_fmu_runs_through_the_same_interface(fmi3_fmu: Path) -> None:
    with CoSimFMU(fmi3_fmu) as fmu:
        assert fmu.fmi_version == "3.0" and fmu.variables["y"] == (3, "output", "Float64")
        fmu.instantiate()
        fmu.setup(0.0, {"k": 4.0})
        fmu.set_real(["u"], [0.5])
        y = fmu.refs(["y"])
        for k in range(3):
            fmu.do_step(k * 0.5, 0.5)
        assert list(fmu.read(y)) == [3.0]  # 3 steps of 4 * 0.5 * 0.5
        assert not fmu.terminate_requested
        state = fmu.get_state()
        for k in range(3, 6):
            fmu.do_step(k * 0.5, 0.5)
        assert fmu.get_real(["y", "time"]) == [6.0, 3.0]
        fmu.set_state(state)
        assert fmu.get_real(["y"]) == [3.0]
        fmu.free_state(state)
        fmu.set_real(["u"], [10.0])
        fmu.do_step(1.5, 0.5)
        assert fmu.terminate_requested  # y = 23 >= 10
        with pytest.raises(FMUDiscard, match=r"Tiny3: fmi3DoStep returned Discard: h must"):
            fmu.do_step(2.0, 0.0)
        fmu.reset()
        fmu.setup()
        assert fmu.get_real(["y", "k"]) == [0.0, 2.0]


def test_fmi3_missing_platform_binary_names_the_platform_tuple(tmp_path: Path) -> None:
    path = make_zip(tmp_path / "t3.fmu", {"modelDescription.xml": FMI3_XML})
    with pytest.raises(FMUFileError, match=r"no binary for platform x86_64-linux \(expected "
                                           r"binaries/x86_64-linux/Tiny3\.so; binaries for: "
                                           r"none\)"):
        CoSimFMU(path)
