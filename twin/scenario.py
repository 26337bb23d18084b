"""Scenario files: the typed, validated description of one bolt-tightening situation.

A scenario fixes the joint (ISO bolt and clearance hole), the station's socket and servo,
the distribution of initial pose errors, the vision noise, the episode rules and the
plant (FMUs and communication step). ``load_scenario`` reads a YAML file and raises one
``ScenarioError`` naming the file, the field path, the value and what was expected.

Units are part of the field names (``_mm``, ``_deg``, ``_s``...). Poses follow
``twin.geometry``: head-centre offsets ``S_x, S_y`` in mm and projection angles
``theta_xz, theta_yz`` in degrees.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from twin.geometry import (
    ISO273_HOLE_MM,
    ISO4017_HEAD_MM,
    PLACED_BEARING_GAP_MM,
    POSE_FIELDS,
    ClearanceClass,
    JointGeometry,
)
from twin.rewards import NormalisationName, RewardName
from twin.yamlio import load_yaml, read_user_file, show_value, unknown_field

#: Wall margin a sampled initial pose must keep (mm), so it does not start in contact.
FEASIBILITY_MARGIN_MM = 0.01
#: Rejection-sampling budget per pose; the default ranges accept about 28 % of draws.
MAX_DRAWS = 10_000
#: Relative tolerance for "step_time_s is an integer multiple of communication_step_s".
STEP_MULTIPLE_RTOL = 1e-9
#: Upper bound of ``episode.max_steps`` (500 s simulated at the default 0.05 s step).
MAX_EPISODE_STEPS = 10_000
#: Lower bound of ``station.servo_substep_s`` (a 1 MHz servo loop; finer ones only cost time:
#: the Python reference servo steps every sub-step) ...
MIN_SERVO_SUBSTEP_S = 1e-6
#: ... and at most this many servo sub-steps per communication step (about 0.5 s of the
#: Python servo's time; the C FMU refuses more than 1e9).
MAX_SERVO_SUBSTEPS = 100_000
#: Upper bound of ``sensing.frames_averaged`` (a second of a 1 kHz camera per move).
MAX_FRAMES_AVERAGED = 1000
#: Pose tables: at most this many bytes (50 MB) and rows; larger files are refused unread.
MAX_TABLE_BYTES = 50_000_000
MAX_TABLE_ROWS = 1_000_000
#: Set to 1 to let ``initial_pose.table`` name a file outside the scenario's folder tree
#: (the CLI's ``--allow-outside-tables`` sets it).
ALLOW_OUTSIDE_TABLES_ENV = "BOLTTWIN_ALLOW_OUTSIDE_TABLES"

Pose = tuple[float, float, float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message says where and why.

    ``field``, ``value`` and ``expected`` are set when the error belongs to one field
    (path relative to the model that raised it).
    """

    def __init__(self, message: str, *, field: tuple[str, ...] | None = None,
                 value: object = None, expected: str = "") -> None:
        super().__init__(message)
        self.field = field
        self.value = value
        self.expected = expected

    @classmethod
    def for_field(cls, field: tuple[str, ...], value: object, expected: str) -> ScenarioError:
        """Error about one field: ``"a.b = value: expected"``."""
        return cls(f"{'.'.join(field)} = {_show(value)}: {expected}", field=field,
                   value=value, expected=expected)


def _show(value: object, limit: int = 60) -> str:
    return show_value(value, limit)  # bounded: a YAML alias bomb is never walked in full


class _Section(BaseModel):
    # strict: YAML already types its scalars, so `yes` or "20" in a number field is a mistake.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False,
                              use_attribute_docstrings=True)


# Where a dimension JointGeometry rejects comes from in the scenario's joint section.
_GEOMETRY_FIELD = {
    "bolt_length_mm": "bolt_length_mm",
    "plate_thickness_mm": "plate_thickness_mm",
    "hole_diameter_mm": "hole_diameter_mm",
    "bearing_diameter_mm": "hole_diameter_mm",  # a hole override too wide for the head
}


class JointConfig(_Section):
    """The bolted joint: an ISO 4017 hex bolt in an ISO 273 clearance hole."""

    bolt_size: str = "M12"
    """Metric size name from the ISO 4017 table, M6 to M24."""
    head_type: Literal["hex", "socket_cap"] = "hex"
    """hex: ISO 4017 hex head; socket_cap: ISO 4762 socket head cap screw."""
    bolt_length_mm: float = Field(40.0, gt=0)
    """Shank length below the head's bearing face."""
    clearance_class: ClearanceClass = "medium"
    """ISO 273 clearance-hole series: fine, medium or coarse."""
    hole_diameter_mm: float | None = Field(None, gt=0)
    """Explicit hole diameter, overriding the ISO 273 table (null: use the table)."""
    plate_thickness_mm: float = Field(20.0, gt=0)
    """Plate thickness, i.e. the shank's engagement length in the hole."""
    friction_wall: float = Field(0.15, ge=0, le=2)
    """Coulomb friction coefficient between shank and hole wall."""
    friction_bearing: float = Field(0.15, ge=0, le=2)
    """Coulomb friction coefficient between head bearing face and plate (or washer)."""
    washer_thickness_mm: float = Field(0.0, ge=0)
    """Washer or gasket under the head (0: none); raises the bearing plane."""
    washer_stiffness_n_per_mm: float = Field(0.0, ge=0)
    """Axial stiffness of washer/gasket (0: rigid); a soft gasket is a few kN/mm."""

    @field_validator("bolt_size", mode="before")  # before: 12 gets the list too
    @classmethod
    def _known_size(cls, size: object) -> object:
        if not isinstance(size, str) or size not in ISO4017_HEAD_MM:
            raise ValueError(f"expected one of {', '.join(ISO4017_HEAD_MM)} (ISO 4017 table)")
        return size

    @model_validator(mode="after")
    def _possible_geometry(self) -> JointConfig:
        self.geometry()
        return self

    @property
    def resolved_hole_diameter_mm(self) -> float:
        """The hole diameter in use: the override, else the ISO 273 table value."""
        if self.hole_diameter_mm is not None:
            return self.hole_diameter_mm
        return ISO273_HOLE_MM[self.bolt_size][self.clearance_class]

    def geometry(self) -> JointGeometry:
        """The joint's ``JointGeometry``; ``ScenarioError`` naming the field if impossible."""
        try:
            return JointGeometry.iso(self.bolt_size, self.clearance_class, self.bolt_length_mm,
                                     self.plate_thickness_mm, self.hole_diameter_mm,
                                     self.washer_thickness_mm, self.head_type)
        except ValueError as exc:
            raise self._geometry_error(exc) from exc

    def _geometry_error(self, exc: ValueError) -> ScenarioError:
        # JointGeometry messages read "<dimension> = <value>: <reason>".
        text = str(exc)
        dimension, _, rest = text.partition(" = ")
        field = _GEOMETRY_FIELD.get(dimension)
        if field is None:
            return ScenarioError.for_field(("bolt_size",), self.bolt_size, text)
        value = (self.resolved_hole_diameter_mm if field == "hole_diameter_mm"
                 else getattr(self, field))
        reason = rest.partition(": ")[2] if dimension == field else text
        return ScenarioError.for_field((field,), value, reason)


class StationConfig(_Section):
    """The tightening station: socket compliance and the x-y servo stage of the shaft."""

    socket_stiffness_n_per_mm: float = Field(200.0, gt=0)
    """Lateral stiffness of the socket on the bolt head."""
    socket_axial_stiffness_n_per_mm: float = Field(50.0, gt=0)
    """Axial (z) stiffness of the socket on the bolt head."""
    socket_rot_stiffness_nmm_per_deg: float = Field(20.0, gt=0)
    """Rotational stiffness of the socket about x and y, outside its angular play."""
    socket_angular_play_deg: float = Field(0.02, ge=0)
    """Free angular play of the head in the socket before the rotational spring acts."""
    socket_slip_moment_nmm: float = Field(3.0, gt=0)
    """Tilt moment at which the socket's float slips and follows the bolt."""
    weight_moment: Literal["as_placed", "every_pose"] = "as_placed"
    """Where the socket carries the bolt's weight and its moment about the head: as placed
    at reset (every initial pose at rest; after a pivot the moment left over turns a heavy
    bolt back towards its initial tilt once it passes the float's slip moment: the M24x90
    held-out joint by up to 1.3 deg), or at every pose (the posture never feels the
    weight). The default keeps every published figure the twin's (docs/RESULTS.md)."""
    socket_disengage_mm: float = Field(0.5, gt=0)
    """Lateral socket deflection (shaft vs head) at which the socket slips off the head."""
    servo_v_max_mm_s: float = Field(20.0, gt=0)
    """Servo stage velocity limit per axis."""
    servo_a_max_mm_s2: float = Field(2000.0, gt=0)
    """Servo stage acceleration limit per axis."""
    servo_kp_per_s: float = Field(200.0, gt=0)
    """Proportional gain of the servo position loop (velocity command per position error)."""
    servo_substep_s: float = Field(5e-4, ge=MIN_SERVO_SUBSTEP_S)
    """Internal integration sub-step of the servo model (at least 1 us)."""


def _draw_uniform(rng: np.random.Generator, cfg: InitialPoseConfig) -> np.ndarray:
    return np.concatenate([rng.uniform(-cfg.tilt_max_deg, cfg.tilt_max_deg, size=2),
                           rng.uniform(-cfg.offset_max_mm, cfg.offset_max_mm, size=2)])


def _draw_normal(rng: np.random.Generator, cfg: InitialPoseConfig) -> np.ndarray:
    # Truncated at the bounds by redrawing (the caller redraws infeasible poses too).
    while True:
        pose = np.concatenate([rng.normal(0.0, cfg.tilt_std_deg, size=2),
                               rng.normal(0.0, cfg.offset_std_mm, size=2)])
        if (np.all(np.abs(pose[:2]) <= cfg.tilt_max_deg)
                and np.all(np.abs(pose[2:]) <= cfg.offset_max_mm)):
            return pose


# One drawer per distribution kind: (rng, config) -> (theta_xz, theta_yz, s_x, s_y).
_DRAWERS: dict[str, Callable[[np.random.Generator, InitialPoseConfig], np.ndarray]] = {
    "uniform": _draw_uniform,
    "normal": _draw_normal,
}
POSE_COLUMNS = POSE_FIELDS


class InitialPoseConfig(_Section):
    """Distribution of the bolt's pose error after loading, before correction."""

    distribution: Literal["uniform", "normal", "table"] = "uniform"
    """uniform: each angle and offset independent in [-max, max]; normal: zero-mean with
    the ``*_std`` deviations, truncated at the bounds; table: rows of ``table``."""
    tilt_max_deg: float = Field(3.0, ge=0)
    """Bound of each projection angle theta_xz, theta_yz (truncation bound for normal)."""
    offset_max_mm: float = Field(0.6, ge=0)
    """Bound of each head-centre offset S_x, S_y (truncation bound for normal)."""
    tilt_std_deg: float = Field(1.0, gt=0)
    """Standard deviation of each angle (normal only)."""
    offset_std_mm: float = Field(0.25, gt=0)
    """Standard deviation of each offset (normal only)."""
    bias_s_x_mm: float = 0.0
    """Systematic offset added to every S_x, e.g. a fixture that sits off the hole axis."""
    bias_s_y_mm: float = 0.0
    """Systematic offset added to every S_y."""
    bias_tilt_deg: float = 0.0
    """Systematic tilt added along the bias offset's direction (a fixture that leans)."""
    tilt_follows_offset: bool = False
    """Correlated error: the head leans the way it is offset (tilt signs follow offset signs),
    as when the bolt slides down the hole wall on loading."""
    table: str | None = None
    """CSV or Parquet file of measured poses (columns theta_xz_deg, theta_yz_deg, s_x_mm,
    s_y_mm), one row per episode; relative to the scenario file and inside its folder tree
    (see Pose tables). Needs distribution: table."""

    @model_validator(mode="after")
    def _table_iff_table(self) -> InitialPoseConfig:
        if (self.distribution == "table") != (self.table is not None):
            raise ValueError("distribution: table needs a table file, and a table file "
                             "needs distribution: table")
        return self

    def _finish(self, pose: np.ndarray) -> Pose:
        """Apply correlation and systematic bias to a drawn pose."""
        if self.tilt_follows_offset:
            pose[:2] = np.abs(pose[:2]) * np.where(pose[2:] < 0, -1.0, 1.0)
        bias = np.array([self.bias_s_x_mm, self.bias_s_y_mm])
        pose[2:] += bias
        norm = float(np.hypot(*bias))
        if norm > 0 and self.bias_tilt_deg:
            pose[:2] += self.bias_tilt_deg * bias / norm
        t_xz, t_yz, s_x, s_y = (float(v) for v in pose)
        return t_xz, t_yz, s_x, s_y

    def sample(self, rng: np.random.Generator, geometry: JointGeometry) -> Pose:
        """One initial pose ``(theta_xz_deg, theta_yz_deg, s_x_mm, s_y_mm)``.

        Draws until the shank clears the hole wall by ``FEASIBILITY_MARGIN_MM`` at both
        edges (rejection sampling, at most ``MAX_DRAWS`` draws), so the accepted poses
        follow the distribution restricted to the feasible set. (Table scenarios sample
        through ``Scenario.sample_initial_pose``.)
        """
        if self.distribution == "table":
            raise ScenarioError("initial_pose: a table scenario samples its rows through "
                                "Scenario.sample_initial_pose (load it with load_scenario)")
        draw = _DRAWERS[self.distribution]
        for _ in range(MAX_DRAWS):
            pose = self._finish(draw(rng, self))
            if geometry.pose_is_feasible(*pose, margin_mm=FEASIBILITY_MARGIN_MM):
                return pose
        bias = (f" and the fixture bias (bias_s_x_mm = {self.bias_s_x_mm}, bias_s_y_mm = "
                f"{self.bias_s_y_mm}, bias_tilt_deg = {self.bias_tilt_deg})"
                if self._has_bias else "")
        raise ScenarioError(
            f"initial_pose: no feasible pose in {MAX_DRAWS} draws with tilt_max_deg = "
            f"{self.tilt_max_deg} and offset_max_mm = {self.offset_max_mm}{bias}; expected "
            f"ranges that mostly fit the {geometry.radial_clearance_mm:.3g} mm radial clearance")

    @property
    def _has_bias(self) -> bool:
        return bool(self.bias_s_x_mm or self.bias_s_y_mm or self.bias_tilt_deg)


def load_pose_table(path: Path, geometry: JointGeometry, field: str = "initial_pose.table"
                    ) -> np.ndarray:
    """Read and check a pose table; ``ScenarioError`` names file, row and column."""
    import io

    import pandas as pd

    # a regular file of at most MAX_TABLE_BYTES, read once (never a device or a huge file)
    data = read_user_file(path, "pose table", MAX_TABLE_BYTES, ScenarioError)
    try:
        frame = _read_table(io.BytesIO(data), path.suffix == ".parquet", path)
    except ScenarioError:
        raise
    except Exception as exc:  # pandas/pyarrow raise many kinds for a broken file
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise ScenarioError(f"{path}: cannot read the pose table ({reason}); "
                            "expected CSV or Parquet with columns " + ", ".join(POSE_COLUMNS)
                            ) from None
    if len(frame) > MAX_TABLE_ROWS:
        raise ScenarioError(f"{path}: pose table has more than {MAX_TABLE_ROWS} rows; expected "
                            f"at most {MAX_TABLE_ROWS}")
    missing = [c for c in POSE_COLUMNS if c not in frame.columns]
    if missing:
        found = ", ".join(_show(str(c), 30) for c in frame.columns[:8])
        more = f" and {len(frame.columns) - 8} more" if len(frame.columns) > 8 else ""
        raise ScenarioError(f"{path}: pose table lacks column(s) {', '.join(missing)}; "
                            f"expected {', '.join(POSE_COLUMNS)} (found {found}{more})")
    if frame.empty:
        raise ScenarioError(f"{path}: pose table has no rows; expected one row per episode")
    values = frame[list(POSE_COLUMNS)].apply(pd.to_numeric, errors="coerce")
    bad = values.isna() | ~np.isfinite(values.to_numpy(dtype=float))
    if bad.to_numpy().any():
        row, col = np.argwhere(bad.to_numpy())[0]
        raise ScenarioError(f"{path}: row {row + 1}, column {POSE_COLUMNS[col]} = "
                            f"{_show(frame.iloc[row][POSE_COLUMNS[col]], 40)}: expected a number")
    poses = values.to_numpy(dtype=float)
    for i, pose in enumerate(poses):
        if not geometry.pose_is_feasible(*pose, bearing_gap_mm=PLACED_BEARING_GAP_MM):
            raise ScenarioError(
                f"{path}: row {i + 1} = {tuple(map(float, pose))}: the shank would cut the "
                f"hole wall ({geometry.limits_text}): a pose the clearance cannot allow")
    return poses


def _read_table(source: Any, parquet: bool, path: Path) -> Any:
    """The table as a DataFrame, at most ``MAX_TABLE_ROWS + 1`` rows (a Parquet file's row
    count is read from its metadata first: a small file may decompress to a huge table)."""
    import pandas as pd

    if not parquet:
        return pd.read_csv(source, keep_default_na=False,  # keep "n/a" for the message
                           nrows=MAX_TABLE_ROWS + 1)
    import pyarrow.parquet as pq

    rows = pq.ParquetFile(source).metadata.num_rows
    if rows > MAX_TABLE_ROWS:
        raise ScenarioError(f"{path}: pose table has {rows} rows; expected at most "
                            f"{MAX_TABLE_ROWS}")
    source.seek(0)
    return pd.read_parquet(source)


def table_path(folder: Path, table: str, field: str = "initial_pose.table") -> Path:
    """``folder / table``, which must lie inside ``folder``'s tree (symbolic links and
    ``..`` resolved) unless ``BOLTTWIN_ALLOW_OUTSIDE_TABLES=1``; else ``ScenarioError``."""
    path = folder / table
    root, resolved = folder.resolve(), path.resolve()
    allowed = os.environ.get(ALLOW_OUTSIDE_TABLES_ENV, "").strip().lower() in {"1", "true",
                                                                            "yes"}
    if not allowed and not resolved.is_relative_to(root):
        raise ScenarioError(
            f"{resolved} is outside the scenario's folder {root}; expected a table in that "
            f"folder or below it (to allow it, pass --allow-outside-tables or set "
            f"{ALLOW_OUTSIDE_TABLES_ENV}=1)",
            field=tuple(field.split(".")), value=table, expected="a table inside " + str(root))
    return path


class SensingConfig(_Section):
    """Vision measurement of the bolt pose (the simulation itself is exact)."""

    vision_noise_mm: float = Field(0.1, ge=0)
    """Standard deviation of the measured head-centre offsets S_x, S_y."""
    vision_noise_deg: float = Field(0.05, ge=0)
    """Standard deviation of the measured projection angles theta_xz, theta_yz."""
    vision_bias_mm: float = 0.0
    """Calibration bias added to both measured offsets."""
    vision_bias_deg: float = 0.0
    """Calibration bias added to both measured angles."""
    dropout_probability: float = Field(0.0, ge=0, lt=1)
    """Chance that a measurement is lost; the agent then sees the previous one again."""
    frames_averaged: int = Field(1, ge=1, le=MAX_FRAMES_AVERAGED)
    """Vision frames averaged into each measurement, 1 to 1000 (at the start and after every
    move, the bolt at rest): the noise falls by sqrt(frames_averaged), the bias does not;
    each extra frame costs the station camera time (not simulated)."""

    @property
    def frame_noise_mm(self) -> float:
        """Standard deviation of the measured offsets the station uses (averaged frames)."""
        return self.vision_noise_mm / math.sqrt(self.frames_averaged)

    @property
    def frame_noise_deg(self) -> float:
        """Standard deviation of the measured angles the station uses (averaged frames)."""
        return self.vision_noise_deg / math.sqrt(self.frames_averaged)


class EpisodeConfig(_Section):
    """Episode rules of the correction task."""

    max_steps: int = Field(40, ge=1, le=MAX_EPISODE_STEPS)
    """Environment steps before the episode is truncated (at most 10000)."""
    tilt_tol_deg: float = Field(0.25, gt=0)
    """Success when both |theta_xz| and |theta_yz| are within this; less than the joint's
    max tilt."""
    offset_tol_mm: float = Field(0.15, gt=0)
    """Success when the radial offset hypot(S_x, S_y) is within this (with the tilt
    tolerance); less than the radial clearance (a tolerance as wide as the hole would pass
    every pose)."""
    max_shaft_move_mm: float = Field(0.6, gt=0)
    """Largest shaft displacement commanded per environment step and axis."""
    max_tilt_step_deg: float = Field(2.0, gt=0)
    """Largest tilt change a rotation action (M_x, M_y) asks for per step."""
    shaft_travel_max_mm: float = Field(3.0, gt=0)
    """The stage's travel: setpoints are scaled back onto this distance from the engagement
    position."""
    plan_within_travel: bool = False
    """Where a tree rotation's contact-aware move would leave the travel circle, take the
    first move of a path the joint model finds within it instead (``twin.travel``; needs
    ``rotation_model: contact``; flat and shaft actions are not planned)."""
    jam_force_n: float = Field(60.0, gt=0)
    """Hole-wall contact force above which the bolt counts as jammed (failure)."""
    step_time_s: float = Field(0.05, gt=0)
    """Simulated time per environment step."""
    reward: RewardName = "adaptive"
    """Reward mechanism by name (see ``twin.rewards.REWARDS``)."""
    reward_normalisation: NormalisationName = "clearance"
    """Posture-loss scales: paper (90 deg, hole radius) or clearance (max tilt, clearance)."""
    move_cost: float = Field(0.0, ge=0, le=1)
    """Subtracted from the reward for every move: the station's cycle time. The shaped
    rewards are flat near the goal (the adaptive one is about -0.01 a step there), so
    without it a learner gains almost nothing by finishing a move earlier."""
    rotation_model: Literal["contact", "lever"] = "contact"
    """What the rotation and translation actions mean: contact (approach the wall, pivot
    about the hole edge; translate without touching) or lever (rotation = the lever move
    L tan(dtheta) of its axis, translation = the raw move). See ``twin.actions``."""
    acceptance: Literal["true_state", "measured"] = "true_state"
    """When the episode ends as corrected: true_state (the true pose is within tolerance:
    an oracle, for training and comparison) or measured (the station's estimate says so
    with ``acceptance_z`` standard deviations to spare; success is then scored on the true
    pose at acceptance and an acceptance outside tolerance fails as false_accept)."""
    acceptance_z: float = Field(2.0, ge=0, le=10)
    """Standard deviations of the estimate kept inside the tolerances for measured
    acceptance (2: a false accept is rare)."""


class PlantConfig(_Section):
    """The co-simulated plant: FMUs and the master's communication step."""

    communication_step_s: float = Field(0.01, gt=0)
    """Fixed communication step of the co-simulation master."""
    servo_fmu: str = Field("default", min_length=1)
    """Servo-stage FMU: "default" (the shipped ServoXY), a ``.fmu`` with the role's own
    variable names, or a mapping file (``.yaml``, see ``twin/mapping.py``); relative
    paths are relative to the scenario file."""
    bolt_fmu: str = Field("default", min_length=1)
    """Bolt/joint FMU: "default" (the shipped BoltExudyn), a ``.fmu`` or a mapping file."""


#: Above this max tilt (deg) a scenario's plate is too thin to guide the shank: a warning.
MAX_PLAUSIBLE_TILT_DEG = 15.0


def _default_note(section: BaseModel, field: str) -> str:
    """For a value the file did not write: it is the default, sized for the default M12
    joint (a file for another joint that leaves it out fails on a number it never wrote)."""
    return ("" if field in section.model_fields_set else
            f" (the file does not set {field}: this is its default, for the default joint; "
            "set it for this joint)")


class Scenario(_Section):
    """A complete scenario; every section defaults to the default scenario's values."""

    _source_dir: Path | None = PrivateAttr(default=None)
    _source_file: str | None = PrivateAttr(default=None)
    _pose_table: np.ndarray | None = PrivateAttr(default=None)

    name: str = Field(min_length=1)
    """Short identifier, used in reports."""
    description: str = ""
    """Free text for people."""
    joint: JointConfig = Field(default_factory=JointConfig)
    """The bolted joint."""
    station: StationConfig = Field(default_factory=StationConfig)
    """Socket and servo stage."""
    initial_pose: InitialPoseConfig = Field(default_factory=InitialPoseConfig)
    """Initial pose error distribution."""
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    """Vision noise."""
    episode: EpisodeConfig = Field(default_factory=EpisodeConfig)
    """Episode rules and reward."""
    plant: PlantConfig = Field(default_factory=PlantConfig)
    """FMUs and communication step."""

    @field_validator("name")
    @classmethod
    def _plain_name(cls, name: str) -> str:
        # the name becomes part of file names (runs/<name>-<algo>-s<seed>, reports)
        if len(name) > 100 or name in {".", ".."} or re.search(r"[/\\\x00-\x1f\x7f]", name):
            raise ValueError("expected a plain name of at most 100 characters, without path "
                             "separators or control characters")
        return name

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        geo = self.joint.geometry()
        if not geo.pose_is_feasible(0.0, 0.0, 0.0, 0.0, margin_mm=FEASIBILITY_MARGIN_MM):
            raise ScenarioError.for_field(
                ("joint", "hole_diameter_mm"), geo.hole_diameter_mm,
                f"expected a radial clearance above the {FEASIBILITY_MARGIN_MM} mm sampling "
                f"margin (it is {geo.radial_clearance_mm:.4g} mm)")
        if self.initial_pose.tilt_max_deg > geo.max_tilt_deg:
            raise ScenarioError.for_field(
                ("initial_pose", "tilt_max_deg"), self.initial_pose.tilt_max_deg,
                f"tilt the clearance cannot allow; expected at most {geo.max_tilt_deg:.3f} deg, "
                f"the max tilt of the {geo.bolt_diameter_mm:g} mm shank in the "
                f"{geo.hole_diameter_mm:g} mm hole through the {geo.plate_thickness_mm:g} mm "
                "plate"
                + _default_note(self.initial_pose, "tilt_max_deg"))
        self._possible_offsets(geo)
        # A tolerance the hole cannot tell apart from "anywhere" is a slip of unit or field
        # (150 meant as um): every pose would pass it.
        for field, tol, limit, what in (
                ("offset_tol_mm", self.episode.offset_tol_mm, geo.radial_clearance_mm,
                 f"the radial clearance ({geo.radial_clearance_mm:.6g} mm)"),
                ("tilt_tol_deg", self.episode.tilt_tol_deg, geo.max_tilt_deg,
                 f"the max tilt the clearance allows ({geo.max_tilt_deg:.6g} deg)")):
            if not tol < limit:
                raise ScenarioError.for_field(("episode", field), tol,
                                              f"expected less than {what}"
                                              + _default_note(self.episode, field))
        if self.episode.plan_within_travel and self.episode.rotation_model != "contact":
            raise ScenarioError.for_field(
                ("episode", "plan_within_travel"), True,
                f"expected rotation_model: contact to plan with (the "
                f"{self.episode.rotation_model} model has no joint model); set it false")
        step, comm = self.episode.step_time_s, self.plant.communication_step_s
        substep = self.station.servo_substep_s
        if comm / substep > MAX_SERVO_SUBSTEPS * (1.0 + STEP_MULTIPLE_RTOL):  # 0.1 / 1e-6 is
            raise ScenarioError.for_field(                                  # 1e5 + 1e-11
                ("station", "servo_substep_s"), substep,
                f"expected at most {MAX_SERVO_SUBSTEPS} servo sub-steps per "
                f"plant.communication_step_s = {comm!r} s (it gives {comm / substep:.10g})")
        ratio = step / comm
        if round(ratio) < 1 or abs(ratio - round(ratio)) > STEP_MULTIPLE_RTOL * ratio:
            raise ScenarioError.for_field(
                ("episode", "step_time_s"), step,
                f"expected an integer multiple of plant.communication_step_s = {comm!r} s "
                f"(ratio is {ratio:.6g})")
        return self

    def _possible_offsets(self, geo: JointGeometry) -> None:
        """The offset range, the fixture bias and a trial draw must fit the clearance."""
        p = self.initial_pose
        if p.offset_max_mm > geo.radial_clearance_mm + 1e-9:  # 1e-9: 13.2 - 12 < 1.2
            raise ScenarioError.for_field(
                ("initial_pose", "offset_max_mm"), p.offset_max_mm,
                f"offset the clearance cannot allow; expected at most "
                f"{geo.radial_clearance_mm:.4g} mm, the radial clearance of the "
                f"{geo.bolt_diameter_mm:g} mm shank in the {geo.hole_diameter_mm:g} mm hole"
                + _default_note(p, "offset_max_mm"))
        if p.distribution == "table":
            return
        biases = {"bias_s_x_mm": p.bias_s_x_mm, "bias_s_y_mm": p.bias_s_y_mm,
                  "bias_tilt_deg": p.bias_tilt_deg}
        blamed = (max(("bias_s_x_mm", "bias_s_y_mm"), key=lambda k: abs(biases[k]))
                  if p.bias_s_x_mm or p.bias_s_y_mm else "bias_tilt_deg")
        nominal = p._finish(np.zeros(4))
        if p._has_bias and not geo.pose_is_feasible(*nominal, margin_mm=FEASIBILITY_MARGIN_MM):
            raise ScenarioError.for_field(
                ("initial_pose", blamed), biases[blamed],
                f"fixture bias the clearance cannot allow: the biased nominal pose (theta_xz, "
                f"theta_yz, S_x, S_y) = ({', '.join(f'{v:.4g}' for v in nominal)}) cuts the "
                f"hole wall; expected a bias within the {geo.radial_clearance_mm:.4g} mm radial "
                f"clearance (max tilt {geo.max_tilt_deg:.3f} deg)")
        try:  # a draw now, so a scenario that cannot be sampled fails at load, not mid-run
            p.sample(np.random.default_rng(0), geo)
        except ScenarioError as exc:
            field = blamed if p._has_bias else "offset_max_mm"
            raise ScenarioError.for_field(("initial_pose", field), getattr(p, field),
                                          str(exc)) from None

    @property
    def source_dir(self) -> Path:
        """Folder of the scenario file (the working directory for in-memory scenarios)."""
        return self._source_dir or Path.cwd()

    @property
    def source_name(self) -> str:
        """The scenario file as it was given, for error messages ("<scenario>" in memory)."""
        return self._source_file or "<scenario>"

    def geometry(self) -> JointGeometry:
        """The joint geometry (``joint.geometry()``)."""
        return self.joint.geometry()

    @property
    def communication_steps_per_env_step(self) -> int:
        """How many master communication steps one environment step spans."""
        return round(self.episode.step_time_s / self.plant.communication_step_s)

    def pose_table(self) -> np.ndarray | None:
        """The measured poses (rows x 4) of a table scenario, read once; else None."""
        if self.initial_pose.table is None:
            return None
        if self._pose_table is None:
            self._pose_table = load_pose_table(  # confined to the scenario's folder tree
                table_path(self.source_dir, self.initial_pose.table), self.geometry())
        return self._pose_table

    def sample_initial_pose(self, rng: np.random.Generator) -> Pose:
        """A random initial pose: a drawn one, or a random row of the pose table."""
        table = self.pose_table()
        if table is None:
            return self.initial_pose.sample(rng, self.geometry())
        t_xz, t_yz, s_x, s_y = (float(v) for v in table[int(rng.integers(len(table)))])
        return t_xz, t_yz, s_x, s_y

    def summary(self) -> str:
        """A few lines for people: joint, hole, clearance, tilt limit, error ranges."""
        j, geo, p, e = self.joint, self.geometry(), self.initial_pose, self.episode
        hole_source = ("explicit" if j.hole_diameter_mm is not None
                       else f"ISO 273 {j.clearance_class}")
        head = "socket head cap screw (ISO 4762)" if j.head_type == "socket_cap" \
            else "hex bolt (ISO 4017)"
        washer = (f", washer/gasket {j.washer_thickness_mm:g} mm" if j.washer_thickness_mm
                  else "")
        if p.distribution == "table":
            table = self.pose_table() if self._source_dir is not None else None
            rows = f"{len(table)} rows" if table is not None else "rows"
            error = f"  initial error: {rows} of {p.table}"
        else:
            extra = []
            if p.distribution == "normal":
                extra.append(f"std {p.tilt_std_deg:g} deg / {p.offset_std_mm:g} mm")
            if p.bias_s_x_mm or p.bias_s_y_mm:
                extra.append(f"fixture bias ({p.bias_s_x_mm:g}, {p.bias_s_y_mm:g}) mm, "
                             f"{p.bias_tilt_deg:g} deg")
            if p.tilt_follows_offset:
                extra.append("tilt follows offset")
            error = (f"  initial error ({p.distribution}{'; ' if extra else ''}"
                     f"{'; '.join(extra)}): theta_xz, theta_yz in +/-{p.tilt_max_deg:g} deg, "
                     f"S_x, S_y in +/-{p.offset_max_mm:g} mm (feasible poses only)")
        sn = self.sensing
        lines = [
            f"Scenario {self.name}" + (f": {self.description}" if self.description else ""),
            f"  joint: {j.bolt_size} x {j.bolt_length_mm:g} mm {head}, "
            f"plate {j.plate_thickness_mm:g} mm{washer}",
            f"  hole: {geo.hole_diameter_mm:g} mm ({hole_source}), radial clearance "
            f"{geo.radial_clearance_mm:.3g} mm, max tilt {geo.max_tilt_deg:.2f} deg",
            error,
            f"  success: tilt <= {e.tilt_tol_deg:g} deg, offset <= {e.offset_tol_mm:g} mm, "
            f"within {e.max_steps} steps of {e.step_time_s:g} s",
            f"  reward: {e.reward} ({e.reward_normalisation} normalisation); vision noise "
            f"{sn.vision_noise_mm:g} mm, {sn.vision_noise_deg:g} deg"
            + (f" per frame, {sn.frames_averaged} frames averaged per measurement "
               f"({sn.frame_noise_mm:.3g} mm, {sn.frame_noise_deg:.3g} deg)"
               if sn.frames_averaged > 1 else "")
            + (f", {sn.dropout_probability * 100:g} % of frames lost" if sn.dropout_probability
               else ""),
            f"  stage: moves up to {e.max_shaft_move_mm:g} mm per step and axis, travel "
            f"{e.shaft_travel_max_mm:g} mm round the engagement position"
            + ("; tree rotations planned within the travel" if e.plan_within_travel else "")
            + ("; the socket carries the weight's moment at every pose"
               if self.station.weight_moment == "every_pose" else ""),
            f"  plant: servo {self.plant.servo_fmu}, bolt {self.plant.bolt_fmu}",
        ]
        reach = self._farthest_initial_offset_mm()
        if reach is not None and reach > e.shaft_travel_max_mm:
            lines.append(f"  warning: initial offsets reach {reach:.3g} mm from the hole axis, "
                         f"beyond the stage's {e.shaft_travel_max_mm:g} mm of travel: an "
                         "episode that starts that far off cannot be centred")
        lines += [f"  warning: {w}" for w in self.implausible()]
        return "\n".join(lines)

    def implausible(self) -> list[str]:
        """Values that load but hardly describe a station (a unit slip, a field that does
        nothing): warnings for ``summary``. None of the shipped scenarios has one."""
        geo, e, sn, p = self.geometry(), self.episode, self.sensing, self.initial_pose
        clearance, step = geo.radial_clearance_mm, e.max_shaft_move_mm
        found = []
        if sn.vision_noise_mm >= clearance or sn.vision_noise_deg >= geo.max_tilt_deg:
            found.append(f"the vision noise ({sn.vision_noise_mm:g} mm, {sn.vision_noise_deg:g} "
                         f"deg) is as large as the joint's play ({clearance:.3g} mm, "
                         f"{geo.max_tilt_deg:.3g} deg): the station could not tell where the "
                         "bolt is (um or mdeg written as mm or deg?)")
        if abs(sn.vision_bias_mm) >= clearance or abs(sn.vision_bias_deg) >= geo.max_tilt_deg:
            found.append(f"the vision bias ({sn.vision_bias_mm:g} mm, {sn.vision_bias_deg:g} "
                         f"deg) is as large as the joint's play ({clearance:.3g} mm, "
                         f"{geo.max_tilt_deg:.3g} deg): the station would centre the bolt "
                         "against the wall (um or mdeg written as mm or deg?)")
        if geo.max_tilt_deg > MAX_PLAUSIBLE_TILT_DEG:
            found.append(f"the max tilt is {geo.max_tilt_deg:.3g} deg: a "
                         f"{geo.plate_thickness_mm:g} mm plate hardly guides the shank (m "
                         "written as mm?)")
        if step > 2 * clearance:
            found.append(f"one move may take the shaft {step:g} mm, more than the hole's "
                         f"diametral clearance ({2 * clearance:.3g} mm): a single move crosses "
                         "the hole")
        reach = self.station.servo_v_max_mm_s * e.step_time_s
        if reach < step / 2:
            found.append(f"the stage covers at most {reach:.3g} mm in a step "
                         f"(station.servo_v_max_mm_s x episode.step_time_s), less than half "
                         f"the {step:g} mm a move may ask: moves end far short of their target")
        if p.distribution != "normal":  # a std other than the default: meant to apply
            unused = sorted(name for name in ("tilt_std_deg", "offset_std_mm")
                            if getattr(p, name) != type(p).model_fields[name].default)
            if unused:
                found.append(f"initial_pose.{' and '.join(unused)}: the normal distribution's "
                             f"only, ignored under {p.distribution}")
        reach_mm = self._farthest_initial_offset_mm()
        if (p.distribution != "table" and reach_mm is not None
                and p.tilt_max_deg + abs(p.bias_tilt_deg) <= e.tilt_tol_deg
                and reach_mm <= e.offset_tol_mm):
            found.append("every initial pose is already within tolerance: an episode has "
                         "nothing to correct")
        return found

    def _farthest_initial_offset_mm(self) -> float | None:
        """Largest radial head offset an initial pose can have (mm; the table's largest, or
        the distribution's bound with the fixture bias); None if the table is not read."""
        p = self.initial_pose
        if p.distribution == "table":
            table = self.pose_table() if self._source_dir is not None else None
            return None if table is None else float(np.hypot(table[:, 2], table[:, 3]).max())
        return math.hypot(p.offset_max_mm + abs(p.bias_s_x_mm),
                          p.offset_max_mm + abs(p.bias_s_y_mm))


def _fields_at(loc: tuple[str, ...]) -> list[str]:
    """Field names of the model found by following ``loc`` from ``Scenario``."""
    model: type[BaseModel] = Scenario
    for part in loc:
        info = model.model_fields.get(part)
        if info is None or not (isinstance(info.annotation, type)
                                and issubclass(info.annotation, BaseModel)):
            return []
        model = info.annotation
    return list(model.model_fields)


def _describe(err: Any) -> str:
    """One pydantic error as ``"path = value: expectation"``."""
    loc = tuple(str(part) for part in err["loc"])
    value, kind = err.get("input"), err["type"]
    expected = str(err["msg"]).removeprefix("Value error, ").removeprefix("Input should be ")
    if expected != err["msg"] and kind != "value_error":
        expected = "expected " + expected
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, ScenarioError) and cause.field is not None:
        loc, value, expected = loc + cause.field, cause.value, cause.expected
    elif kind == "extra_forbidden":
        expected = unknown_field(loc[-1], _fields_at(loc[:-1]))
    elif kind == "model_type":
        expected = f"expected a mapping with the fields: {', '.join(_fields_at(loc))}"
    path = ".".join(loc) or "(top level)"
    if kind == "missing":
        return f"{path}: required field is missing"
    return f"{path} = {_show(value)}: {expected}"


def _validation_message(source: str, exc: ValidationError) -> str:
    lines = [_describe(err) for err in exc.errors()]
    if len(lines) == 1:
        return f"{source}: {lines[0]}"
    return f"{source}: {len(lines)} problems:\n" + "\n".join(f"  - {line}" for line in lines)


def parse_scenario(data: object, source: str = "<scenario>") -> Scenario:
    """Validate already-parsed YAML data; ``ScenarioError`` mentions ``source``."""
    if not isinstance(data, dict):
        what = "empty" if data is None else f"a {type(data).__name__} ({_show(data)})"
        raise ScenarioError(f"{source}: top level is {what}; expected a mapping with the "
                            f"fields: {', '.join(Scenario.model_fields)}")
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_validation_message(source, exc)) from None
    scenario._source_file = source if source != "<scenario>" else None
    return scenario


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario YAML file; any problem is one ``ScenarioError``."""
    path = Path(path)
    # YAML 1.2 floats (1e-2, 1.0e6, 2.e5); a regular file of at most MAX_YAML_BYTES
    data = load_yaml(path, "scenario file", ScenarioError,
                     "; expected a YAML mapping of scenario fields")
    scenario = parse_scenario(data, source=str(path))
    scenario._source_dir = path.resolve().parent  # relative FMU/table paths start here
    try:
        scenario.pose_table()  # a bad table is an error now, not mid-run
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: initial_pose.table = {_show(scenario.initial_pose.table)}"
                            f": {exc}", field=("initial_pose", "table"),
                            value=scenario.initial_pose.table, expected=str(exc)) from None
    return scenario


def default_scenario_path() -> Path:
    """The shipped default scenario, ``scenarios/default.yaml`` at the repository root."""
    return Path(__file__).resolve().parent.parent / "scenarios" / "default.yaml"


def load_default_scenario() -> Scenario:
    """``load_scenario(default_scenario_path())``."""
    return load_scenario(default_scenario_path())


__all__ = [
    "ALLOW_OUTSIDE_TABLES_ENV",
    "FEASIBILITY_MARGIN_MM",
    "MAX_DRAWS",
    "MAX_EPISODE_STEPS",
    "MAX_TABLE_BYTES",
    "MAX_TABLE_ROWS",
    "EpisodeConfig",
    "InitialPoseConfig",
    "JointConfig",
    "PlantConfig",
    "Pose",
    "Scenario",
    "ScenarioError",
    "SensingConfig",
    "StationConfig",
    "default_scenario_path",
    "load_default_scenario",
    "load_scenario",
    "parse_scenario",
]


def schema_markdown() -> str:
    """Field-by-field reference of the scenario schema (``scenarios/README.md`` embeds it)."""
    lines = []
    for section, info in Scenario.model_fields.items():
        model = info.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):
            lines += [f"### `{section}`", "", (model.__doc__ or "").strip(), "",
                      "| field | default | meaning |", "| --- | --- | --- |"]
            for name, field in model.model_fields.items():
                default = field.get_default(call_default_factory=True)
                text = (field.description or "").replace("\n", " ").replace("|", "\\|")
                lines.append(f"| `{name}` | `{default!r}` | {text} |")
            lines.append("")
        else:
            lines.append(f"- `{section}`: {info.description or ''}")
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    print(schema_markdown(), end="")
