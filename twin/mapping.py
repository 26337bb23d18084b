"""FMU bindings: which FMU plays a role in the station, and how its variables map.

A *role* is the interface the twin expects (``servo``: setpoints in, positions out;
``bolt``: shaft position in, posture out). A mapping file binds a vendor FMU to a role
without code changes::

    # mappings/vendor_servo.yaml
    role: servo
    fmu: "{fmu_dir}/VendorServo.fmu"     # relative to this file; {fmu_dir}: build/fmus
    inputs:                                # role variable: FMU variable, scale
      x_set_mm: {variable: axis1.target_m, scale: 0.001}   # FMU value = scale * ours
      y_set_mm: {variable: axis2.target_m, scale: 0.001}
    outputs:
      x_mm: {variable: axis1.actual_m, scale: 1000.0}      # ours = scale * FMU value
      y_mm: {variable: axis2.actual_m, scale: 1000.0}
    parameters: {gain_1_s: 200.0}          # FMU parameters, set before initialisation
                                           # (an FMU with the shipped FMU's parameters
                                           # gets the scenario's: twin.plant.role_parameters)
    communication_step_s: 0.01             # optional: must equal the scenario's step

``check_binding`` validates everything before a run: the file, FMI version and
co-simulation support, the platform binary, every mapped variable's existence, causality
and type, and FMPy's own ``validate`` problems. Each error names the mapping file, the
field, the value and what was expected.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from twin.fmu import REAL_TYPES, CoSimFMU, FMUError, FMUFileError
from twin.geometry import POSE_FIELDS
from twin.observation import CONTEXT_FIELDS
from twin.yamlio import load_yaml, show_value, unknown_field

RoleName = Literal["servo", "bolt", "controller"]
#: What a controller FMU (the policy in the loop) may take per episode: the joint context of
#: ``twin.observation`` plus the travel limit and its sample period; each optional.
CONTROLLER_PARAMETERS: tuple[str, ...] = (*CONTEXT_FIELDS, "shaft_travel_max_mm",
                                          "sample_period_s")

#: The bolt FMU's initial-pose parameters: the pose fields with a 0 before the unit.
EPISODE_POSE_PARAMETERS: tuple[str, ...] = tuple(
    "{}0_{}".format(*name.rsplit("_", 1)) for name in POSE_FIELDS)
#: Role interfaces: variables the twin writes (inputs) and reads (outputs), with units.
ROLE_INPUTS: dict[str, tuple[str, ...]] = {
    "servo": ("x_set_mm", "y_set_mm"),
    "bolt": ("shaft_x_mm", "shaft_y_mm"),
    "controller": ("theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm"),  # measured pose
}
ROLE_OUTPUTS: dict[str, tuple[str, ...]] = {
    "servo": ("x_mm", "y_mm"),
    "bolt": (*POSE_FIELDS, "wall_force_n", "bearing_force_n", "wall_penetration_mm"),
    "controller": ("x_set_mm", "y_set_mm"),  # the shaft setpoint, to the servo
}
#: Per-episode parameters the twin sets on a role (initial pose of the bolt).
ROLE_EPISODE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "servo": (),
    "bolt": EPISODE_POSE_PARAMETERS,
    "controller": CONTROLLER_PARAMETERS,
}
#: Episode parameters a mapping may leave out (a third-party controller needs none).
OPTIONAL_EPISODE_PARAMETERS = frozenset(CONTROLLER_PARAMETERS)
#: Role outputs a vendor FMU may leave out (the twin then reads 0).
OPTIONAL_OUTPUTS = frozenset({"wall_force_n", "bearing_force_n", "wall_penetration_mm"})


class MappingError(ValueError):
    """A mapping file or its FMU does not fit the role (message names file and field)."""


class _Strict(BaseModel):
    # strict: YAML types its scalars, so `scale: true` or `"0.5"` is a mistake, not a number
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class VariableMap(_Strict):
    """One role variable bound to an FMU variable."""

    variable: str = Field(min_length=1)
    """Name of the FMU's variable."""
    scale: float = 1.0
    """Unit factor: inputs send ``scale * ours``, outputs read ``ours = scale * theirs``."""


class MappingFile(_Strict):
    """Schema of a mapping file (see the module docstring)."""

    role: RoleName
    fmu: str = Field(min_length=1)
    inputs: dict[str, VariableMap] = Field(default_factory=dict)
    outputs: dict[str, VariableMap] = Field(default_factory=dict)
    episode_parameters: dict[str, VariableMap] = Field(default_factory=dict)
    parameters: dict[str, float] = Field(default_factory=dict)
    communication_step_s: float | None = Field(None, gt=0)


@dataclass(frozen=True)
class Binding:
    """An FMU bound to a role: resolved path, variable maps and fixed parameters."""

    role: str
    fmu_path: Path
    inputs: dict[str, VariableMap]
    outputs: dict[str, VariableMap]
    episode_parameters: dict[str, VariableMap]
    parameters: dict[str, float] = field(default_factory=dict)
    communication_step_s: float | None = None
    source: str = "<default>"

    @classmethod
    def identity(cls, role: str, fmu_path: Path) -> Binding:
        """The shipped FMUs use the role's own names and units."""
        same = {name: VariableMap(variable=name) for name in ROLE_INPUTS[role]}
        out = {name: VariableMap(variable=name) for name in ROLE_OUTPUTS[role]}
        ep = {name: VariableMap(variable=name) for name in ROLE_EPISODE_PARAMETERS[role]}
        return cls(role, fmu_path, same, out, ep, source=f"<default {role}>")

    def fmu_parameters(self, values: Mapping[str, float]) -> dict[str, float]:
        """Per-episode role parameters translated to the FMU's names and units."""
        out = dict(self.parameters)
        for name, value in values.items():
            m = self.episode_parameters.get(name)
            if m is None and name in OPTIONAL_EPISODE_PARAMETERS:
                continue  # a controller that does not take it
            if m is None:
                raise KeyError(f"{self.source}: episode parameter {name!r} is not mapped")
            out[m.variable] = m.scale * float(value)
        return out


def _fmu_dir() -> Path:
    from twin.plant import fmu_dir  # the plant owns where built FMUs live

    return fmu_dir()


def _error(source: Path | str, field_path: str, value: object, expected: str
           ) -> MappingError:
    return MappingError(f"{source}: {field_path} = {show_value(value)}: {expected}")


def _schema_error(path: Path, exc: ValidationError) -> MappingError:
    """The first pydantic error as ``file: field = value: expectation``."""
    err = exc.errors()[0]
    loc = tuple(str(p) for p in err["loc"])
    expected = str(err["msg"]).removeprefix("Value error, ")
    if expected.startswith("Input should be "):
        expected = "expected " + expected.removeprefix("Input should be ")
    if err["type"] == "extra_forbidden":
        model: type[BaseModel] = MappingFile if len(loc) == 1 else VariableMap
        expected = unknown_field(loc[-1], list(model.model_fields))
    elif err["type"] == "missing":
        return MappingError(f"{path}: {'.'.join(loc)}: required field is missing")
    return _error(path, ".".join(loc) or "(top level)", err.get("input"), expected)


def load_mapping(path: str | Path) -> Binding:
    """Read and validate a mapping file's schema (the FMU is checked by ``check_binding``)."""
    path = Path(path)
    # a regular UTF-8 file of at most MAX_YAML_BYTES; YAML 1.2 floats (1.0e6, 2.e5)
    data = load_yaml(path, "mapping file", MappingError)
    if not isinstance(data, dict):
        raise MappingError(f"{path}: top level = {show_value(data)}: expected a YAML mapping "
                           f"with the fields: {', '.join(MappingFile.model_fields)}")
    try:
        spec = MappingFile.model_validate(data)
    except ValidationError as exc:
        raise _schema_error(path, exc) from None
    role = spec.role
    for section, allowed in (("inputs", ROLE_INPUTS[role]), ("outputs", ROLE_OUTPUTS[role]),
                             ("episode_parameters", ROLE_EPISODE_PARAMETERS[role])):
        for name, var in getattr(spec, section).items():
            if name not in allowed:
                raise _error(path, f"{section}.{name}", name,
                             f"not a {role} {section[:-1].replace('_', ' ')}; expected one of "
                             f"{', '.join(allowed) or 'none'}")
            if not (math.isfinite(var.scale) and var.scale != 0.0):
                raise _error(path, f"{section}.{name}.scale", var.scale,
                             "expected a finite, non-zero unit factor")
    for sections in (("inputs", "episode_parameters"), ("outputs",)):  # written / read
        seen: dict[str, str] = {}
        for section in sections:
            for name, var in getattr(spec, section).items():
                if var.variable in seen:  # one value would overwrite (or stand for) another
                    raise _error(path, f"{section}.{name}", var.variable,
                                 f"FMU variable also mapped to {seen[var.variable]}; expected "
                                 "a variable of its own for each")
                seen[var.variable] = f"{section}.{name}"
    for name in (*ROLE_INPUTS[role], *ROLE_EPISODE_PARAMETERS[role]):
        section = "inputs" if name in ROLE_INPUTS[role] else "episode_parameters"
        if name not in getattr(spec, section) and name not in OPTIONAL_EPISODE_PARAMETERS:
            raise _error(path, section, sorted(getattr(spec, section)),
                         f"the {role} role needs {name!r} mapped")
    for name in ROLE_OUTPUTS[role]:
        if name not in spec.outputs and name not in OPTIONAL_OUTPUTS:
            raise _error(path, "outputs", sorted(spec.outputs),
                         f"the {role} role needs {name!r} mapped")
    fmu = Path(spec.fmu.replace("{fmu_dir}", str(_fmu_dir())))
    fmu = fmu if fmu.is_absolute() else (path.parent / fmu).resolve()
    return Binding(role, fmu, dict(spec.inputs), dict(spec.outputs),
                   dict(spec.episode_parameters), dict(spec.parameters),
                   spec.communication_step_s, str(path))


def resolve_binding(role: str, spec: str, default_dir: Path, base_dir: Path) -> Binding:
    """``default`` -> the shipped FMU; a ``.yaml``/``.yml`` path -> a mapping file; a
    ``.fmu`` path -> that FMU with the role's own variable names (``{fmu_dir}`` stands for
    ``default_dir``, as in a mapping file)."""
    default_name = {"servo": "ServoXY.fmu", "bolt": "BoltExudyn.fmu"}.get(role)
    if spec == "default" and default_name is not None:
        return Binding.identity(role, default_dir / default_name)
    spec = spec.replace("{fmu_dir}", str(default_dir))  # as in a mapping file's fmu field
    path = Path(spec) if Path(spec).is_absolute() else base_dir / spec
    if path.suffix in {".yaml", ".yml"}:
        binding = load_mapping(path)
        if binding.role != role:
            raise MappingError(f"{path}: role = {binding.role!r}: this mapping is used as the "
                               f"{role}; expected role: {role}")
        return binding
    if path.suffix == ".fmu":
        return Binding.identity(role, path)
    raise MappingError(f"plant.{role}_fmu = {spec!r}: expected "
                       + ("" if default_name is None else "'default', ")
                       + "a .fmu file or a .yaml mapping file")


def open_fmu(binding: Binding) -> CoSimFMU:
    """The binding's FMU as a ``CoSimFMU``. A file problem (not a zip, Model Exchange only,
    no binary...) of a mapping file's FMU is a ``MappingError`` naming the mapping file and
    its ``fmu`` field; of a default or plain ``.fmu`` binding, the ``FMUFileError``."""
    try:
        return CoSimFMU(binding.fmu_path, binding.role)
    except FMUFileError as err:
        if binding.source.startswith("<"):
            raise
        raise MappingError(f"{binding.source}: fmu = {str(binding.fmu_path)!r}: "
                           f"{err.reason}") from None


def _fmpy_problems(path: Path) -> list[str]:
    """``fmpy validate``'s problems with an FMU file, once per process for each version of
    the file: it parses every variable name (0.3-0.5 s for the bolt FMU here), and every
    plant an env builds checks its FMUs."""
    stat = path.stat()
    return list(_validate_cached(str(path.resolve()), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=64)
def _validate_cached(path: str, mtime_ns: int, size: int) -> tuple[str, ...]:
    from fmpy.validation import validate_fmu

    return tuple(validate_fmu(path))


def check_binding(binding: Binding, fmu: CoSimFMU | None = None,
                  communication_step_s: float | None = None) -> list[str]:
    """Validate a binding against its FMU before any run; returns FMPy's notes.

    Raises ``MappingError`` (``FMUFileError`` for a binding without a mapping file)
    naming the mapping file and field.
    """
    src = binding.source
    if not binding.fmu_path.exists():
        raise MappingError(f"{src}: fmu = {str(binding.fmu_path)!r}: file not found")
    own = fmu is None
    fmu = fmu or open_fmu(binding)
    try:
        checks = [("inputs", "input", binding.inputs),
                  ("outputs", "output", binding.outputs),
                  ("episode_parameters", "parameter", binding.episode_parameters)]
        for section, causality, maps in checks:
            for name, m in maps.items():
                _require(fmu, src, f"{section}.{name}", m.variable, causality)
        declared = {v.name: v for v in fmu.model_description.modelVariables}
        for name, value in binding.parameters.items():
            _require(fmu, src, f"parameters.{name}", name, "parameter")
            _check_range(src, f"parameters.{name}", value, declared[name], fmu.path.name)
    finally:
        if own:
            fmu.close()
    if (communication_step_s is not None and binding.communication_step_s is not None
            and not math.isclose(binding.communication_step_s, communication_step_s,
                                 rel_tol=1e-9)):
        raise MappingError(f"{src}: communication_step_s = {binding.communication_step_s}: "
                           f"expected the scenario's plant.communication_step_s = "
                           f"{communication_step_s}")
    problems = _fmpy_problems(binding.fmu_path)
    if problems:
        raise MappingError(f"{src}: fmu {binding.fmu_path.name} fails fmpy validate: "
                           + "; ".join(problems[:5]))
    return []


def _check_range(src: str, field_path: str, value: float, var: object, fmu_name: str) -> None:
    """``value`` within the ``min``/``max`` that the FMU declares for the variable (if any)."""
    for bound, outside in (("min", float.__lt__), ("max", float.__gt__)):
        text = getattr(var, bound, None)
        try:
            limit = None if text is None else float(text)
        except (TypeError, ValueError):  # an FMU's odd attribute is not the user's problem
            limit = None
        if limit is not None and outside(float(value), limit):
            side = "at least" if bound == "min" else "at most"
            raise _error(src, field_path, value, f"expected {side} {limit:g}, the {bound} "
                         f"{fmu_name} declares for {getattr(var, 'name', '?')}")


def _require(fmu: CoSimFMU, src: str, field_path: str, variable: str, causality: str) -> None:
    var = fmu.variables.get(variable)
    if var is None:
        raise MappingError(f"{src}: {field_path} -> {variable!r}: no such variable in "
                           f"{fmu.path.name}")
    if causality == "parameter":
        ok = var.causality in {"parameter", "input"}
    else:
        ok = var.causality == causality
    if not ok:
        raise MappingError(f"{src}: {field_path} -> {variable!r} is an {var.causality} of "
                           f"{fmu.path.name}; expected an {causality}")
    if var.type not in REAL_TYPES:  # the co-simulation's rule (CoSimFMU.refs), not a copy
        raise MappingError(f"{src}: {field_path} -> {variable!r} has type {var.type}; "
                           "expected a Real / Float64 variable")


__all__ = ["CONTROLLER_PARAMETERS", "Binding", "FMUError", "FMUFileError", "MappingError",
           "check_binding", "load_mapping", "open_fmu", "resolve_binding"]
