"""Fixed-step Gauss-Seidel master for co-simulation FMUs.

Communication points are ``t_k = t0 + k * h`` with an integer counter ``k``: the time is
computed from ``k``, never accumulated, so it stays on the grid however many steps run.

In each step the components run in ``order``; right before a component's ``do_step`` its
connected inputs are set from the latest outputs of their sources. A source that ran earlier
in the same step therefore delivers its new output (e.g. the bolt sees the position the servo
reached in this step), one that runs later delivers the previous step's output.

Nothing here knows what the components model: the wiring is all in ``Connection``s.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

from twin.fmu import CoSimFMU, FMUCallError, FMUState, RealRefs


@dataclass(frozen=True)
class Connection:
    """``dst.dst_var = scale * src.src_var``, set before every ``do_step`` of ``dst``."""

    src: str
    src_var: str
    dst: str
    dst_var: str
    scale: float = 1.0


@dataclass(frozen=True, eq=False)
class Snapshot:
    """FMU states of all components plus the step counter (see ``CoSimulation.snapshot``)."""

    k: int
    states: dict[str, FMUState]
    owner: int = field(repr=False)


@dataclass(frozen=True, eq=False)
class _Stage:
    """What one component does in a step, resolved once."""

    name: str
    fmu: CoSimFMU
    inputs: RealRefs | None
    """Connected inputs; ``links[i]`` feeds ``inputs.values[i]``."""
    links: tuple[tuple[ctypes.Array[ctypes.c_double], int, float], ...]
    """(source output buffer, index in it, scale) per connected input."""
    outputs: RealRefs | None
    """This component's variables that feed connections (the latest outputs)."""


class CoSimulation:
    """Components, connections and a fixed communication step ``h``."""

    def __init__(self, components: Mapping[str, CoSimFMU], connections: Sequence[Connection],
                 step_size: float, start_time: float = 0.0, order: Sequence[str] | None = None):
        if not (math.isfinite(step_size) and step_size > 0):
            raise ValueError(f"step_size = {step_size!r}: expected a finite time > 0 s")
        if not math.isfinite(start_time):
            raise ValueError(f"start_time = {start_time!r}: expected a finite time in s")
        self.components: dict[str, CoSimFMU] = dict(components)
        self.connections: tuple[Connection, ...] = tuple(connections)
        self.step_size = float(step_size)
        self.start_time = float(start_time)
        self.order: tuple[str, ...] = tuple(order) if order is not None else tuple(components)
        if sorted(self.order) != sorted(self.components):
            raise ValueError(f"order {list(self.order)} must name each component exactly once: "
                             f"{', '.join(self.components)}")
        self._k = 0
        self._driven: dict[tuple[str, str], Connection] = {}
        self._stages = self._resolve()
        self._refs: dict[tuple[str, tuple[str, ...]], RealRefs] = {}
        self._snapshots: dict[int, Snapshot] = {}

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -------------------------------------------------------------- wiring

    def _resolve(self) -> tuple[_Stage, ...]:
        sources: dict[str, list[str]] = {name: [] for name in self.components}
        for c in self.connections:
            for end in (c.src, c.dst):
                if end not in self.components:
                    raise ValueError(f"{c}: no component {end!r} (components: "
                                     f"{', '.join(self.components)})")
            self.components[c.src].require_variable(c.src_var, causality="output", type="Real")
            self.components[c.dst].require_variable(c.dst_var, causality="input", type="Real")
            if not math.isfinite(c.scale):
                raise ValueError(f"{c}: scale must be finite")
            if (c.dst, c.dst_var) in self._driven:
                raise ValueError(f"{c.dst}.{c.dst_var} is driven twice: by "
                                 f"{self._driven[c.dst, c.dst_var]} and {c}")
            self._driven[c.dst, c.dst_var] = c
            if c.src_var not in sources[c.src]:
                sources[c.src].append(c.src_var)

        outputs = {name: self.components[name].refs(names) if names else None
                   for name, names in sources.items()}
        stages = []
        for name in self.order:
            incoming = [c for c in self.connections if c.dst == name]
            links = []
            for c in incoming:
                src_refs = outputs[c.src]
                assert src_refs is not None
                links.append((src_refs.values, src_refs.names.index(c.src_var), float(c.scale)))
            inputs = self.components[name].refs([c.dst_var for c in incoming]) if incoming \
                else None
            stages.append(_Stage(name, self.components[name], inputs, tuple(links),
                                 outputs[name]))
        return tuple(stages)

    # -------------------------------------------------------------- running

    @property
    def k(self) -> int:
        """Number of communication steps taken since ``initialize``."""
        return self._k

    @property
    def time(self) -> float:
        """Current communication point ``t0 + k * h``."""
        return self.start_time + self._k * self.step_size

    def initialize(self, parameters: Mapping[str, Mapping[str, float]] | None = None) -> None:
        """Instantiate (or reset) every component and initialise it at ``start_time``.

        ``parameters`` maps a component name to its parameter / start values.
        """
        parameters = parameters or {}
        unknown = sorted(set(parameters) - set(self.components))
        if unknown:
            raise ValueError(f"parameters for unknown component(s) {', '.join(unknown)}")
        for name in self.order:
            fmu = self.components[name]
            with _annotate(name, self.start_time):
                if not fmu.instantiated:
                    fmu.instantiate()
                else:
                    fmu.reset()
                fmu.setup(self.start_time, parameters.get(name, {}))
        self._k = 0
        self._read_outputs()

    def _read_outputs(self) -> None:
        for stage in self._stages:
            if stage.outputs is not None:
                with _annotate(stage.name, self.time):
                    stage.fmu.read(stage.outputs)

    def set_inputs(self, component: str, values: Mapping[str, float]) -> None:
        """Set inputs that no connection drives; they hold until set again."""
        self.input_writer(component, tuple(values))([float(v) for v in values.values()])

    def input_writer(self, component: str, names: Sequence[str]
                     ) -> Callable[[Sequence[float]], None]:
        """``set_inputs`` with the names checked and resolved once: the callable writes
        values in ``names``' order (the plant's per-step path)."""
        names = tuple(names)
        for name in names:
            conn = self._driven.get((component, name))
            if conn is not None:
                raise ValueError(f"{component}.{name} is driven by {conn}; it cannot be set")
        refs = self._cached_refs(component, names, causality="input")
        fmu = self.components[component]

        def write(values: Sequence[float]) -> None:
            try:  # _annotate, inlined: this runs every step
                fmu.write(refs, values)
            except FMUCallError as exc:
                if exc.component is None:
                    exc.component, exc.time = component, self.time
                raise

        return write

    def output_reader(self, component: str, names: Sequence[str]
                      ) -> Callable[[], list[float]]:
        """``outputs`` with the names checked and resolved once."""
        refs = self._cached_refs(component, tuple(names))
        fmu = self.components[component]

        def read() -> list[float]:
            try:
                return list(fmu.read(refs))
            except FMUCallError as exc:
                if exc.component is None:
                    exc.component, exc.time = component, self.time
                raise

        return read

    def outputs(self, component: str, names: Sequence[str]) -> list[float]:
        """Current values of Real variables of ``component`` (typically its outputs)."""
        return self.output_reader(component, names)()

    def _cached_refs(self, component: str, names: tuple[str, ...],
                     causality: str | None = None) -> RealRefs:
        refs = self._refs.get((component, names))
        if refs is None:
            fmu = self.components.get(component)
            if fmu is None:
                raise ValueError(f"no component {component!r} (components: "
                                 f"{', '.join(self.components)})")
            for name in names:
                fmu.require_variable(name, causality=causality, type="Real")
            refs = self._refs[component, names] = fmu.refs(names)
        return refs

    def step(self) -> float:
        """One communication step from ``t_k`` to ``t_{k+1}``; returns ``t_{k+1}``."""
        h = self.step_size
        t = self.start_time + self._k * h
        for stage in self._stages:
            try:
                inputs = stage.inputs
                if inputs is not None:
                    values = inputs.values
                    for i, (buffer, j, scale) in enumerate(stage.links):
                        values[i] = buffer[j] * scale
                    stage.fmu.write(inputs)
                stage.fmu.do_step(t, h)
                if stage.outputs is not None:
                    stage.fmu.read(stage.outputs)
            except FMUCallError as exc:
                exc.component, exc.time = stage.name, t
                raise
        self._k += 1
        return self.start_time + self._k * h

    def advance(self, n: int) -> float:
        """``n`` communication steps; returns the time reached."""
        step = self.step
        for _ in range(n):
            step()
        return self.time

    # -------------------------------------------------------------- snapshots

    def snapshot(self) -> Snapshot:
        """FMU states of all components plus ``k``: ``restore`` it for a fast episode reset.

        A snapshot can be restored any number of times; ``free_snapshot`` (or ``close``)
        releases it.
        """
        states: dict[str, FMUState] = {}
        try:
            for name in self.order:
                with _annotate(name, self.time):
                    states[name] = self.components[name].get_state()
        except BaseException:
            for name, state in states.items():
                self.components[name].free_state(state)
            raise
        snap = Snapshot(self._k, states, owner=id(self))
        self._snapshots[id(snap)] = snap
        return snap

    def restore(self, snap: Snapshot) -> None:
        """Go back to ``snap``: every component's state, the step counter and latest outputs."""
        if snap.owner != id(self) or id(snap) not in self._snapshots:
            raise ValueError("restore() got a snapshot that is freed or from another "
                             "CoSimulation")
        for name in self.order:
            with _annotate(name, self.time):
                self.components[name].set_state(snap.states[name])
        self._k = snap.k
        self._read_outputs()

    def free_snapshot(self, snap: Snapshot) -> None:
        """Release the FMU states of ``snap``; safe to call twice."""
        if self._snapshots.pop(id(snap), None) is None:
            return
        for name, state in snap.states.items():
            self.components[name].free_state(state)

    # -------------------------------------------------------------- shutting down

    def close(self) -> None:
        """Free snapshots, terminate and free every component; safe to call twice.

        Every component is freed even if one fails; the first error is raised afterwards.
        """
        first: BaseException | None = None
        for snap in list(self._snapshots.values()):
            try:
                self.free_snapshot(snap)
            except Exception as exc:
                first = first or exc
        for name in self.order:
            fmu = self.components[name]
            try:
                with _annotate(name, self.time):
                    fmu.terminate()
            except Exception as exc:
                first = first or exc
            finally:
                fmu.free()
        if first is not None:
            raise first


@contextmanager
def _annotate(component: str, time: float) -> Iterator[None]:
    """Label an FMUCallError raised inside with the component and time it happened at."""
    try:
        yield
    except FMUCallError as exc:
        if exc.component is None:
            exc.component, exc.time = component, time
        raise
