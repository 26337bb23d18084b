"""``bolttwin export RUN_DIR --ssp OUT.ssp``: the closed loop policy FMU -> servo FMU ->
bolt FMU as an SSP 1.0 package.

``OUT.ssp`` is a zip with ``SystemStructure.ssd`` (the three components, their connectors,
the connections ``bolt pose -> controller -> servo setpoint -> bolt shaft``, the default
experiment) and ``resources/``: the three FMUs and one SSV parameter set per component (the
scenario's joint context, servo gains, bolt geometry and physics, the initial pose).

The twin's master (``twin.cosim``) runs it Gauss-Seidel in the order controller, servo,
bolt with the scenario's communication step: each component sees the outputs its sources
produced in the same step where they ran earlier. SSP 1.0 has no element for an execution
order, so the SSD records it in an annotation (``ANNOTATION_TYPE``); a master that steps
the components Jacobi-style (every input from the previous step) plays another loop, one
communication step (10 ms) of servo lag, and cannot reproduce an episode (README, Deploy).
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from agent.export import (
    FMU_INPUTS,
    ExportError,
    atomic_output,
    build_policy_fmu,
    check_fmu_exportable,
    generated_sources,
    load_run,
)
from twin.env import controller_parameters
from twin.plant import bolt_parameters, fmu_dir, model_params, servo_parameters
from twin.scenario import Scenario, ScenarioError, load_default_scenario, load_scenario

ANNOTATION_TYPE = "org.bolttwin.master"
SSD_NS = 'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"'
SSC_NS = 'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"'
SSV_NS = 'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'
_DATE = (1980, 1, 1, 0, 0, 0)
#: The components in execution order, their FMU and connectors (inputs, outputs).
COMPONENTS: dict[str, tuple[str, tuple[str, ...], tuple[str, ...]]] = {
    "controller": ("BoltPolicy.fmu", FMU_INPUTS, ("x_set_mm", "y_set_mm")),
    "servo": ("ServoXY.fmu", ("x_set_mm", "y_set_mm"), ("x_mm", "y_mm")),
    "bolt": ("BoltExudyn.fmu", ("shaft_x_mm", "shaft_y_mm"), FMU_INPUTS),
}
#: (start component, connector, end component, connector).
CONNECTIONS: tuple[tuple[str, str, str, str], ...] = (
    *(("bolt", n, "controller", n) for n in FMU_INPUTS),
    ("controller", "x_set_mm", "servo", "x_set_mm"),
    ("controller", "y_set_mm", "servo", "y_set_mm"),
    ("servo", "x_mm", "bolt", "shaft_x_mm"),
    ("servo", "y_mm", "bolt", "shaft_y_mm"),
)


def loop_parameters(scenario: Scenario, pose: Sequence[float]) -> dict[str, dict[str, float]]:
    """Each component's parameters for one episode of ``scenario`` from ``pose``."""
    initial = dict(zip(("theta_xz0_deg", "theta_yz0_deg", "s_x0_mm", "s_y0_mm"),
                       map(float, pose), strict=True))
    return {"controller": controller_parameters(scenario),
            "servo": servo_parameters(scenario),
            "bolt": {**bolt_parameters(scenario), **initial}}


def episode_pose(scenario: Scenario, seed: int) -> tuple[float, float, float, float]:
    """The initial pose of the env's episode ``seed`` (one-scenario env, no pose table)."""
    rng = np.random.default_rng(seed)  # gymnasium seeds np_random the same way
    return tuple(float(v) for v in scenario.sample_initial_pose(rng))  # type: ignore[return-value]


def ssv(name: str, values: Mapping[str, float]) -> str:
    """An SSV 1.0 parameter set."""
    rows = "".join(f"    <ssv:Parameter name={quoteattr(k)}><ssv:Real value=\"{v!r}\"/>"
                   "</ssv:Parameter>\n" for k, v in values.items())
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet {SSV_NS} '
            f'version="1.0" name={quoteattr(name)}>\n  <ssv:Parameters>\n{rows}'
            "  </ssv:Parameters>\n</ssv:ParameterSet>\n")


def _component(name: str) -> str:
    fmu, inputs, outputs = COMPONENTS[name]
    connectors = "".join(f'        <ssd:Connector name="{c}" kind="{kind}"><ssc:Real/>'
                         "</ssd:Connector>\n"
                         for kind, group in (("input", inputs), ("output", outputs))
                         for c in group)
    return (f'    <ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" '
            f'source="resources/{fmu}">\n      <ssd:Connectors>\n{connectors}'
            "      </ssd:Connectors>\n      <ssd:ParameterBindings>\n"
            f'        <ssd:ParameterBinding source="resources/{name}.ssv"/>\n'
            "      </ssd:ParameterBindings>\n    </ssd:Component>\n")


def ssd(step_s: float, stop_s: float, scenario_name: str) -> str:
    """``SystemStructure.ssd`` of the closed loop."""
    elements = "".join(_component(n) for n in COMPONENTS)
    links = "".join(f'    <ssd:Connection startElement="{a}" startConnector="{x}" '
                    f'endElement="{b}" endConnector="{y}"/>\n' for a, x, b, y in CONNECTIONS)
    order = ", ".join(COMPONENTS)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription {SSD_NS} {SSC_NS} version="1.0" name="BoltTwinClosedLoop"
  generationTool="bolttwin export --ssp">
  <ssd:System name="ClosedLoop"
    description="policy FMU -> servo FMU -> bolt FMU; scenario {scenario_name}">
  <ssd:Elements>
{elements}  </ssd:Elements>
  <ssd:Connections>
{links}  </ssd:Connections>
  <ssd:Annotations>
    <ssc:Annotation type="{ANNOTATION_TYPE}">
      <master scheme="gauss-seidel" order="{order}" communicationStepSize="{step_s!r}"/>
    </ssc:Annotation>
  </ssd:Annotations>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="{stop_s!r}"/>
</ssd:SystemStructureDescription>
"""


def load_export_scenario(spec: str | None) -> Scenario:
    """``--scenario`` of ``bolttwin export`` (None: the default scenario)."""
    try:
        return load_default_scenario() if spec is None else load_scenario(spec)
    except (OSError, ScenarioError) as err:
        raise ExportError(f"--scenario {spec}: {err}") from None


def _check_pose(scenario: Scenario, pose: tuple[float, ...]) -> tuple[float, ...]:
    """The pose, if the scenario's joint allows it (the bolt FMU would refuse it when the
    loop is played, not when it is written)."""
    shown = " ".join(map(repr, pose))  # the shortest text that is this float: not 0.75
    if not all(math.isfinite(v) for v in pose):
        raise ExportError(f"--pose {shown}: expected four finite numbers (deg, deg, mm, mm)")
    g = scenario.geometry()
    if not g.pose_is_feasible(*pose, bearing_gap_mm=model_params(scenario).bearing_gap_mm):
        raise ExportError(f"--pose {shown}: the shank would cut the hole wall (scenario "
                          f"{scenario.source_name}: {g.limits_text})")
    return pose


def _check_default_plant(scenario: Scenario) -> None:
    for role in ("servo", "bolt"):
        spec = getattr(scenario.plant, f"{role}_fmu")
        if spec != "default":
            raise ExportError(f"--scenario {scenario.name}: plant.{role}_fmu = {spec!r}: the "
                              "SSP export packs the shipped servo and bolt FMUs ('default')")
        path = fmu_dir() / COMPONENTS[role][0]
        if not path.is_file():
            raise ExportError(f"{path}: not built; run `make fmus` first")


def write_ssp(target: Path, policy_fmu: Path, scenario: Scenario,
              pose: Sequence[float]) -> None:
    """The SSP zip of the loop (fixed timestamps: the same inputs give the same bytes)."""
    h = scenario.plant.communication_step_s
    stop = h * scenario.communication_steps_per_env_step * scenario.episode.max_steps
    files: dict[str, bytes] = {"SystemStructure.ssd": ssd(h, stop, scenario.name).encode()}
    for name, values in loop_parameters(scenario, pose).items():
        files[f"resources/{name}.ssv"] = ssv(name, values).encode()
    files["resources/BoltPolicy.fmu"] = policy_fmu.read_bytes()
    for role in ("servo", "bolt"):
        files[f"resources/{COMPONENTS[role][0]}"] = (fmu_dir() / COMPONENTS[role][0]).read_bytes()
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
        for arcname, data in sorted(files.items()):
            zf.writestr(zipfile.ZipInfo(arcname, date_time=_DATE), data)


def export_ssp(run_dir: Path, out: Path, scenario_path: str | None = None,
               pose: Sequence[float] | None = None, seed: int = 0) -> Path:
    """``bolttwin export RUN_DIR --ssp OUT [--scenario FILE] [--pose ...] [--seed S]``."""
    ppo, algo = load_run(run_dir)
    check_fmu_exportable(run_dir, algo, "the closed loop as SSP")
    scenario = load_export_scenario(scenario_path)
    _check_default_plant(scenario)
    if pose is None:
        if seed < 0:
            raise ExportError(f"--seed {seed}: expected an integer >= 0")
        pose = episode_pose(scenario, seed)
    pose = _check_pose(scenario, tuple(map(float, pose)))
    files = generated_sources(ppo, algo, scenario)
    with atomic_output(out, "--ssp") as tmp:
        build_policy_fmu(files, lambda fmu: write_ssp(tmp, fmu, scenario, pose))
    return out


__all__ = ["ANNOTATION_TYPE", "COMPONENTS", "CONNECTIONS", "episode_pose", "export_ssp",
           "load_export_scenario", "loop_parameters", "ssd", "ssv", "write_ssp"]


# --------------------------------------------------------------------------- running one
def _parameters(zf: zipfile.ZipFile, source: str) -> dict[str, float]:
    import xml.etree.ElementTree as ET

    ns = {"ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    root = ET.fromstring(zf.read(source))
    return {p.get("name", ""): float(p.find("ssv:Real", ns).get("value", "nan"))  # type: ignore[union-attr]
            for p in root.findall("ssv:Parameters/ssv:Parameter", ns)}


def simulate_with_twin(ssp: Path, variables: Sequence[tuple[str, str]],
                       workdir: Path) -> np.ndarray:
    """Play an SSP written by ``export_ssp`` on the twin's master (``twin.cosim``) in the
    order and step of its annotation, to its stop time: float [steps + 1, len(variables)]
    of ``(component, variable)`` at every communication point."""
    import xml.etree.ElementTree as ET

    from twin.cosim import Connection, CoSimulation
    from twin.fmu import CoSimFMU

    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        master = root.find(f"ssd:System/ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']"
                           "/master", ns)
        assert master is not None, f"{ssp}: no {ANNOTATION_TYPE} annotation"
        components, params = {}, {}
        for c in root.findall("ssd:System/ssd:Elements/ssd:Component", ns):
            name, source = c.get("name", ""), c.get("source", "")
            (workdir / source).parent.mkdir(parents=True, exist_ok=True)
            (workdir / source).write_bytes(zf.read(source))
            components[name] = CoSimFMU(workdir / source, name)
            binding = c.find("ssd:ParameterBindings/ssd:ParameterBinding", ns)
            params[name] = {} if binding is None else _parameters(zf, binding.get("source", ""))
    links = [Connection(c.get("startElement", ""), c.get("startConnector", ""),
                        c.get("endElement", ""), c.get("endConnector", ""))
             for c in root.findall("ssd:System/ssd:Connections/ssd:Connection", ns)]
    h = float(master.get("communicationStepSize", "nan"))
    experiment = root.find("ssd:DefaultExperiment", ns)
    stop = float(experiment.get("stopTime", "0")) if experiment is not None else 0.0
    with CoSimulation(components, links, h, order=master.get("order", "").split(", ")) as sim:
        sim.initialize(params)
        rows = [_read(sim, variables)]
        for _ in range(round(stop / h)):
            sim.step()
            rows.append(_read(sim, variables))
    return np.array(rows)


def _read(sim: object, variables: Sequence[tuple[str, str]]) -> list[float]:
    return [sim.outputs(c, [v])[0] for c, v in variables]  # type: ignore[attr-defined]
