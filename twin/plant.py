"""The station's plant: servo stage + bolt, as FMUs co-simulated through FMPy (the
product path) or as the same models in-process (no FMI; for speed comparisons and tests).

Both plants take a shaft setpoint (mm, relative to the socket's engagement position)
and advance one environment step of ``communication_steps`` fixed communication steps.
The servo steps first and the bolt then follows the servo's new position (Gauss-Seidel).

``FmuPlant`` has a third, optional slot: a ``controller`` FMU (the policy in the loop,
bound like a vendor servo: a ``.fmu`` with the role's names or a mapping file). It steps
first, takes the measured pose (``step_controlled``: the station's vision frame) and drives
the servo's setpoints by connections: policy FMU -> servo FMU -> bolt FMU.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

from twin.bolt_model import FMU_PHYSICS_PARAMS, BoltModel, BoltModelParams, BoltPose
from twin.cosim import Connection, CoSimulation
from twin.fmu import CoSimFMU, FMUError
from twin.geometry import POSE_FIELDS
from twin.mapping import (
    EPISODE_POSE_PARAMETERS,
    ROLE_INPUTS,
    ROLE_OUTPUTS,
    Binding,
    MappingError,
    check_binding,
    open_fmu,
    resolve_binding,
)
from twin.scenario import Scenario, ScenarioError
from twin.servo import ServoXY

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_FMU_DIR = ROOT / "build" / "fmus"


@dataclass(frozen=True)
class PlantOutputs:
    """What the plant reports after a step (true values, before vision noise)."""

    pose: BoltPose
    shaft_xy_mm: tuple[float, float]
    wall_force_n: float
    bearing_force_n: float
    wall_penetration_mm: float
    time_s: float

    def is_finite(self) -> bool:
        values = (*self.pose, *self.shaft_xy_mm, self.wall_force_n, self.bearing_force_n)
        return all(math.isfinite(v) for v in values)


class Plant(Protocol):
    """A bolt-tightening station that can be reset to a pose and stepped."""

    def reset(self, pose: BoltPose) -> PlantOutputs: ...

    def step(self, shaft_set_mm: tuple[float, float]) -> PlantOutputs: ...

    def close(self) -> None: ...


def model_params(scenario: Scenario) -> BoltModelParams:
    """Bolt-model parameters for a scenario (joint + station)."""
    st, jt = scenario.station, scenario.joint
    return BoltModelParams(
        geometry=scenario.geometry(), friction_wall=jt.friction_wall,
        friction_bearing=jt.friction_bearing,
        socket_stiffness_n_per_mm=st.socket_stiffness_n_per_mm,
        socket_axial_stiffness_n_per_mm=st.socket_axial_stiffness_n_per_mm,
        socket_rot_stiffness_nmm_per_deg=st.socket_rot_stiffness_nmm_per_deg,
        socket_angular_play_deg=st.socket_angular_play_deg,
        socket_slip_moment_nmm=st.socket_slip_moment_nmm,
        weight_moment_every_pose=float(st.weight_moment == "every_pose"),
        washer_stiffness_n_per_mm=jt.washer_stiffness_n_per_mm)


def check_in_process(scenario: Scenario, source: str | None = None) -> None:
    """A scenario that binds an FMU (``plant.servo_fmu`` or ``plant.bolt_fmu`` other than
    ``default``) is a ``ScenarioError`` naming ``source`` (default: its file) and the field:
    the in-process plant would run the twin's own model in its place, silently."""
    for role in ("servo", "bolt"):
        spec = getattr(scenario.plant, f"{role}_fmu")
        if spec != "default":
            expected = ("the in-process plant runs the twin's own servo and bolt models, not "
                        "an FMU the scenario binds: use the FMU plant (--plant fmu)"
                        if Path(spec).suffix in {".fmu", ".yaml", ".yml"} else
                        "expected 'default', a .fmu file or a .yaml mapping file")
            raise ScenarioError(f"{source or scenario.source_name}: plant.{role}_fmu = "
                                f"{spec!r}: {expected}", field=("plant", f"{role}_fmu"),
                                value=spec, expected=expected)


class InProcessPlant:
    """Servo reference model and Exudyn bolt model called directly (no FMI)."""

    def __init__(self, scenario: Scenario) -> None:
        check_in_process(scenario)
        self.scenario = scenario
        self.h = scenario.plant.communication_step_s
        self.n = scenario.communication_steps_per_env_step
        self.bolt = BoltModel(model_params(scenario))
        self.servo = self._new_servo()
        self.k = 0  # communication steps since reset: t_k = k * h

    def _new_servo(self) -> ServoXY:
        st = self.scenario.station
        return ServoXY(kp_per_s=st.servo_kp_per_s, v_max_mm_s=st.servo_v_max_mm_s,
                       a_max_mm_s2=st.servo_a_max_mm_s2, substep_s=st.servo_substep_s)

    def reset(self, pose: BoltPose) -> PlantOutputs:
        self.servo = self._new_servo()
        self.bolt.reset(pose, (0.0, 0.0))
        self.k = 0
        return self._outputs()

    def step(self, shaft_set_mm: tuple[float, float]) -> PlantOutputs:
        for _ in range(self.n):
            self.servo.step(self.h, *shaft_set_mm)
            # t_k + h, as the master hands the FMU t_k and h (not (k + 1) * h, which rounds
            # differently for some k: the two plants would then part at the last bit)
            t = self.k * self.h
            self.k += 1
            self.bolt.advance_to(t + self.h, (self.servo.x_mm, self.servo.y_mm))
        return self._outputs()

    def _outputs(self) -> PlantOutputs:
        out = self.bolt.outputs()
        return PlantOutputs(out.pose, (self.servo.x_mm, self.servo.y_mm), out.wall_force_n,
                            out.bearing_force_n, out.wall_penetration_mm, self.k * self.h)

    def close(self) -> None:
        pass


#: The shipped ServoXY FMU's parameters and the ``station`` field each comes from (None:
#: fixed at 0 by the twin: the stage starts at the origin).
SERVO_FIELDS = {"kp_per_s": "servo_kp_per_s", "v_max_mm_s": "servo_v_max_mm_s",
                "a_max_mm_s2": "servo_a_max_mm_s2", "substep_s": "servo_substep_s",
                "x0_mm": None, "y0_mm": None}


def servo_parameters(scenario: Scenario) -> dict[str, float]:
    """Parameters of the shipped ServoXY FMU for a scenario."""
    st = scenario.station
    return {name: 0.0 if field is None else getattr(st, field)
            for name, field in SERVO_FIELDS.items()}


def bolt_parameters(scenario: Scenario) -> dict[str, float]:
    """Parameters of the shipped BoltExudyn FMU for a scenario (the pose not included)."""
    params = model_params(scenario)
    values = {k: float(v) for k, v in asdict(params.geometry).items()}
    values.update({name: float(getattr(params, name)) for name in FMU_PHYSICS_PARAMS})
    return values


def _servo_field(name: str) -> str:
    """Where the twin takes a shipped servo FMU parameter from (for error messages)."""
    field = SERVO_FIELDS[name]
    return "fixed by the twin" if field is None else f"station.{field}"


def _bolt_field(name: str) -> str:
    """Where the twin takes a shipped bolt FMU parameter from (for error messages)."""
    if name in ("friction_wall", "friction_bearing", "washer_stiffness_n_per_mm"):
        return f"joint.{name}"
    if name.startswith("socket_"):
        return f"station.{name}"
    if name == "weight_moment_every_pose":
        return "station.weight_moment"
    if name == "time_step_s":
        return "fixed by the twin"
    return "the scenario's joint geometry"


def role_parameters(binding: Binding, scenario: Scenario, fmu: CoSimFMU) -> dict[str, float]:
    """The fixed parameters the servo or bolt FMU of ``binding`` is given.

    The shipped FMUs, and any FMU that declares their parameters (the shipped one bound by
    a mapping file, a rebuild of it), get the scenario's: the station's servo
    (``station.servo_*``) or the joint and socket, which the env's joint model and
    observation read too; a mapping may repeat those values but not contradict them. An
    FMU that declares none of them (a vendor's, its own names and units) gets the
    mapping's parameters alone. Raises ``MappingError`` naming the mapping file (or the
    FMU) on a contradiction, for an FMU that declares only some of them, and for a fixed
    parameter that the twin sets every episode (the initial pose).
    """
    per_episode = {m.variable for m in binding.episode_parameters.values()}
    for name, value in binding.parameters.items():
        if name in per_episode:  # the episode's initial pose overwrites it
            raise MappingError(
                f"{binding.source}: parameters.{name} = {value!r}: the twin sets {name} "
                "every episode (episode_parameters maps it); drop it from parameters")
    own = servo_parameters(scenario) if binding.role == "servo" else bolt_parameters(scenario)
    declared = {v.name for v in fmu.model_description.modelVariables
                if v.causality == "parameter"}
    shared = own.keys() & declared
    by_path = binding.source == f"<default {binding.role}>"  # default, or a .fmu: no mapping
    if not shared and not by_path:
        return dict(binding.parameters)  # a vendor FMU: its mapping decides
    missing = sorted(own.keys() - declared)
    if missing:  # the twin would set what it does not have, or leave half the joint unset
        expected = ("expected all of them: an FMU given by its path gets the scenario's; bind "
                    "another FMU by a mapping file that sets its own parameters"
                    if by_path else
                    "expected all of them (the twin sets them from the scenario) or none "
                    "(the mapping then sets the FMU's own)")
        raise MappingError(
            f"{binding.source}: {fmu.path.name} declares {len(shared)} of the "
            f"{len(own)} parameters of the shipped {binding.role} FMU, not "
            f"{', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''}: {expected}")
    for name, value in binding.parameters.items():
        if name in own and value != own[name]:
            where = _servo_field(name) if binding.role == "servo" else _bolt_field(name)
            raise MappingError(
                f"{binding.source}: parameters.{name} = {value!r}: the twin gives "
                f"{fmu.path.name} {name} = {own[name]!r} ({where}); drop it from the mapping "
                "or make the two agree")
    return {**binding.parameters, **own}


def fmu_dir() -> Path:
    """Folder of the built FMUs (``BOLTTWIN_FMU_DIR`` overrides ``build/fmus``)."""
    return Path(os.environ.get("BOLTTWIN_FMU_DIR", DEFAULT_FMU_DIR))


def check_plant(scenario: Scenario, source: str = "<scenario>") -> tuple[Binding, Binding]:
    """Check the scenario's servo and bolt FMUs as ``FmuPlant`` does, without running them.

    Each role's ``plant.*_fmu`` is resolved (``default``, a ``.fmu``, a mapping file) and
    ``check_binding`` opens its FMU: file, FMI version, co-simulation, platform binary,
    every mapped variable, parameter ranges, communication step, ``fmpy validate``, and
    the parameters the twin gives it against the mapping's (``role_parameters``). Any
    problem is a ``ScenarioError`` naming ``source`` (the scenario file) and the field,
    followed by the problem (which names the mapping file where there is one).
    """
    bindings = []
    for role in ("servo", "bolt"):
        spec = getattr(scenario.plant, f"{role}_fmu")
        try:
            binding = resolve_binding(role, spec, fmu_dir(), scenario.source_dir)
            if spec == "default" and not binding.fmu_path.exists():
                raise MappingError(f"{binding.fmu_path}: the shipped FMU is not built; expected "
                                   "it there: run `make fmus` (or set BOLTTWIN_FMU_DIR)")
            step = scenario.plant.communication_step_s
            if not binding.fmu_path.exists():
                check_binding(binding, communication_step_s=step)  # names the missing file
            fmu = open_fmu(binding)
            try:
                check_binding(binding, fmu, communication_step_s=step)
                role_parameters(binding, scenario, fmu)  # a mapping may contradict it
            finally:
                fmu.close()
        except (MappingError, FMUError) as err:
            text = (str(err).removeprefix(f"<default {role}>: ")  # a .fmu: no mapping to name
                        .removeprefix(f"plant.{role}_fmu = {spec!r}: "))  # said once below
            raise ScenarioError(f"{source}: plant.{role}_fmu = {spec!r}: {text}",
                                field=("plant", f"{role}_fmu"), value=spec,
                                expected=text) from None
        bindings.append(binding)
    return bindings[0], bindings[1]


#: How closely (relative and absolute, deg or mm) the bolt FMU's pose right after its
#: initialisation must match the pose it was set to (``FmuPlant._check_initial_pose``): loose
#: enough for a vendor model that settles a little as it initialises, far tighter than a
#: unit slip (x 57 for deg read as rad, x 1000 for mm as m) or a sign.
POSE_ECHO_TOL = 1e-2


class FmuPlant:
    """Servo FMU and bolt FMU co-simulated through FMPy (the product path).

    Which FMU plays each role comes from the scenario's ``plant.servo_fmu`` /
    ``plant.bolt_fmu`` (``default``, a ``.fmu`` or a mapping file; see ``twin.mapping``);
    every binding is checked before the first step. Each FMU is extracted and instantiated
    once; an episode reset is ``fmi2Reset`` plus new parameters and initialisation.
    """

    def __init__(self, scenario: Scenario, base_dir: Path | None = None,
                 controller: str | Path | None = None,
                 controller_parameters: Mapping[str, float] | None = None) -> None:
        self.scenario = scenario
        self.n = scenario.communication_steps_per_env_step
        pl = scenario.plant
        base = base_dir or scenario.source_dir
        self.servo = resolve_binding("servo", pl.servo_fmu, fmu_dir(), base)
        self.bolt = resolve_binding("bolt", pl.bolt_fmu, fmu_dir(), base)
        # a controller given on the command line is relative to the working directory
        self.controller = (None if controller is None else
                           resolve_binding("controller", str(Path(controller).resolve()),
                                           fmu_dir(), base))
        self._controller_params = dict(controller_parameters or {})
        bindings = [b for b in (self.controller, self.servo, self.bolt) if b is not None]
        components: dict[str, CoSimFMU] = {}
        try:
            for binding in bindings:
                components[binding.role] = open_fmu(binding)
                check_binding(binding, components[binding.role], pl.communication_step_s)
            self.sim = CoSimulation(components, self._connections(), pl.communication_step_s,
                                    order=[b.role for b in bindings])
            self._servo_params = self._servo_parameters()
            self._bolt_params = self._bolt_parameters()
        except BaseException:
            for fmu in components.values():
                fmu.close()
            raise
        self._set = [self.servo.inputs[name] for name in ROLE_INPUTS["servo"]]
        self._bolt_out = [(name, self.bolt.outputs.get(name)) for name in ROLE_OUTPUTS["bolt"]]
        self._servo_out = [self.servo.outputs[name] for name in ROLE_OUTPUTS["servo"]]
        # The per-step calls, resolved once (with a controller FMU its connections drive
        # the setpoints: step() then lets set_inputs refuse).
        self._write_set = (self.sim.input_writer("servo", [m.variable for m in self._set])
                           if self.controller is None else None)
        self._read_bolt = self.sim.output_reader(
            "bolt", [m.variable for _, m in self._bolt_out if m is not None])
        self._read_servo = self.sim.output_reader("servo",
                                                  [m.variable for m in self._servo_out])

    def _connections(self) -> list[Connection]:
        """servo -> bolt, and controller -> servo when there is a controller."""
        links = [("servo", self.servo, "x_mm", "bolt", self.bolt, "shaft_x_mm"),
                 ("servo", self.servo, "y_mm", "bolt", self.bolt, "shaft_y_mm")]
        if self.controller is not None:
            links += [("controller", self.controller, f"{axis}_set_mm", "servo", self.servo,
                       f"{axis}_set_mm") for axis in ("x", "y")]
        return [Connection(src, a.outputs[out].variable, dst, b.inputs[inp].variable,
                           a.outputs[out].scale * b.inputs[inp].scale)
                for src, a, out, dst, b, inp in links]

    def _servo_parameters(self) -> dict[str, float]:
        return role_parameters(self.servo, self.scenario, self.sim.components["servo"])

    def _bolt_parameters(self) -> dict[str, float]:
        return role_parameters(self.bolt, self.scenario, self.sim.components["bolt"])

    def reset(self, pose: BoltPose) -> PlantOutputs:
        episode = dict(zip(EPISODE_POSE_PARAMETERS, pose, strict=True))
        bolt = dict(self._bolt_params, **self.bolt.fmu_parameters(episode))
        params = {"servo": self._servo_params, "bolt": bolt}
        if self.controller is not None:
            params["controller"] = self.controller.fmu_parameters(self._controller_params)
        self.sim.initialize(params)
        out = self._outputs()
        self._check_initial_pose(pose, out.pose)
        return out

    def _check_initial_pose(self, pose: BoltPose, reported: BoltPose) -> None:
        """The bolt FMU must report the pose it was just set to (the shipped one does, to
        the last bits): a mapping whose output variable or scale is wrong (deg read as
        rad, a velocity for a position) would otherwise pass every check and make every
        episode's result nonsense. An ``FMUError`` naming the mapping, the output and both
        values (the env reports it as a plant that does not initialise)."""
        for name, param, want, got in zip(POSE_FIELDS, EPISODE_POSE_PARAMETERS, pose,
                                          reported, strict=True):
            if not math.isclose(got, want, rel_tol=POSE_ECHO_TOL, abs_tol=POSE_ECHO_TOL):
                m = self.bolt.outputs.get(name)
                read = ("not mapped" if m is None else
                        f"variable {m.variable!r} x scale {m.scale:g}")
                raise FMUError(f"{self.bolt.source}: outputs.{name} ({read}) reads {got:.6g} "
                               f"right after the bolt was set to {param} = {want:.6g}: "
                               "expected the pose it was set to (a wrong variable or scale of "
                               f"outputs.{name} or episode_parameters.{param} in the "
                               "mapping?)")

    def step_controlled(self, measured_pose: tuple[float, float, float, float]
                        ) -> PlantOutputs:
        """One environment step with the controller FMU in the loop: it gets the measured
        pose (theta_xz, theta_yz, s_x, s_y; deg, mm) and sets the servo's setpoints."""
        if self.controller is None:
            raise ValueError("FmuPlant.step_controlled: this plant has no controller FMU")
        inputs = self.controller.inputs
        self.sim.set_inputs("controller", {
            inputs[name].variable: inputs[name].scale * float(v)
            for name, v in zip(("theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm"),
                               measured_pose, strict=True)})
        self.sim.advance(self.n)
        return self._outputs()

    def controller_setpoint(self) -> tuple[float, float]:
        """The shaft setpoint (mm) the controller FMU sends now."""
        if self.controller is None:
            raise ValueError("FmuPlant.controller_setpoint: this plant has no controller FMU")
        maps = [self.controller.outputs[n] for n in ("x_set_mm", "y_set_mm")]
        x, y = (m.scale * v for m, v in zip(
            maps, self.sim.outputs("controller", [m.variable for m in maps]), strict=True))
        return x, y

    def step(self, shaft_set_mm: tuple[float, float]) -> PlantOutputs:
        values = [float(m.scale * v) for m, v in zip(self._set, shaft_set_mm, strict=True)]
        if self._write_set is None:
            self.sim.set_inputs("servo", {m.variable: v
                                          for m, v in zip(self._set, values, strict=True)})
        else:
            self._write_set(values)
        self.sim.advance(self.n)
        return self._outputs()

    def _outputs(self) -> PlantOutputs:
        raw = iter(self._read_bolt())
        vals = [m.scale * next(raw) if m is not None else 0.0 for _, m in self._bolt_out]
        x, y = (m.scale * v for m, v in zip(self._servo_out, self._read_servo(), strict=True))
        return PlantOutputs(BoltPose(*vals[:4]), (x, y), vals[4], vals[5], vals[6],
                            self.sim.time)

    def close(self) -> None:
        self.sim.close()
