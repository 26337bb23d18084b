"""Property-based fuzzing of the scenario and mapping schemas through the ``bolttwin`` CLI.

Each example writes one scenario (and, for the mapping fuzz, one mapping file) that is
wrong in exactly one place: a field given a value of the wrong type or outside its range,
an unknown field, a section or the top level of another YAML shape, malformed YAML, bytes
that are not UTF-8. It then runs ``check-scenario``, ``demo``, ``evaluate`` or ``train`` on
it, in this process, and asserts: exit status 2, one ``error:`` message naming the file
and the field, no traceback, and nothing written (no run or out folder, no FMU extraction
left in a private temp dir).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import annotated_types as at
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from agent import cli
from twin.scenario import ALLOW_OUTSIDE_TABLES_ENV, Scenario, default_scenario_path
from twin.yamlio import YamlLoader

#: 200 examples, the same ones every run (make test stays deterministic and ~5 s); set
#: BOLTTWIN_FUZZ_EXAMPLES=5000 to search longer, with new random examples each time.
_EXAMPLES = int(os.environ.get("BOLTTWIN_FUZZ_EXAMPLES", "200"))
FUZZ = settings(max_examples=_EXAMPLES, deadline=None, database=None,
                derandomize="BOLTTWIN_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
REPO = Path(__file__).resolve().parents[2]
DEFAULT_DATA: dict[str, Any] = yaml.safe_load(default_scenario_path().read_text())
IDENTITY_MAPPING = (REPO / "scenarios" / "mappings" / "servoxy_identity.yaml").read_text()


class _Dumper(yaml.SafeDumper):
    """Quotes every string our loader would read as something else (e.g. "1.0e6")."""


_Dumper.yaml_implicit_resolvers = {k: list(v) for k, v in
                                   YamlLoader.yaml_implicit_resolvers.items()}


def _dump(data: object) -> bytes:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True
                     ).encode("utf-8")


# --------------------------------------------------------------------------- strategies
TEXT = st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=12)
KEYS = st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zs", "Zl", "Zp")),
               min_size=1, max_size=10)
SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                    st.floats(allow_nan=True, allow_infinity=True), TEXT)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(KEYS, inner, max_size=3)), max_leaves=8)
CONTAINERS = st.one_of(st.lists(VALUES, max_size=3), st.dictionaries(KEYS, VALUES, max_size=3))
NOT_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
#: What a lax parser would take for a number: booleans and numeric-looking strings.
LOOKS_NUMERIC = st.sampled_from([True, False, "0.5", "1", "1e3", "2.e5", "1.0e6", "nan",
                                 "-inf", "", "yes", "1,5", "0x10"])
#: YAML that cannot be read, appended to a valid file (a Python tag is not safe YAML).
BROKEN_YAML = st.sampled_from([
    "\nbroken: [1, 2\n", "\n- a list after a mapping\n", "\nalias: *nowhere\n",
    "\ncall: !!python/object/apply:os.system ['echo pwned']\n", "\n\tname: tab\n",
    "\nname: x\n  indented: wrong\n", "\n{unclosed: \n", "\nkey: 'open quote\n"])


def _bounds(info: Any) -> dict[str, float]:
    out = {}
    for item in info.metadata:
        for kind in ("gt", "ge", "lt", "le"):
            if isinstance(item, getattr(at, kind.capitalize())):
                out[kind] = getattr(item, kind)
    return out


def _out_of_range(bounds: dict[str, float], integer: bool) -> st.SearchStrategy[Any]:
    """Numbers that break one of the bounds (ints too: a float field takes ints)."""
    options = []
    for kind, limit in bounds.items():
        below = kind in ("gt", "ge")
        strict = kind in ("ge", "le")  # the limit itself is allowed
        floats = (st.floats(max_value=limit, exclude_max=strict, allow_nan=False)
                  if below else st.floats(min_value=limit, exclude_min=strict,
                                          allow_nan=False))
        ints = (st.integers(max_value=math.ceil(limit) - 1 if strict else math.floor(limit))
                if below else
                st.integers(min_value=math.floor(limit) + 1 if strict else math.ceil(limit)))
        options += [ints] if integer else [floats, ints]
    return st.one_of(options) if options else st.nothing()


def invalid_value(info: Any, field: str) -> st.SearchStrategy[Any]:
    """Values the field's own type or bounds reject (never a valid one)."""
    annotation = info.annotation
    args = get_args(annotation)
    optional = type(None) in args
    base = next((a for a in args if a is not type(None)), annotation) if optional \
        else annotation
    none = st.nothing() if optional else st.none()
    if get_origin(base) is Literal:
        choices = get_args(base)
        return st.one_of(TEXT.filter(lambda t: t not in choices), st.integers(),
                         st.floats(), st.booleans(), CONTAINERS, none)
    if base is bool:
        return st.one_of(st.integers(), st.floats(), TEXT, CONTAINERS, none,
                         st.sampled_from(["yes", "true", "1", "on"]))
    if base is int:
        return st.one_of(st.floats(), TEXT, LOOKS_NUMERIC, CONTAINERS, none,
                         _out_of_range(_bounds(info), integer=True))
    if base is float:
        return st.one_of(TEXT, LOOKS_NUMERIC, CONTAINERS, none, NOT_FINITE,
                         _out_of_range(_bounds(info), integer=False))
    assert base is str, (field, base)
    wrong_strings = {"bolt_size": TEXT.filter(lambda t: t not in {f"M{n}" for n in
                                                                  range(4, 40)}),
                     "name": st.one_of(st.just(""), TEXT.map(lambda t: t + "/x"))}
    return st.one_of(st.integers(), st.floats(), st.booleans(), CONTAINERS, none,
                     wrong_strings.get(field, st.nothing()))


def _section_fields() -> list[tuple[str | None, str, Any]]:
    fields: list[tuple[str | None, str, Any]] = []
    for section, info in Scenario.model_fields.items():
        model = info.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):
            fields += [(section, name, f) for name, f in model.model_fields.items()]
        else:
            fields.append((None, section, info))
    return fields


SECTIONS = [s for s, i in Scenario.model_fields.items()
            if isinstance(i.annotation, type) and issubclass(i.annotation, BaseModel)]


@st.composite
def bad_scenario(draw: st.DrawFn) -> tuple[bytes, list[str]]:
    """(file content, fragments of which the message must hold one)."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULT_DATA.items()}
    kind = draw(st.sampled_from(["field", "field", "field", "unknown", "section", "top",
                                 "yaml", "bytes"]))
    if kind == "field":
        section, field, info = draw(st.sampled_from(_section_fields()))
        value = draw(invalid_value(info, field))
        if section is None:
            data[field] = value
            return _dump(data), [field]
        data[section][field] = value
        return _dump(data), [f"{section}.{field}"]
    if kind == "unknown":
        section = draw(st.sampled_from([None, *SECTIONS]))
        key = draw(st.one_of(KEYS, st.integers(-5, 5)))
        target = data if section is None else data[section]
        if key in target:
            return _dump([data]), ["top level"]  # as good as any other wrong shape
        target[key] = draw(VALUES)
        return _dump(data), [str(key) if section is None else f"{section}.{key}"]
    if kind == "section":
        section = draw(st.sampled_from(SECTIONS))
        data[section] = draw(st.one_of(SCALARS, st.lists(VALUES, max_size=3)))
        return _dump(data), [section]
    if kind == "top":
        return _dump(draw(st.one_of(SCALARS, st.lists(VALUES, max_size=4)))), ["top level"]
    if kind == "yaml":
        return _dump(data) + draw(BROKEN_YAML).encode(), ["malformed YAML"]
    return b"\xff" + draw(st.binary(max_size=40)) + _dump(data), ["not UTF-8"]


def _command(kind: str, scenario: Path, folder: Path, plant: str) -> list[str]:
    if kind == "check-scenario":
        return ["check-scenario", str(scenario)]
    if kind == "demo":
        return ["demo", "--scenario", str(scenario), "--episodes", "1", "--plant", plant]
    if kind == "evaluate":
        return ["evaluate", "--policy", "rule", "--scenarios", str(scenario), "--episodes",
                "1", "--out", str(folder / "out"), "--workers", "0", "--plant", plant,
                "--no-progress"]
    return ["train", "--scenario", str(scenario), "--algo", "ppo", "--steps", "64", "--envs",
            "1", "--run-dir", str(folder / "run"), "--plant", plant, "--no-progress"]


COMMANDS = st.sampled_from(["check-scenario", "demo", "evaluate", "train"])


# --------------------------------------------------------------------------- harness
@pytest.fixture(scope="module")
def private_tmp(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A temp dir of this module alone (FMU extractions would land there), and no
    ``BOLTTWIN_ALLOW_OUTSIDE_TABLES``; both restored afterwards."""
    folder = tmp_path_factory.mktemp("private_tmp")
    saved = tempfile.tempdir, os.environ.get("TMPDIR"), os.environ.pop(
        ALLOW_OUTSIDE_TABLES_ENV, None)
    tempfile.tempdir = str(folder)
    os.environ["TMPDIR"] = str(folder)
    yield folder
    tempfile.tempdir = saved[0]
    for name, value in (("TMPDIR", saved[1]), (ALLOW_OUTSIDE_TABLES_ENV, saved[2])):
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _run(args: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(args)  # an exception here is a traceback for the user: the test fails
    return status, err.getvalue()


def _check(args: list[str], folder: Path, files: set[str], private_tmp: Path,
           named: Path, fragments: list[str]) -> None:
    status, err = _run(args)
    assert status == 2, (args, err)
    assert err.startswith("error: ") and "Traceback" not in err, err
    assert str(named) in err or str(named.resolve()) in err, (named, err)
    assert any(f in err for f in fragments), (fragments, err)
    assert {p.name for p in folder.iterdir()} == files, "an output was written"
    assert list(private_tmp.iterdir()) == [], "an FMU extraction was left"


@FUZZ
@given(case=bad_scenario(), command=COMMANDS)
def test_a_bad_scenario_is_one_error_naming_file_and_field(
        private_tmp: Path, workspace: Path, case: tuple[bytes, list[str]], command: str
        ) -> None:
    content, fragments = case
    folder = Path(tempfile.mkdtemp(dir=workspace))
    try:
        scenario = folder / "bad.yaml"
        scenario.write_bytes(content)
        _check(_command(command, scenario, folder, "inprocess"), folder, {"bad.yaml"},
               private_tmp, scenario, fragments)
    finally:
        shutil.rmtree(folder)


# --------------------------------------------------------------------------- mappings
SERVO_PARAMETERS = ("kp_per_s", "v_max_mm_s", "a_max_mm_s2", "substep_s")  # min 0 declared
SERVO_VARIABLES = {"kp_per_s", "v_max_mm_s", "a_max_mm_s2", "substep_s", "x0_mm", "y0_mm",
                   "x_set_mm", "y_set_mm", "x_mm", "y_mm", "vx_mm_s", "vy_mm_s"}
IDENTIFIERS = st.from_regex(r"[a-z][a-z0-9_.]{0,12}", fullmatch=True)
BAD_SCALES = st.one_of(TEXT, LOOKS_NUMERIC, CONTAINERS, st.none(), NOT_FINITE, st.just(0),
                       st.just(0.0))
BAD_NUMBERS = st.one_of(TEXT, LOOKS_NUMERIC, CONTAINERS, st.none(), NOT_FINITE)


@st.composite
def bad_mapping(draw: st.DrawFn, fmu_dir: Path) -> tuple[bytes, list[str]]:
    """(mapping file content, fragments of which the message must hold one)."""
    data = yaml.safe_load(IDENTITY_MAPPING.replace("{fmu_dir}", str(fmu_dir)))
    kind = draw(st.sampled_from([
        "role", "fmu", "section", "role_variable", "missing", "var_map", "variable",
        "absent", "causality", "scale", "scale", "map_key", "parameters", "parameter",
        "negative", "unknown_parameter", "episode", "step", "unknown", "top", "yaml"]))
    section = draw(st.sampled_from(["inputs", "outputs"]))
    name = draw(st.sampled_from(sorted(data[section])))
    if kind == "role":
        data["role"] = draw(st.one_of(TEXT.filter(lambda t: t != "servo"), st.integers(),
                                      CONTAINERS, st.none()))
        return _dump(data), ["role"]
    if kind == "fmu":
        data["fmu"] = draw(st.one_of(st.integers(), st.floats(), st.booleans(), CONTAINERS,
                                     st.none(), st.just(""), IDENTIFIERS.map(
                                         lambda t: f"no_such_{t}.fmu"),
                                     st.just(str(REPO / "README.md"))))
        return _dump(data), ["fmu"]
    if kind == "section":
        data[section] = draw(st.one_of(SCALARS, st.lists(VALUES, max_size=3)))
        return _dump(data), [section]
    if kind == "role_variable":
        key = draw(KEYS.filter(lambda k: k not in data[section]))
        data[section][key] = {"variable": "x_mm"}
        return _dump(data), [f"{section}.{key}"]
    if kind == "missing":
        del data[section][name]
        return _dump(data), [section]
    if kind == "var_map":
        data[section][name] = draw(st.one_of(SCALARS, st.lists(VALUES, max_size=3)))
        return _dump(data), [f"{section}.{name}"]
    if kind == "variable":
        data[section][name]["variable"] = draw(st.one_of(
            st.just(""), st.integers(), st.floats(), st.booleans(), CONTAINERS, st.none()))
        return _dump(data), [f"{section}.{name}.variable"]
    if kind == "absent":
        data[section][name]["variable"] = draw(IDENTIFIERS.filter(
            lambda v: v not in SERVO_VARIABLES))
        return _dump(data), [f"{section}.{name}"]
    if kind == "causality":  # an input bound to an output of the FMU, and back
        data[section][name]["variable"] = "x_mm" if section == "inputs" else "x_set_mm"
        return _dump(data), [f"{section}.{name}"]
    if kind == "scale":
        data[section][name]["scale"] = draw(BAD_SCALES)
        return _dump(data), [f"{section}.{name}.scale"]
    if kind == "map_key":
        key = draw(KEYS.filter(lambda k: k not in ("variable", "scale")))
        data[section][name][key] = draw(VALUES)
        return _dump(data), [f"{section}.{name}.{key}"]
    parameter = draw(st.sampled_from(SERVO_PARAMETERS))
    if kind == "parameters":
        data["parameters"] = draw(st.one_of(SCALARS, st.lists(VALUES, max_size=3)))
        return _dump(data), ["parameters"]
    if kind == "parameter":
        data["parameters"][parameter] = draw(BAD_NUMBERS)
        return _dump(data), [f"parameters.{parameter}"]
    if kind == "negative":
        data["parameters"][parameter] = draw(st.floats(max_value=-1e-9, allow_infinity=False))
        return _dump(data), [f"parameters.{parameter}"]
    if kind == "unknown_parameter":
        key = draw(st.one_of(IDENTIFIERS.filter(lambda v: v not in SERVO_VARIABLES),
                             st.sampled_from(["x_mm", "vx_mm_s"])))  # absent, or an output
        data["parameters"][key] = 1.0
        return _dump(data), [f"parameters.{key}"]
    if kind == "episode":
        data["episode_parameters"] = {draw(KEYS): {"variable": "x0_mm"}}
        return _dump(data), ["episode_parameters"]
    if kind == "step":
        data["communication_step_s"] = draw(st.one_of(  # null is allowed: no step check
            TEXT, LOOKS_NUMERIC, CONTAINERS, NOT_FINITE, st.floats(max_value=0.0),
            st.integers(max_value=0),
            st.floats(min_value=1e-6, max_value=10.0).filter(
                lambda s: not math.isclose(s, 0.01, rel_tol=1e-9))))
        return _dump(data), ["communication_step_s"]
    if kind == "unknown":
        key = draw(KEYS.filter(lambda k: k not in data))
        data[key] = draw(VALUES)
        return _dump(data), [key]
    if kind == "top":
        return _dump(draw(st.one_of(SCALARS, st.lists(VALUES, max_size=4)))), ["top level"]
    return _dump(data) + draw(BROKEN_YAML).encode(), ["malformed YAML"]


@FUZZ
@given(data=st.data(), command=COMMANDS)
def test_a_bad_mapping_is_one_error_naming_file_and_field(
        private_tmp: Path, workspace: Path, fmu_dir: Path, data: st.DataObject, command: str
        ) -> None:
    content, fragments = data.draw(bad_mapping(fmu_dir))
    folder = Path(tempfile.mkdtemp(dir=workspace))
    try:
        mapping = folder / "servo_map.yaml"
        mapping.write_bytes(content)
        scenario = folder / "s.yaml"
        scenario.write_text("name: mapped\nplant:\n  servo_fmu: servo_map.yaml\n")
        _check(_command(command, scenario, folder, "fmu"), folder,
               {"servo_map.yaml", "s.yaml"}, private_tmp, mapping, fragments)
    finally:
        shutil.rmtree(folder)
