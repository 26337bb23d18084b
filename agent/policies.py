"""Policies for batch evaluation: ``random``, ``rule``, ``geometric`` or a trained run.

``load_policy(spec)`` turns the ``--policy`` value of ``bolttwin evaluate`` into a
``Policy``:

* ``random``: uniform ``tree`` actions (path uniform in 0..3, magnitudes uniform in
  [-1, 1]) from an RNG seeded per episode, so an episode is the same on any worker;
* ``rule``: the paper's prior-knowledge rule per root (``twin.controllers.rule_action``);
* ``geometric``: the contact-aware controller (``twin.controllers.geometric_action``);
* a ``.fmu`` file, or a ``.yaml`` mapping file of role ``controller``: a controller FMU (the
  policy FMU of ``bolttwin export --fmu``, or a third party's) run *inside* the
  co-simulation (``ControllerFmuPolicy``): the env passes it each vision frame and it sets
  the shaft setpoint itself;
* anything else: a training run folder (``model.pt`` + ``config.json``), the
  deterministic agent of ``agent.trained.load_trained`` (torch is imported only then); a
  model file in a run folder, ``RUN_DIR/best.pt`` (the policy of the run's best
  evaluation) or ``RUN_DIR/model.pt``, names that file of the run.

The evaluator builds each policy's environment with its ``action_type`` and observation
``layout``, calls ``reset(seed=..., scenario=...)`` before every episode, then ``act(obs)``
each step. A missing or corrupt run folder is a ``PolicyError`` that names the folder, the
file and what was expected.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from twin.actions import ACTION_TYPES, TREE_ACTIONS
from twin.controllers import CONTROLLERS, control
from twin.observation import ObservationLayout
from twin.scenario import Scenario

#: Files a training run folder holds (written by ``agent.train``).
RUN_FILES = ("model.pt", "config.json")
#: Model files of a run folder a ``--policy`` may name (``agent.trained``).
MODEL_FILES = ("model.pt", "best.pt")
#: Mixed into the random policy's seed so its stream differs from the env's own.
RANDOM_POLICY_SALT = 0x5EED
BUILTIN_POLICIES = ("random", *CONTROLLERS)


class PolicyError(ValueError):
    """A ``--policy`` value that cannot be turned into a policy; the message says why."""


@runtime_checkable
class Policy(Protocol):
    """What the evaluator needs of a policy."""

    name: str
    """Label in the results (``policy`` column)."""
    action_type: str
    """The env's action space: one of ``twin.actions.ACTION_TYPES``."""
    layout: ObservationLayout
    """The env's observation layout."""

    def reset(self, *, seed: int, scenario: Scenario) -> None:
        """Start an episode of ``scenario`` whose env is reset with ``seed``."""

    def act(self, obs: np.ndarray) -> Any:
        """Action for the measured ``(theta_yz, theta_xz, s_y, s_x)`` observation."""


class RandomPolicy:
    """Uniform random ``tree`` actions; the RNG restarts from each episode's seed."""

    name = "random"
    action_type = "tree"
    layout = ObservationLayout()

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, *, seed: int, scenario: Scenario) -> None:
        self._rng = np.random.default_rng([seed, RANDOM_POLICY_SALT])

    def act(self, obs: np.ndarray) -> dict[str, Any]:
        path = int(self._rng.integers(len(TREE_ACTIONS)))
        magnitude = self._rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
        return {"path": path, "magnitude": magnitude}


class ControllerPolicy:
    """A scripted controller of ``twin.controllers`` (acts on the observation alone)."""

    action_type = "tree"
    layout = ObservationLayout()

    def __init__(self, name: str) -> None:
        if name not in CONTROLLERS:
            raise PolicyError(f"controller {name!r}: expected one of {tuple(CONTROLLERS)}")
        self.name = name

    def reset(self, *, seed: int, scenario: Scenario) -> None:
        pass

    def act(self, obs: np.ndarray) -> dict[str, Any]:
        return control(self.name, obs, self.layout)


class TrainedPolicy:
    """The deterministic agent of a training run (``load_trained_policy``); seeds torch per
    episode, so a sampling prior stays reproducible."""

    def __init__(self, run_dir: Path, ppo: Any, action_type: str,
                 layout: ObservationLayout, model: str = "model.pt") -> None:
        self.run_dir, self.model = run_dir, model
        self.name = trained_name(run_dir, model)
        self.ppo, self.action_type, self.layout = ppo, action_type, layout

    def reset(self, *, seed: int, scenario: Scenario) -> None:
        import torch

        torch.manual_seed(seed)

    def act(self, obs: np.ndarray) -> Any:
        return self.ppo.act(obs, deterministic=True)


class ControllerFmuPolicy:
    """A controller FMU in the loop: the env is built with ``controller`` and ignores the
    action, so ``act`` returns a placeholder move."""

    action_type = "shaft"
    layout = ObservationLayout(estimate=False)

    def __init__(self, path: Path) -> None:
        if not path.is_file():
            raise PolicyError(f"--policy = {str(path)!r}: no such file; expected a controller "
                              "FMU (bolttwin export --fmu) or a controller mapping file")
        self.controller = str(path.resolve())
        self.name = path.stem
        self._check()

    def _check(self) -> None:
        """The FMU (or the mapping's) against the controller role now, before any episode
        (the env would find a wrong FMU only when the first task builds its plant)."""
        from twin.fmu import FMUError
        from twin.mapping import MappingError, check_binding, open_fmu, resolve_binding
        from twin.plant import fmu_dir

        try:
            binding = resolve_binding("controller", self.controller, fmu_dir(), Path.cwd())
            with open_fmu(binding) as fmu:
                check_binding(binding, fmu)
        except (MappingError, FMUError) as err:
            text = str(err).removeprefix("<default controller>: ")  # a .fmu: no mapping
            raise PolicyError(f"--policy = {self.controller!r}: {text}") from None

    def reset(self, *, seed: int, scenario: Scenario) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(2, dtype=np.float32)


#: Exported artefacts ``evaluate`` cannot play, by suffix.
EXPORTS = {".onnx": "an ONNX actor (bolttwin export --onnx)",
           ".ssp": "a closed loop as SSP (bolttwin export --ssp)"}


def is_controller_spec(spec: str) -> bool:
    """Whether ``--policy`` names a controller FMU or a controller mapping file."""
    return Path(spec).suffix in {".fmu", ".yaml", ".yml"}


def run_spec(spec: str) -> tuple[Path, str]:
    """A trained policy's ``--policy`` value -> (run folder, model file): ``RUN_DIR`` is its
    ``model.pt``; ``RUN_DIR/best.pt`` or ``RUN_DIR/model.pt`` that file."""
    path = Path(spec)
    if path.suffix == ".pt":
        if path.name not in MODEL_FILES:
            problem = "is not a model file of a run" if path.exists() else "no such file"
            raise PolicyError(f"{spec}: {problem}; expected a run folder or its "
                              f"{' or '.join(MODEL_FILES)}")
        return path.parent, path.name
    if path.suffix in EXPORTS and path.is_file():  # what export writes, not what it plays
        raise PolicyError(f"--policy = {spec!r}: {EXPORTS[path.suffix]}, which evaluate does "
                          "not play; expected the run folder it was exported from (or, for a "
                          "policy FMU, the .fmu)")
    return path, "model.pt"


def trained_name(run_dir: Path, model: str = "model.pt") -> str:
    """A trained policy's short name: the run folder's, ``RUN-best`` for its ``best.pt``."""
    return run_dir.name if model == "model.pt" else f"{run_dir.name}-{Path(model).stem}"


def check_run_folder(run_dir: Path, spec: str, model: str = "model.pt") -> None:
    """``PolicyError`` unless ``run_dir`` holds a training run's files, ``model`` among
    them (also for export)."""
    if not run_dir.is_dir():
        raise PolicyError(f"--policy = {spec!r}: no such run folder; expected "
                          f"{' or '.join(BUILTIN_POLICIES)}, a training run folder holding "
                          f"{' and '.join(RUN_FILES)}, a controller .fmu or a controller "
                          "mapping .yaml")
    missing = [name for name in (model, "config.json") if not (run_dir / name).is_file()]
    if model == "best.pt" and missing == ["best.pt"]:
        raise PolicyError(f"{run_dir}: no best.pt (bolttwin train writes it at each "
                          "evaluation that beats the run's earlier ones: a run trained "
                          "without evaluations, or before best.pt existed, has none); "
                          "expected a run trained with --eval-episodes > 0, or the folder "
                          "itself for model.pt")
    if missing:
        raise PolicyError(f"{run_dir}: not a training run folder ({', '.join(missing)} "
                          f"missing); expected {' and '.join(RUN_FILES)} written by agent.train")
    config = run_dir / "config.json"
    try:
        json.loads(config.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyError(f"{config}: corrupt run config ({err}); expected the JSON "
                          "written by agent.train") from None


def load_trained_policy(run_dir: Path, model: str = "model.pt") -> TrainedPolicy:
    """The trained policy of a run folder (``agent.trained.load_trained``); ``PolicyError``
    naming the folder for a file that does not load."""
    from agent.trained import load_trained  # lazy: torch

    try:
        ppo, algo = load_trained(run_dir, model)
    except ValueError as err:  # our loader's: it names the file and the problem already
        raise PolicyError(f"{run_dir}: cannot load the trained policy: {err}") from None
    except Exception as err:  # torch/pickle raise many kinds for a bad file
        raise PolicyError(f"{run_dir}: cannot load the trained policy "
                          f"({type(err).__name__}: {err}); expected {model} and config.json "
                          "as written by agent.train") from None
    if algo.action_type not in ACTION_TYPES:
        raise PolicyError(f"{run_dir}: the trained policy has action_type = "
                          f"{algo.action_type!r}; expected one of {ACTION_TYPES}")
    return TrainedPolicy(run_dir, ppo, algo.action_type, algo.layout, model)


def load_policy(spec: str) -> Policy:
    """``random``, ``rule`` or a training run folder -> a ``Policy``."""
    if spec == "random":
        return RandomPolicy()
    if spec in CONTROLLERS:
        return ControllerPolicy(spec)
    if is_controller_spec(spec):
        return ControllerFmuPolicy(Path(spec))
    run_dir, model = run_spec(spec)
    check_run_folder(run_dir, spec, model)
    return load_trained_policy(run_dir, model)


def policy_fingerprint(spec: str) -> str:
    """What identifies a policy's behaviour: the name, or the digest of a run's model
    file."""
    if spec in BUILTIN_POLICIES:
        return spec
    if is_controller_spec(spec):  # the artefact itself identifies it
        path = Path(spec)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.is_file() else "?"
        return f"controller:{path.resolve()}:{digest}"
    run_dir, name = run_spec(spec)
    model = run_dir / name
    digest = hashlib.sha256(model.read_bytes()).hexdigest()[:16] if model.is_file() else "?"
    where = run_dir if name == "model.pt" else model  # a run folder: as before best.pt
    return f"run:{where.resolve()}:{digest}"


__all__ = [
    "BUILTIN_POLICIES",
    "ControllerFmuPolicy",
    "ControllerPolicy",
    "Policy",
    "PolicyError",
    "RandomPolicy",
    "TrainedPolicy",
    "check_run_folder",
    "load_policy",
    "load_trained_policy",
    "policy_fingerprint",
    "run_spec",
    "trained_name",
]
