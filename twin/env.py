"""Gymnasium environment of the bolt posture correction task (``BoltPosture-v1``).

## Description
A bolt sits tilted and offset in a clearance hole; the tightening shaft's socket is on
its head. Each step the agent moves the shaft (via the x-y servo stage); the co-simulated
plant (servo FMU + Exudyn bolt FMU, or the same models in-process) responds, a vision
system measures the new posture, and the station folds that frame and its own move into
its pose estimate (``twin.estimator``). Goal: bolt upright and centred.

One environment may hold several scenarios (joints): each episode draws one of them
uniformly (``options={"scenario": i}`` picks one), so one policy learns every joint.

## Observation space
``Box(n,) float32``, scale-free (tilts / the joint's max tilt, offsets / its radial
clearance, moves / the max move) plus the joint's context: the station's estimate and its
deviations, the last ``history`` vision frames and moves, the context
(``twin.observation.ObservationLayout`` gives the layout and decodes it). Frames are the
true pose plus the scenario's calibration bias and Gaussian noise; a lost frame (dropout)
repeats the previous one and the estimator skips it.

## Action spaces (``action_type``)
``tree`` (one leaf per root of the probabilistic tree, one magnitude per root), ``flat``
(the six primitives summed) and ``shaft`` (plain ``dx, dy``); ``twin.actions`` gives the
spaces and what each action asks of the shaft under the scenario's ``rotation_model``
(``contact``: the contact-aware joint model on the station's estimate; ``lever``: the
earlier lever-only reading). Setpoints are scaled back onto the circle of
``shaft_travel_max_mm`` round the engagement position (the stage's travel);
``info["travel_limited"]`` says when a step's setpoint was (``info["shaft_set_mm"]`` is the
setpoint; ``info["estimator_restarts"]`` counts the episode's filter restarts); with
``episode.plan_within_travel`` a tree rotation whose move would leave the circle takes the
first move of a path the joint model finds within it (``twin.travel``). With ``controller`` (a
controller FMU or mapping file, ``fmu`` plant) the action is ignored: the controller FMU in
the co-simulation gets each newest vision frame and sets the shaft setpoint itself
(``twin.plant.FmuPlant.step_controlled``).

## Reward
``scenario.episode.reward`` of ``twin.rewards`` on the posture loss (2-norm of the true
posture normalised by ``reward_normalisation``); adaptive (paper eq. 16):
``cos(pi L / (2 L_max)) - 1``, minus ``episode.move_cost`` per move (the station's cycle
time; 0 by default). On failure the step also gets the worst per-step reward for each
remaining step, so failing early never pays.

## Starting state
A pose drawn from ``scenario.initial_pose`` (feasible in the clearance), bolt at rest,
socket engaged, shaft at ``(0, 0)``. ``options={"pose": (theta_xz, theta_yz, s_x, s_y)}``
forces a pose.

## Episode end
* terminated, success: with ``episode.acceptance = "true_state"`` when the true pose is
  within tolerance (``|theta_xz|, |theta_yz| <= tilt_tol_deg``, radial offset
  ``<= offset_tol_mm``); with ``"measured"`` when the station's estimate is within the
  tolerances by ``acceptance_z`` standard deviations (``info["accepted"]``), success being
  scored on the true pose then;
* terminated, failure: ``info["failure"]`` = ``"jam"`` (hole-wall force above
  ``jam_force_n``), ``"socket_slip"`` (socket deflection above ``socket_disengage_mm``) or
  ``"false_accept"`` (measured acceptance while the true pose is out of tolerance);
* truncated: ``max_steps`` of the episode's scenario (the environment counts them itself)
  or a plant fault (FMU error status, solver failure, non-finite output:
  ``info["failure"] = "plant_error"``, the message in ``info["error"]``; the observation
  and reward are those of the last good state). A plant that does not initialise at
  ``reset`` raises ``ScenarioError`` naming the scenario file and the initial pose.

## Version history
* v1: scale-free observation with the station's estimate, history and joint context; tree
  actions take a leaf under each root; contact-aware rotation; measured acceptance;
  several scenarios per environment; the environment truncates at ``max_steps``.
* v0: measured pose only, one root per tree action, lever-only rotation.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from twin.actions import ACTION_TYPES, ActionType, action_space, asked_tilt_change, shaft_move
from twin.bolt_model import BoltModelError, BoltModelParams, BoltPose
from twin.estimator import PoseEstimator
from twin.fmu import FMUError
from twin.kinematics import Pose
from twin.observation import OBS_BOUND, JointContext, ObservationLayout
from twin.plant import FmuPlant, InProcessPlant, Plant, PlantOutputs, check_in_process
from twin.rewards import Normalisation, RewardFn, get_reward
from twin.scenario import Scenario, ScenarioError, load_default_scenario, load_scenario
from twin.travel import plan_rotation

log = logging.getLogger(__name__)
PlantKind = Literal["fmu", "inprocess"]
ScenarioSpec = Scenario | str
#: Height of the head above the plate as placed (the twin's bolt model places it so).
BEARING_GAP_MM = BoltModelParams.__dataclass_fields__["bearing_gap_mm"].default
#: A controller FMU's setpoint this close to the travel circle (relative) counts as
#: scaled back onto it (``info["travel_limited"]``).
TRAVEL_ON_CIRCLE_RTOL = 1e-9


def make_plant(scenario: Scenario, kind: PlantKind, controller: str | None = None) -> Plant:
    """The plant of a scenario: co-simulated FMUs (``fmu``) or in-process models; with a
    ``controller`` FMU (or controller mapping file) in the loop (``fmu`` only)."""
    if kind == "inprocess":
        if controller is not None:
            raise ValueError(f"controller {controller}: a controller FMU needs plant 'fmu'")
        return InProcessPlant(scenario)
    if kind == "fmu":
        if controller is None:
            return FmuPlant(scenario)
        return FmuPlant(scenario, controller=controller,
                        controller_parameters=controller_parameters(scenario))
    raise ValueError(f"plant = {kind!r}: expected 'fmu' or 'inprocess'")


def joint_context(scenario: Scenario) -> JointContext:
    """What the station knows of a scenario's joint (``twin.observation.JointContext``)."""
    st, ep, sn = scenario.station, scenario.episode, scenario.sensing
    springback = (st.socket_angular_play_deg
                  + st.socket_slip_moment_nmm / st.socket_rot_stiffness_nmm_per_deg)
    return JointContext.create(
        scenario.geometry(), bearing_gap_mm=BEARING_GAP_MM, springback_deg=springback,
        tilt_tol_deg=ep.tilt_tol_deg, offset_tol_mm=ep.offset_tol_mm,
        max_move_mm=ep.max_shaft_move_mm, max_tilt_step_deg=ep.max_tilt_step_deg,
        noise_mm=sn.frame_noise_mm, noise_deg=sn.frame_noise_deg,
        wall_friction=scenario.joint.friction_wall,
        servo_saturation_mm=st.servo_v_max_mm_s / st.servo_kp_per_s)


def controller_parameters(scenario: Scenario) -> dict[str, float]:
    """What a controller FMU in the loop is told per episode: the joint context
    (``JointContext`` field names and units), the travel limit and its sample period (one
    env step)."""
    values = {k: float(v) for k, v in asdict(joint_context(scenario)).items()}
    values["shaft_travel_max_mm"] = float(scenario.episode.shaft_travel_max_mm)
    values["sample_period_s"] = (scenario.plant.communication_step_s
                                 * scenario.communication_steps_per_env_step)
    return values


@dataclass
class _Joint:
    """One scenario of the environment and everything derived from it."""

    scenario: Scenario
    context: JointContext
    reward: RewardFn
    norm: Normalisation
    plant: Plant | None = None


#: How far (mm, plus a quarter of the radial clearance) a reported pose may put the shank
#: through the hole wall before the env calls it impossible (``BoltPostureEnv._impossible``).
IMPOSSIBLE_WALL_MM = 0.1
#: The keys ``BoltPostureEnv.reset`` reads from ``options``.
RESET_OPTIONS = frozenset({"scenario", "pose"})


def _pose_text(pose: BoltPose) -> str:
    """A pose for a message: ``theta_xz_deg 1.113, ...`` (four significant digits)."""
    return ", ".join(f"{name} {value:.4g}" for name, value in zip(pose._fields, pose,
                                                                  strict=True))


def _pose_option(value: Any) -> BoltPose:
    """``options["pose"]`` as a pose: four finite numbers (deg, deg, mm, mm)."""
    numbers: list[float] = []
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes)):
        try:  # a sequence of four numbers (not a string of digits, a dict's keys, a set)
            numbers = [float(v) for v in value if not isinstance(v, (str, bytes, bool))]
        except (TypeError, ValueError):
            numbers = []
        numbers = numbers if len(numbers) == len(value) else []
    if len(numbers) != len(BoltPose._fields) or not all(map(math.isfinite, numbers)):
        raise ValueError(f"options['pose'] = {value!r}: expected four finite numbers "
                         f"({', '.join(BoltPose._fields)}; deg, deg, mm, mm)")
    return BoltPose(*numbers)


class BoltPostureEnv(gym.Env[np.ndarray, Any]):
    """See the module docstring for the full specification."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, scenario: ScenarioSpec | Sequence[ScenarioSpec] | None = None,
                 action_type: ActionType = "tree", plant: PlantKind = "fmu",
                 history: int = 1, estimate: bool = True, controller: str | None = None
                 ) -> None:
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type = {action_type!r}: expected one of {ACTION_TYPES}")
        if plant not in ("fmu", "inprocess"):
            raise ValueError(f"plant = {plant!r}: expected 'fmu' or 'inprocess'")
        specs = ([scenario] if scenario is None or isinstance(scenario, Scenario | str)
                 else list(scenario))
        if not specs:
            raise ValueError("BoltPostureEnv: expected at least one scenario")
        scenarios = [load_scenario(s) if isinstance(s, str) else (s or load_default_scenario())
                     for s in specs]
        if plant == "inprocess":  # every one now: plants are built when a scenario is drawn
            for s in scenarios:
                check_in_process(s)
        self._joints = [_Joint(s, joint_context(s), get_reward(s.episode.reward),
                               Normalisation.from_name(s.episode.reward_normalisation,
                                                       s.geometry())) for s in scenarios]
        self.action_type = action_type
        self.layout = ObservationLayout(history, estimate)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.layout.size,),
                                            dtype=np.float32)
        self.action_space = action_space(action_type)
        self._plant_kind = plant
        self.controller = controller
        self._index = 0
        self._select(0)
        self._setpoint = np.zeros(2)
        self._steps = 0
        self._last: PlantOutputs | None = None
        self._frames: deque[Pose] = deque(maxlen=history)
        self._moves: deque[tuple[float, float]] = deque(maxlen=history)
        self.dropped = False
        self._head0 = np.zeros(2)
        self._travel_limited = False

    # ----------------------------------------------------------------- scenarios
    @property
    def scenarios(self) -> list[Scenario]:
        """The scenarios this environment draws from."""
        return [j.scenario for j in self._joints]

    def _select(self, index: int) -> None:
        joint = self._joints[index]
        if joint.plant is None:
            joint.plant = make_plant(joint.scenario, self._plant_kind, self.controller)
        self._index = index
        self.scenario = joint.scenario
        self.context = joint.context
        self.geometry = joint.scenario.geometry()
        self.plant: Plant = joint.plant
        self.estimator = PoseEstimator(joint.context.kinematics(),
                                       joint.scenario.sensing.frame_noise_deg,
                                       joint.scenario.sensing.frame_noise_mm,
                                       joint.context.springback_deg)

    @property
    def max_steps(self) -> int:
        """Step limit of the current episode's scenario."""
        return self.scenario.episode.max_steps

    # ----------------------------------------------------------------- actions
    def shaft_move_mm(self, action: Any) -> np.ndarray:
        """Shaft displacement (dx, dy) in mm that ``action`` asks for now (before the
        setpoint's travel limit; with ``episode.plan_within_travel`` a tree rotation whose
        move would leave the travel circle is planned within it, ``twin.travel``)."""
        ep = self.scenario.episode
        move = shaft_move(action, self.action_type, self.estimator.pose, self.context,
                          ep.rotation_model)
        if not (ep.plan_within_travel and self.action_type == "tree"
                and ep.rotation_model == "contact"):
            return move
        x, y = float(self._setpoint[0] + move[0]), float(self._setpoint[1] + move[1])
        change = asked_tilt_change(action, self.context)
        if change is None or math.hypot(x, y) <= ep.shaft_travel_max_mm:
            return move
        pose = self.estimator.pose
        planned = plan_rotation(
            self.context.kinematics(), pose, (pose[0] + change[0], pose[1] + change[1]),
            (float(self._setpoint[0]), float(self._setpoint[1])), ep.shaft_travel_max_mm,
            self.context.max_move_mm, (float(move[0]), float(move[1])))
        return np.array(planned)

    def _impossible(self, pose: BoltPose) -> str:
        """Why the plant's reported pose cannot be (the shank through the hole wall by
        more than ``IMPOSSIBLE_WALL_MM`` plus a quarter of the clearance; a mapping's output
        scale or variable gone wrong on an axis that starts at 0, which the reset's check
        cannot see), or "" (the twin's own episodes stay within 0.024 mm)."""
        g = self.geometry
        excess = max(g.edge_offsets_mm(*pose, BEARING_GAP_MM)) - g.radial_clearance_mm
        allowed = IMPOSSIBLE_WALL_MM + 0.25 * g.radial_clearance_mm
        if excess <= allowed:
            return ""
        source = getattr(getattr(self.plant, "bolt", None), "source", "the bolt model")
        return (f"{source}: the plant reports a pose the joint cannot hold "
                f"({_pose_text(pose)}: the shank {excess:.3g} mm through the hole wall, "
                f"more than {allowed:.3g}): a wrong output scale or variable in the mapping?")

    def _not_initialised(self, err: Exception, pose: BoltPose) -> ScenarioError:
        """The error for a plant that does not initialise at ``pose``: in the controller's
        file's name where the controller FMU failed, else in the scenario's."""
        at = _pose_text(pose)
        failed = {getattr(err, "component", None), getattr(err, "fmu", None)}
        where = (f"{self.controller}: the controller does not initialise in "
                 f"{self.scenario.source_name}"
                 if self.controller is not None and "controller" in failed else
                 f"{self.scenario.source_name}: the plant does not initialise")
        detail = " ".join(str(err).split())  # an FMU's message may span lines
        return ScenarioError(f"{where} at the initial pose ({at}): {detail}")

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = {} if options is None else options
        if not isinstance(options, Mapping):
            raise ValueError(f"options = {options!r}: expected a dict (keys "
                             f"{', '.join(sorted(RESET_OPTIONS))}) or None")
        unknown = sorted(set(options) - RESET_OPTIONS, key=str)
        if unknown:  # a typo would silently draw a random pose instead
            raise ValueError(f"options {unknown}: not a reset option; expected "
                             f"{', '.join(sorted(RESET_OPTIONS))}")
        if "scenario" in options:
            index = options["scenario"]
            if isinstance(index, bool) or not isinstance(index, (int, np.integer)) \
                    or not 0 <= index < len(self._joints):
                raise ValueError(f"options['scenario'] = {index!r}: expected an integer 0.."
                                 f"{len(self._joints) - 1}")
            index = int(index)
        else:
            index = int(self.np_random.integers(len(self._joints))) if len(self._joints) > 1 \
                else 0
        self._select(index)
        if "pose" in options:
            pose = _pose_option(options["pose"])
            if not self.geometry.pose_is_feasible(*pose, bearing_gap_mm=BEARING_GAP_MM):
                raise ValueError(f"options['pose'] = {tuple(pose)}: the shank would cut the "
                                 f"hole wall ({self.geometry.limits_text})")
        else:
            pose = BoltPose(*self.scenario.sample_initial_pose(self.np_random))
        try:
            self._last = self.plant.reset(pose)
        except (BoltModelError, FMUError) as err:  # e.g. a mapping's parameter the FMU refuses
            raise self._not_initialised(err, pose) from None
        self._head0 = np.array(pose[2:])
        self._setpoint = np.zeros(2)
        self._travel_limited = False
        self._steps = 0
        self._frames.clear()
        self._moves.clear()
        frame = self._measure(self._last)
        self.estimator.reset(frame)
        self._frames.appendleft(frame)
        return self._observe(), self._info(self._last, initial_pose=pose)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._last is None:
            raise RuntimeError("BoltPostureEnv.step called before reset")
        ep = self.scenario.episode
        applied = (0.0, 0.0)
        if self.controller is None:
            applied = self._move_to(self._setpoint + self.shaft_move_mm(action))
        self._steps += 1
        remaining = self.max_steps - self._steps
        try:
            if self.controller is None:
                out = self.plant.step((float(self._setpoint[0]), float(self._setpoint[1])))
            else:  # the controller FMU decides from the newest frame, as a policy would
                plant: Any = self.plant
                out = plant.step_controlled(tuple(self._frames[0]))
                # it keeps to the travel circle itself: take its setpoint as it is
                applied = self._move_to(np.array(plant.controller_setpoint()), limit=False)
            error = ("the plant returned non-finite outputs" if not out.is_finite()
                     else self._impossible(out.pose) or None)
        except (BoltModelError, FMUError, ValueError) as err:
            error = str(err)
        if error is not None:  # a plant fault truncates the episode; the state is unknown
            log.warning("plant fault at step %d of %s, episode truncated: %s", self._steps,
                        self.scenario.name, error)
            last = self._last
            reward = float(self._joints[self._index].reward(self._loss(last.pose)))
            return (self._observe(), reward, False, True,
                    self._info(last, failure="plant_error", error=error))
        self._last = out
        frame = self._measure(out)
        self.estimator.update(applied, None if self.dropped else frame)
        self._frames.appendleft(frame)
        self._moves.appendleft(applied)
        in_tolerance = self._within_tolerance(out.pose)
        accepted = self._accepted()
        failure = self._failure(out)
        if failure is None and accepted and not in_tolerance:
            failure = "false_accept"
        success = failure is None and accepted and in_tolerance
        loss = self._loss(out.pose)
        reward = float(self._joints[self._index].reward(loss, success=success)) - ep.move_cost
        if failure and ep.reward != "sparse":
            reward -= remaining * (1.0 + ep.move_cost)
        terminated = success or failure is not None
        truncated = not terminated and self._steps >= self.max_steps
        info = self._info(out, loss, failure=failure, success=success, accepted=accepted)
        return self._observe(), reward, terminated, truncated, info

    # ----------------------------------------------------------------- helpers
    def _move_to(self, setpoint: np.ndarray, limit: bool = True) -> tuple[float, float]:
        """Take ``setpoint`` (scaled back onto the travel circle, unless a controller FMU
        kept to it itself: ``limit=False``); returns the applied move."""
        travel = self.scenario.episode.shaft_travel_max_mm
        radius = float(np.hypot(*setpoint))
        if limit:
            self._travel_limited = radius > travel
            if self._travel_limited:
                setpoint *= travel / radius
        else:  # the controller scaled it back onto the circle: it lies on it (to rounding)
            self._travel_limited = radius >= travel * (1.0 - TRAVEL_ON_CIRCLE_RTOL)
        applied = (float(setpoint[0] - self._setpoint[0]), float(setpoint[1] - self._setpoint[1]))
        self._setpoint = setpoint
        return applied

    def _loss(self, pose: BoltPose) -> float:
        return self._joints[self._index].norm.loss(pose[1], pose[0], pose[3], pose[2])

    def _within_tolerance(self, pose: Sequence[float]) -> bool:
        ep = self.scenario.episode
        return (abs(pose[0]) <= ep.tilt_tol_deg and abs(pose[1]) <= ep.tilt_tol_deg
                and math.hypot(pose[2], pose[3]) <= ep.offset_tol_mm)

    def _accepted(self) -> bool:
        """The episode's acceptance rule after this step."""
        ep = self.scenario.episode
        if ep.acceptance == "true_state":
            return self._last is not None and self._within_tolerance(self._last.pose)
        x, sd, z = self.estimator.x, self.estimator.sigma, ep.acceptance_z
        return (abs(x[0]) + z * sd[0] <= ep.tilt_tol_deg
                and abs(x[1]) + z * sd[1] <= ep.tilt_tol_deg
                and math.hypot(x[2], x[3]) + z * max(sd[2], sd[3]) <= ep.offset_tol_mm)

    def socket_deflection_mm(self, out: PlantOutputs) -> float:
        """Lateral offset between the shaft and the head's displacement since reset."""
        pose, shaft, head0 = out.pose, out.shaft_xy_mm, self._head0
        dx = shaft[0] - (pose[2] - float(head0[0]))
        dy = shaft[1] - (pose[3] - float(head0[1]))
        return float(np.hypot(dx, dy))  # NumPy's (libm's) hypot, as before

    def _failure(self, out: PlantOutputs) -> str | None:
        if out.wall_force_n > self.scenario.episode.jam_force_n:
            return "jam"
        if self.socket_deflection_mm(out) > self.scenario.station.socket_disengage_mm:
            return "socket_slip"
        return None

    def _measure(self, out: PlantOutputs) -> Pose:
        """Vision frame: true pose + calibration bias + noise (the mean of
        ``frames_averaged`` frames' noise); a lost frame repeats the previous one
        (``self.dropped`` tells)."""
        sn = self.scenario.sensing
        noise = self.np_random.standard_normal(4)  # drawn always: same stream either way
        if sn.frames_averaged > 1:  # one frame: exactly the draws of before the option
            extra = self.np_random.standard_normal((sn.frames_averaged - 1, 4))
            noise = (noise + extra.sum(axis=0)) / sn.frames_averaged
        self.dropped = (bool(self._frames) and sn.dropout_probability > 0
                        and bool(self.np_random.random() < sn.dropout_probability))
        if self.dropped:
            return self._frames[0]
        sd, smm, bd, bmm = (sn.vision_noise_deg, sn.vision_noise_mm, sn.vision_bias_deg,
                            sn.vision_bias_mm)
        n = noise.tolist()
        p = out.pose  # (pose + bias) + sigma * noise per component, as NumPy did it
        return Pose(p[0] + bd + sd * n[0], p[1] + bd + sd * n[1], p[2] + bmm + smm * n[2],
                    p[3] + bmm + smm * n[3])

    def _observe(self) -> np.ndarray:
        return self.layout.encode(self.context, list(self._frames), list(self._moves),
                                  self.estimator.pose, self.estimator.sigma)

    def _info(self, out: PlantOutputs, loss: float | None = None, **extra: Any
              ) -> dict[str, Any]:
        info: dict[str, Any] = {
            "pose": tuple(float(v) for v in out.pose),
            "loss": self._loss(out.pose) if loss is None else loss,
            "frame": tuple(self._frames[0]) if self._frames else None,
            "estimate": tuple(self.estimator.pose),
            "estimate_sd": tuple(self.estimator.sigma.tolist()),
            "estimator_restarts": self.estimator.restarts,
            "shaft_set_mm": tuple(float(v) for v in self._setpoint),
            "travel_limited": self._travel_limited,
            "move_mm": self._moves[0] if self._moves else (0.0, 0.0),
            "shaft_mm": out.shaft_xy_mm, "wall_force_n": out.wall_force_n,
            "bearing_force_n": out.bearing_force_n,
            "wall_penetration_mm": out.wall_penetration_mm, "time_s": out.time_s,
            "success": False, "failure": None, "accepted": False,
            "vision_dropout": self.dropped, "scenario": self.scenario.name,
            "scenario_index": self._index, "acceptance": self.scenario.episode.acceptance,
        }
        info.update(extra)
        return info

    def close(self) -> None:
        for joint in self._joints:
            if joint.plant is not None:
                joint.plant.close()


ENV_ID = "BoltPosture-v1"


def register() -> None:
    """Register ``BoltPosture-v1`` (idempotent; the environment truncates by itself)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="twin.env:BoltPostureEnv")


def make_env(scenario: ScenarioSpec | Sequence[ScenarioSpec] | None = None,
             action_type: ActionType = "tree", plant: PlantKind = "fmu", history: int = 1,
             estimate: bool = True, controller: str | None = None
             ) -> gym.Env[np.ndarray, Any]:
    """``gymnasium.make('BoltPosture-v1', ...)``."""
    register()
    return gym.make(ENV_ID, scenario=scenario, action_type=action_type, plant=plant,
                    history=history, estimate=estimate, controller=controller)


__all__ = ["BEARING_GAP_MM", "ENV_ID", "BoltPostureEnv", "PlantKind", "controller_parameters",
           "joint_context",
           "make_env", "make_plant", "register"]
