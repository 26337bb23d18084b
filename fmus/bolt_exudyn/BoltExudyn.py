"""BoltExudyn: FMI 2.0 co-simulation slave around ``twin.bolt_model`` (pythonfmu).

A thin wrapper: the physics lives in ``twin/bolt_model.py`` (copied into the FMU's
resources at build time, so the FMU and the in-process model run the same source).
Inputs are the shaft (socket) position from the servo; outputs the bolt's posture and
contact forces. Parameters describe the joint, the socket and the initial pose; change
them, then ``fmi2Reset`` and re-initialise for a new episode.
"""

from __future__ import annotations

import functools
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import fields
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from twin.bolt_model import (
    FMU_PHYSICS_PARAMS,
    BoltModel,
    BoltModelError,
    BoltModelParams,
    BoltPose,
)
from twin.geometry import JointGeometry

# Parameter defaults come from the model's own definitions (default joint: M12, ISO 273
# medium, 20 mm plate); the descriptions are the first line of each field's docstring.
_DEFAULTS = BoltModelParams(geometry=JointGeometry.iso())
_UNITS = (("_nmm_per_deg", "N mm/deg"), ("_n_per_mm", "N/mm"), ("_nmm", "N mm"),
          ("_mm", "mm"), ("_deg", "deg"), ("_s", "s"))


def _describe(name: str) -> str:
    """``socket_stiffness_n_per_mm`` -> ``socket stiffness [N/mm]``."""
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return f"{name[: -len(suffix)].replace('_', ' ')} [{unit}]"
    return name.replace("_", " ")


GEOMETRY = {f.name: (getattr(_DEFAULTS.geometry, f.name), _describe(f.name))
            for f in fields(JointGeometry)}
PHYSICS = {name: (getattr(_DEFAULTS, name), _describe(name)) for name in FMU_PHYSICS_PARAMS}
INITIAL = {
    "theta_xz0_deg": (0.0, "initial tilt, projection on the xz plane"),
    "theta_yz0_deg": (0.0, "initial tilt, projection on the yz plane"),
    "s_x0_mm": (0.0, "initial head-centre offset x"),
    "s_y0_mm": (0.0, "initial head-centre offset y"),
}
INPUTS = {"shaft_x_mm": "shaft (socket) position x", "shaft_y_mm": "shaft (socket) position y"}
OUTPUTS = {
    "theta_xz_deg": "tilt, projection of the bolt axis on the xz plane",
    "theta_yz_deg": "tilt, projection of the bolt axis on the yz plane",
    "s_x_mm": "head-centre offset x",
    "s_y_mm": "head-centre offset y",
    "wall_force_n": "normal force at the hole edges (sum)",
    "bearing_force_n": "normal force at the bearing face (sum)",
    "contact_force_n": "total contact normal force",
    "wall_penetration_mm": "deepest shank penetration into a hole edge",
}


#: Models of instances that are gone, for the next instance of the same joint. PythonFMU
#: answers every fmi2Reset with a new slave instance, so without them each episode would
#: build a new Exudyn system (0.5 ms); a model's ``reset`` gives the same system either way.
#: A deque, whose append (trimming the oldest), snapshot and remove by identity are each
#: atomic: a host may run instances in several threads, and the collector may free a slave
#: (and so call _spare) inside _model_for, where a plain lock would deadlock.
_SPARE_MODELS: deque[BoltModel] = deque(maxlen=4)


def _spares() -> tuple[BoltModel, ...]:
    while True:
        try:
            return tuple(_SPARE_MODELS)
        except RuntimeError:  # a finalizer added a spare while the tuple was being built
            continue


def _model_for(params: BoltModelParams) -> BoltModel:
    for model in _spares():
        if model.params == params:
            try:
                _SPARE_MODELS.remove(model)  # by identity: BoltModel defines no __eq__
            except ValueError:  # another thread took it, or it was pushed out meanwhile
                continue
            return model
    return BoltModel(params)


def _spare(model: BoltModel) -> None:
    _SPARE_MODELS.append(model)


class BoltExudyn(Fmi2Slave):
    """Exudyn multibody model of a bolt in a clearance hole held by the socket."""

    author = "BoltTwin"
    description = "Bolt in a clearance hole with socket compliance (Exudyn), FMI 2.0 CS"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.model: BoltModel | None = None
        # Accessors through a weak proxy: PythonFMU's own close over the instance, a cycle
        # that keeps it (and its model) alive until the collector runs; without one the
        # instance goes at fmi2Reset and hands its model on (see _SPARE_MODELS).
        me = weakref.proxy(self)
        for table in (GEOMETRY, PHYSICS, INITIAL):
            for name, (value, text) in table.items():
                setattr(self, name, value)
                self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.tunable,
                                            description=text, **_accessors(me, name)))
        for name, text in INPUTS.items():
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=text,
                                        **_accessors(me, name)))
        # Outputs are computed when first read after a step, not in every doStep: the
        # master steps the bolt five times per environment step and reads it once.
        self._stale = False
        for name, text in OUTPUTS.items():
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output, description=text,
                                        **_accessors(me, name, _output_getter(me, name))))

    def params(self) -> BoltModelParams:
        geometry = JointGeometry(**{name: float(getattr(self, name)) for name in GEOMETRY})
        geometry.validate()
        return BoltModelParams(geometry=geometry,
                               **{name: float(getattr(self, name)) for name in PHYSICS})

    def _own(self, model: BoltModel) -> BoltModel:
        """Take ``model``; it becomes spare when this instance is gone."""
        self.model = model
        weakref.finalize(self, _spare, model).atexit = False
        return model

    def _model_of(self, params: BoltModelParams) -> BoltModel:
        """This instance's model if it is of ``params``' joint, else one that is (the one
        it had becomes spare when this instance is gone, never while it lives)."""
        if self.model is not None and self.model.params == params:
            return self.model
        return self._own(_model_for(params))

    def exit_initialization_mode(self) -> None:
        model = self._model_of(self.params())
        pose = BoltPose(*(float(getattr(self, name)) for name in INITIAL))
        model.reset(pose, (float(self.shaft_x_mm), float(self.shaft_y_mm)))
        self._update_outputs()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.model is None:
            return False
        try:
            self.model.advance_to(current_time + step_size,
                                  (float(self.shaft_x_mm), float(self.shaft_y_mm)))
        except (BoltModelError, ValueError) as err:
            self.log(str(err), Fmi2Status.discard)  # the master reports it with the Discard
            return False
        finally:
            self._stale = True
        return True

    def _update_outputs(self) -> None:
        assert self.model is not None
        out = self.model.outputs()
        self.theta_xz_deg, self.theta_yz_deg, self.s_x_mm, self.s_y_mm = out.pose
        self.wall_force_n, self.bearing_force_n = out.wall_force_n, out.bearing_force_n
        self.contact_force_n = out.wall_force_n + out.bearing_force_n
        self.wall_penetration_mm = out.wall_penetration_mm
        self._stale = False

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu omits ModelStructure/InitialUnknowns; FMI 2.0 requires the outputs
        (calculated during initialisation) to be listed there."""
        root = super().to_xml(model_options or {})
        structure = root.find("ModelStructure")
        assert structure is not None
        unknowns = SubElement(structure, "InitialUnknowns")
        for node in structure.findall("Outputs/Unknown"):
            SubElement(unknowns, "Unknown", attrib=dict(node.attrib))
        return root

    # FMU state = variable values + the model's integrator state (JSON-serialisable).
    def _get_fmu_state(self) -> dict[str, Any]:
        state = super()._get_fmu_state()
        state["__model__"] = None if self.model is None else self.model.get_state()
        return state

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        state = dict(state)
        model_state = state.pop("__model__", None)
        super()._set_fmu_state(state)
        if model_state is not None:
            # the restored joint's model, which need not be the one this instance ran
            self._model_of(self.params()).set_state(model_state)
        self._stale = False  # the restored output values are those of the restored state


def _accessors(slave: Any, name: str, getter: Callable[[], float] | None = None
               ) -> dict[str, Callable[..., Any]]:
    """Getter and setter of attribute ``name`` of ``slave`` (a weak proxy)."""
    return {"getter": getter or functools.partial(getattr, slave, name),
            "setter": functools.partial(setattr, slave, name)}


def _output_getter(slave: Any, name: str) -> Callable[[], float]:
    def get() -> float:
        if slave._stale:
            slave._update_outputs()
        return getattr(slave, name)

    return get
