"""``bolttwin export RUN_DIR --onnx OUT.onnx | --fmu OUT.fmu | --ssp OUT.ssp``: a trained
policy as deployable artefacts.

* ONNX (every run): the deterministic actor with its observation scaling. Inputs ``obs``
  float32 [B, n] (the env's observation vector) and, for runs with a model prior, the
  prior's advice ``prior_probs`` [B, 4] / ``prior_mean`` [B, 4, 2] (``agent.ppo.Advice``);
  outputs the action in the env's action space: ``action`` [B, D] (``flat``/``shaft``) or
  ``path`` int64 [B] and ``magnitude`` [B, 2] (``tree``), clipped as ``ActionSpec.to_env``.
  The observation builder and the move mapping of tree/flat actions stay in Python.
* FMU (runs whose whole chain is plain arithmetic: ``shaft`` actions, no estimate, no
  prior): ``BoltPolicy``, FMI 2.0 co-simulation in C (``fmus/policy_fmu/policy_fmu.c`` on the
  shared skeleton ``fmus/fmi2_common/``) with the weights compiled in as constants (generated
  ``policy_model.h``), built with the project's CMake; its ``sources/`` holds all it needs to
  be rebuilt.
* SSP: the closed loop (policy, servo, bolt FMUs, their connections and a scenario's
  parameters) as SSP 1.0 (``agent.ssp``).

Every artefact is written to a temporary file beside its target and renamed into place,
so a failed export leaves nothing behind. Bad input is an ``ExportError`` (a ``ValueError``:
the CLI prints it as one line and exits 2).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import json
import shutil
import tempfile
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from agent.mappo import AlgoConfig
from agent.networks import TreeAction
from agent.policies import PolicyError, check_run_folder, run_spec
from agent.ppo import PPO, Advice
from agent.runfiles import atomic_path
from twin.observation import CONTEXT_FIELDS, OBS_BOUND, ObservationLayout
from twin.scenario import Scenario, load_default_scenario

ROOT = Path(__file__).resolve().parent.parent
POLICY_FMU_SOURCES = ROOT / "fmus" / "policy_fmu"
FMI2_SKELETON_SOURCES = ROOT / "fmus" / "fmi2_common"
MODEL_IDENTIFIER = "BoltPolicy"
#: The files of the FMU's ``sources/`` copied as they are, by folder.
_COPIED_SOURCES = {"CMakeLists.txt": POLICY_FMU_SOURCES, "policy_fmu.c": POLICY_FMU_SOURCES,
                   "fmi2_skeleton.c": FMI2_SKELETON_SOURCES,
                   "fmi2_skeleton.h": FMI2_SKELETON_SOURCES,
                   "fmi2_fmu.cmake": FMI2_SKELETON_SOURCES}
#: Files of the FMU's ``sources/`` (the generated header included).
FMU_SOURCE_FILES = (*_COPIED_SOURCES, "policy_model.h")
#: The policy FMU's variables in value-reference order (``policy_fmu.c``'s enum).
FMU_PARAMETERS = (*CONTEXT_FIELDS, "shaft_travel_max_mm", "sample_period_s")
FMU_INPUTS = ("theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm")
FMU_OUTPUTS = ("x_set_mm", "y_set_mm", "move_x_mm", "move_y_mm")
ONNX_OPSET = 17
DESCRIPTION = ("Trained bolt posture policy ({}, shaft actions): measured pose in, shaft "
               "setpoint out, decided once per sample period. Plain C, weights compiled in.")


class ExportError(ValueError):
    """An export that cannot be done; the message names the file or run and why."""


# --------------------------------------------------------------------------- the run
def training_scenario(spec: Path) -> tuple[str | None, str]:
    """The scenario file an export's start values come from when no ``--scenario`` is
    given: the run's own training scenario, with a note saying so. ``ExportError`` where
    that joint is not known for sure: a run trained on several scenarios (a library
    policy), or whose file has changed since the run read it (``config.json`` keeps its
    text) or is gone; a run that names none (older runs) takes the default scenario."""
    try:
        run_dir, _ = run_spec(str(spec))
        config = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
        paths, texts = config["scenario_paths"], config.get("scenario_contents") or {}
    except (PolicyError, OSError, ValueError, KeyError, TypeError, AttributeError):
        paths, texts = None, {}
    if not isinstance(paths, list) or not paths:
        return None, ("note: start values from the default scenario (the run names no "
                      "training scenario); give --scenario FILE for the joint it will run")
    ask = "give --scenario FILE for the joint the FMU will run"
    if len(paths) > 1:
        raise ExportError(f"{spec}: the run trained on {len(paths)} scenarios (one policy for "
                          f"all of them): {ask} (a master sets each joint's own parameters)")
    path = Path(str(paths[0]))
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, ValueError):
        raise ExportError(f"{spec}: the run's training scenario {path} is gone: {ask}") from None
    if str(path) in texts and texts[str(path)] != text:
        raise ExportError(f"{spec}: the run's training scenario {path} has changed since the "
                          f"run read it: {ask}")
    return str(path), (f"note: start values from the run's training scenario {path} "
                       "(--scenario FILE for another joint)")


def load_run(spec: Path) -> tuple[PPO, AlgoConfig]:
    """The trained agent of a run folder (its ``model.pt``) or of ``RUN_DIR/best.pt``;
    ``ExportError`` naming the folder or file."""
    try:
        run_dir, model = run_spec(str(spec))
    except PolicyError as err:
        raise ExportError(str(err)) from None
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: no such run folder; expected a training run folder "
                          "holding model.pt and config.json (bolttwin train --run-dir)")
    try:
        check_run_folder(run_dir, str(spec), model)
    except PolicyError as err:
        raise ExportError(str(err)) from None
    from agent.trained import load_trained  # lazy: torch

    try:
        return load_trained(run_dir, model)
    except ValueError as err:
        raise ExportError(f"{spec}: {err}") from None


def fmu_blockers(algo: AlgoConfig) -> list[str]:
    """What keeps a run's chain from the measured pose to the shaft move out of plain C."""
    out = []
    if algo.action_type != "shaft":
        out.append(f"action type {algo.action_type!r} (its move is the contact-aware joint "
                   "model's Newton solve, twin.actions.shaft_move; the FMU needs 'shaft')")
    if algo.estimate:
        out.append("the observation holds the station's pose estimate (the EKF of "
                   "twin.estimator; train with --no-estimate)")
    if algo.uses_prior:
        out.append(f"a {algo.prior_source} prior (prior {algo.prior!r}, residual "
                   f"{algo.residual}: agent.prior)")
    return out


def check_fmu_exportable(run_dir: Path, algo: AlgoConfig, what: str) -> None:
    blockers = fmu_blockers(algo)
    if blockers:
        raise ExportError(f"{run_dir}: cannot export {what}: the run (algo {algo.name!r}) has "
                          + "; ".join(blockers) + ". Only --onnx exports it")


# --------------------------------------------------------------------------- writing
@contextlib.contextmanager
def atomic_output(path: Path, flag: str) -> Iterator[Path]:
    """``agent.runfiles.atomic_path`` with the export's checks: ``ExportError`` for a
    folder, a missing folder or an unwritable place."""
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"{flag} {path}: is a folder; expected a file path")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ExportError(f"{flag} {path}: folder {parent} does not exist")
    try:
        with atomic_path(path) as tmp:
            yield tmp
    except OSError as err:
        raise ExportError(f"{flag} {path}: cannot write there ({err.strerror or err})") from None


# --------------------------------------------------------------------------- ONNX
class DeterministicActor(nn.Module):
    """The agent's deterministic action from raw observations (+ the prior's advice), with
    the same code path as ``PPO.act``: normalise, actor, mode, clip to the action bounds."""

    def __init__(self, ppo: PPO) -> None:
        super().__init__()
        self.model = ppo.model
        self._ppo = ppo
        self.register_buffer("low", torch.tensor(ppo.spec.low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(ppo.spec.high, dtype=torch.float32))

    def forward(self, *inputs: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        """``obs`` [B, n], then ``prior_probs`` and ``prior_mean`` where the run has them
        (``onnx_io``)."""
        rest = iter(inputs[1:])
        probs = next(rest) if self._ppo.config.prior_mode != "none" else None
        mean = next(rest) if self._ppo.config.residual else None
        dist = self._ppo._distribution(self.model.normalise(inputs[0]), Advice(probs, mean))
        action = dist.mode()
        if isinstance(action, TreeAction):
            return action.path, torch.minimum(torch.maximum(action.magnitude, self.low),
                                              self.high)
        return torch.minimum(torch.maximum(action, self.low), self.high)


def onnx_io(ppo: PPO) -> tuple[list[str], list[str]]:
    """Input and output names of the exported graph."""
    inputs = ["obs"]
    if ppo.config.prior_mode != "none":
        inputs.append("prior_probs")
    if ppo.config.residual:
        inputs.append("prior_mean")
    outputs = ["path", "magnitude"] if ppo.spec.kind == "tree" else ["action"]
    return inputs, outputs


def onnx_feeds(ppo: PPO, obs: np.ndarray) -> dict[str, np.ndarray]:
    """What the exported graph takes for raw observations ``obs`` (float32 [B, obs_dim]):
    ``obs``, and for a run with a model prior the prior's advice (``prior_probs``,
    ``prior_mean``) that the station's Python computes (``agent.prior``), ready for
    ``onnxruntime.InferenceSession.run(None, feeds)``."""
    obs = np.asarray(obs, dtype=np.float32)
    advice = ppo._advice(torch.as_tensor(obs))
    values = {"obs": obs, "prior_probs": advice.probs, "prior_mean": advice.mean}
    inputs, _ = onnx_io(ppo)
    return {name: np.asarray(values[name], dtype=np.float32) for name in inputs}


def _example_inputs(ppo: PPO) -> tuple[Tensor, ...]:
    p, r = ppo.spec.dim, ppo.spec.mag_dim
    out = [torch.zeros(2, ppo.obs_dim)]
    if ppo.config.prior_mode != "none":
        out.append(torch.full((2, p), 1.0 / p))
    if ppo.config.residual:
        out.append(torch.zeros(2, p, r))
    return tuple(out)


def onnx_bytes(ppo: PPO, algo: AlgoConfig) -> bytes:
    """The ONNX model of the run's deterministic actor (byte-identical for the same run)."""
    try:
        import onnx
    except ImportError:
        raise ExportError("--onnx needs the onnx package: pip install -e '.[deploy]'") from None

    actor = DeterministicActor(ppo).eval()
    inputs, outputs = onnx_io(ppo)
    buffer = io.BytesIO()
    # the trace's only Python bools are shape checks (constant for every batch size), and
    # the TorchScript exporter announces its own deprecation: neither concerns the user
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(actor, _example_inputs(ppo), buffer, input_names=inputs,
                          output_names=outputs, opset_version=ONNX_OPSET, dynamo=False,
                          dynamic_axes={n: {0: "batch"} for n in (*inputs, *outputs)})
    model = onnx.load_from_string(buffer.getvalue())
    meta = {"bolttwin.algo": algo.name, "bolttwin.action_type": algo.action_type,
            "bolttwin.history": str(algo.history), "bolttwin.estimate": str(algo.estimate),
            "bolttwin.observation": "twin.observation.ObservationLayout.encode",
            "bolttwin.move": "twin.actions.shaft_move"}
    for key, value in meta.items():
        model.metadata_props.add(key=key, value=value)
    model.doc_string = ("bolttwin deterministic actor: observation (ObservationLayout.encode)"
                        " -> action in the env's action space (twin.actions.shaft_move maps"
                        " it to the shaft move)")
    return model.SerializeToString()


def export_onnx(run_dir: Path, out: Path) -> Path:
    """``bolttwin export RUN_DIR --onnx OUT``."""
    ppo, algo = load_run(run_dir)
    data = onnx_bytes(ppo, algo)
    with atomic_output(out, "--onnx") as tmp:
        tmp.write_bytes(data)
    return out


# --------------------------------------------------------------------------- C sources
def _floats(values: np.ndarray, per_line: int = 6) -> str:
    """C initialiser of float32 constants, each the shortest text that round-trips."""
    items = [np.format_float_scientific(np.float32(v), unique=True, exp_digits=2) + "f"
             for v in np.asarray(values, dtype=np.float32).reshape(-1)]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n    " + ",\n    ".join(lines) + "}"


def _doubles(values: list[float]) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def _actor_layers(ppo: PPO) -> list[nn.Linear]:
    layers = [m for m in ppo.model.actor if isinstance(m, nn.Linear)]
    if len(layers) != 3:
        raise ExportError(f"actor has {len(layers)} linear layers; the policy FMU has 3")
    return layers


def start_values(scenario: Scenario) -> list[float]:
    """Parameter start values of the FMU (a scenario's controller parameters), then zero
    inputs and outputs."""
    from twin.env import controller_parameters  # lazy: the env's imports

    params = controller_parameters(scenario)
    return [params[name] for name in FMU_PARAMETERS] + [0.0] * (len(FMU_INPUTS)
                                                               + len(FMU_OUTPUTS))


def model_header(ppo: PPO, layout: ObservationLayout, scenario: Scenario) -> str:
    """``policy_model.h``: sizes, GUID and weights of the run (deterministic text)."""
    w = [layer.weight.detach().numpy() for layer in _actor_layers(ppo)]
    b = [layer.bias.detach().numpy() for layer in _actor_layers(ppo)]
    norm = ppo.model.obs_norm
    mean = norm.mean.float().numpy() if norm is not None else np.zeros(ppo.obs_dim)
    std = (torch.sqrt(norm.var + norm.eps).float().numpy() if norm is not None
           else np.ones(ppo.obs_dim))
    hidden, act_dim = w[0].shape[0], w[2].shape[0]
    body = "\n".join([
        f"#define OBS_DIM {ppo.obs_dim}", f"#define HISTORY {layout.history}",
        f"#define HIDDEN {hidden}", f"#define ACT_DIM {act_dim}",
        f"#define ACT_TANH {int(ppo.config.activation == 'tanh')}",
        f"#define NORMALISE {int(norm is not None)}",
        f"#define OBS_CLIP {float(norm.clip if norm is not None else 0.0)!r}f",
        f"#define OBS_BOUND {OBS_BOUND!r}",
        f"static const double START_VALUES[] = {_doubles(start_values(scenario))};",
        f"static const float OBS_MEAN[OBS_DIM] = {_floats(mean)};",
        f"static const float OBS_STD[OBS_DIM] = {_floats(std)};",
        f"static const float W0[HIDDEN][OBS_DIM] = {_floats(w[0])};",
        f"static const float B0[HIDDEN] = {_floats(b[0])};",
        f"static const float W1[HIDDEN][HIDDEN] = {_floats(w[1])};",
        f"static const float B1[HIDDEN] = {_floats(b[1])};",
        f"static const float W2[ACT_DIM][HIDDEN] = {_floats(w[2])};",
        f"static const float B2[ACT_DIM] = {_floats(b[2])};",
        f"static const float ACT_LOW[ACT_DIM] = {_floats(np.array(ppo.spec.low))};",
        f"static const float ACT_HIGH[ACT_DIM] = {_floats(np.array(ppo.spec.high))};", ""])
    guid = "{" + str(uuid.UUID(bytes=hashlib.sha256(body.encode()).digest()[:16])) + "}"
    return ("/* Generated by `bolttwin export --fmu`: the trained actor of one run. */\n"
            "#ifndef POLICY_MODEL_H\n#define POLICY_MODEL_H\n"
            f'#define POLICY_GUID "{guid}"\n' + body + "#endif\n")


def header_guid(header: str) -> str:
    return header.split('POLICY_GUID "', 1)[1].split('"', 1)[0]


_VARIABLE_DOCS = {
    "shaft_travel_max_mm": ("mm", "Setpoints are scaled back onto this circle round the "
                            "engagement position (episode.shaft_travel_max_mm)"),
    "sample_period_s": ("s", "The policy decides at start + k * sample_period_s (one env "
                        "step); 0: every step"),
    "theta_xz_deg": ("deg", "Measured pose: tilt in the xz plane"),
    "theta_yz_deg": ("deg", "Measured pose: tilt in the yz plane"),
    "s_x_mm": ("mm", "Measured pose: head offset x"),
    "s_y_mm": ("mm", "Measured pose: head offset y"),
    "x_set_mm": ("mm", "Shaft setpoint x (to the servo)"),
    "y_set_mm": ("mm", "Shaft setpoint y (to the servo)"),
    "move_x_mm": ("mm", "Move applied at this step (0 between decisions)"),
    "move_y_mm": ("mm", "Move applied at this step (0 between decisions)"),
}


def _unit(name: str) -> str:
    return _VARIABLE_DOCS.get(name, (name.rsplit("_", 1)[-1], ""))[0]


def model_description(guid: str, starts: list[float], algo_name: str) -> str:
    """``modelDescription.xml`` of the policy FMU."""
    rows = []
    names = (*FMU_PARAMETERS, *FMU_INPUTS, *FMU_OUTPUTS)
    for vr, name in enumerate(names):
        unit = _unit(name)
        unit_attr = f' unit="{unit}"' if unit in ("mm", "deg", "s") else ""
        doc = _VARIABLE_DOCS.get(name, ("", f"Joint context: {name} (twin.observation."
                                            "JointContext)"))[1]
        if name in FMU_PARAMETERS:
            attrs = 'causality="parameter" variability="fixed" initial="exact"'
            real = f"<Real{unit_attr} start=\"{starts[vr]!r}\"/>"
        elif name in FMU_INPUTS:
            attrs = 'causality="input" variability="continuous"'
            real = f"<Real{unit_attr} start=\"0.0\"/>"
        else:
            attrs = 'causality="output" variability="discrete" initial="exact"'
            real = f"<Real{unit_attr} start=\"0.0\"/>"
        rows.append(f'    <!-- {vr + 1} --><ScalarVariable name="{name}" valueReference="{vr}" '
                    f'{attrs} description="{doc}">\n      {real}\n    </ScalarVariable>')
    first_out = len(FMU_PARAMETERS) + len(FMU_INPUTS) + 1
    outputs = "\n".join(f'      <Unknown index="{first_out + i}" dependencies=""/>'
                        for i in range(len(FMU_OUTPUTS)))
    source_files = "\n".join(f'      <File name="{name}"/>' for name in FMU_SOURCE_FILES
                             if name.endswith(".c"))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="{MODEL_IDENTIFIER}"
  guid="{guid}"
  description="{DESCRIPTION.format(algo_name)}"
  generationTool="bolttwin export --fmu"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{MODEL_IDENTIFIER}"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
{source_files}
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="mm"><BaseUnit m="1" factor="0.001"/></Unit>
    <Unit name="deg"><BaseUnit rad="1" factor="0.017453292519943295"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logEvents" description="Life-cycle events (debug; needs loggingOn)"/>
    <Category name="logStatusError" description="Errors; always reported"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="2" stepSize="0.01"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <!-- outputs change only in doStep: no direct feedthrough -->
    <Outputs>
{outputs}
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def generated_sources(ppo: PPO, algo: AlgoConfig, scenario: Scenario | None = None
                      ) -> dict[str, bytes]:
    """Every file the policy FMU is built from: ``{name: content}`` (deterministic)."""
    scenario = scenario or load_default_scenario()
    header = model_header(ppo, algo.layout, scenario)
    files = {name: (folder / name).read_bytes() for name, folder in _COPIED_SOURCES.items()}
    files["policy_model.h"] = header.encode()
    files["modelDescription.xml"] = model_description(
        header_guid(header), start_values(scenario), algo.name).encode()
    return files


# --------------------------------------------------------------------------- FMU
def _fmu_build_module() -> Any:
    """``fmus/build.py`` (the project's CMake FMU build), imported by path."""
    path = ROOT / "fmus" / "build.py"
    spec = importlib.util.spec_from_file_location("_bolttwin_fmu_build", path)
    if spec is None or spec.loader is None or not path.is_file():
        raise ExportError(f"{path}: the FMU build script is missing; export --fmu runs from a "
                          "checkout of the project")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build_policy_fmu(files: dict[str, bytes], write: Callable[[Path], None]) -> None:
    """Compile ``files`` with CMake into a validated ``.fmu``; ``write(fmu)`` gets it."""
    from fmpy.validation import validate_fmu

    build = _fmu_build_module()
    build.BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="policy-fmu-", dir=build.BUILD_DIR) as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        for name, data in files.items():
            (src / name).write_bytes(data)
        try:
            fmu = build.build_cmake_fmu(src, MODEL_IDENTIFIER, Path(tmp) / "out",
                                        sources=FMU_SOURCE_FILES)
        except build.BuildError as err:
            raise ExportError(f"policy FMU build failed: {err}") from None
        problems = validate_fmu(str(fmu))
        if problems:
            raise ExportError(f"policy FMU fails fmpy validate: {'; '.join(problems[:5])}")
        write(fmu)


def export_fmu(run_dir: Path, out: Path, scenario: Scenario | None = None) -> Path:
    """``bolttwin export RUN_DIR --fmu OUT [--scenario FILE]``: the joint parameters' start
    values are the scenario's (default: the default scenario's)."""
    ppo, algo = load_run(run_dir)
    check_fmu_exportable(run_dir, algo, "a policy FMU")
    files = generated_sources(ppo, algo, scenario)
    with atomic_output(out, "--fmu") as tmp:
        build_policy_fmu(files, lambda fmu: shutil.copyfile(fmu, tmp))
    return out


__all__ = ["DeterministicActor", "ExportError", "atomic_output", "build_policy_fmu",
           "export_fmu", "export_onnx", "fmu_blockers", "generated_sources", "load_run",
           "onnx_bytes", "onnx_feeds", "onnx_io"]
