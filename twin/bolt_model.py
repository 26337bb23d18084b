"""The Exudyn multibody model of a bolt in a clearance hole, held by the tightening socket.

One source of truth: used in-process (tests, the in-process environment) and wrapped as
the ``BoltExudyn`` FMU (``fmus/bolt_exudyn``).

Physics (SI units inside Exudyn, mm/deg/N at this module's interface):

* **Bolt**: one rigid body (shank cylinder + hex head prism, steel), body frame at the
  centre of the head's bearing face, body z axis along the bolt axis towards the head.
* **Hole wall**: the shank is straight, so its largest radial excursion inside the hole
  is at the hole's top or bottom edge; contact is checked where the axis crosses each
  edge's height (the shank's section there idealised as a circle of the shank radius:
  error ``r (1/cos(theta) - 1)``, 8 um at 3 deg for M12).
* **Bearing surface**: ``n_bearing_points`` points on the head's bearing-face rim
  against the plate's top face.
* **Contact law** (:class:`ContactModel`): C1-smooth penalty with damping and
  regularised Coulomb friction, applied as one generalized force on the bolt's node
  (``ObjectGenericODE2`` with force and Jacobian user functions). Exudyn's own contact
  objects were tried first; their discontinuous stick/slip iteration failed to converge
  at every grazing contact and friction reversal. The Python class is the readable
  reference; the model runs the same law compiled (``twin/contact/bolt_contact.cpp``,
  C++ through ctypes, built by ``make``, shipped in the FMU's resources), whose exact
  Jacobian comes from forward-mode differentiation of that code.
* **Socket**: an ``ObjectConnectorRigidBodySpringDamper`` between the shaft (ground
  marker whose offset follows the servo position, linearly interpolated inside each
  communication step) and the head centre: lateral, axial and rotational stiffness.
  The rotational part is a *floating socket*: an angular play (dead band) around the
  float's orientation, a stiff spring beyond it, and a slip moment beyond which the float
  itself turns (Coulomb friction in the float), so a correction stays corrected. Without
  rotational stiffness an upright bolt pushed at the head would tilt instead of
  translating.
* **Gravity** acts on the bolt; the socket holds the bolt's weight as placed (a constant
  counter-force and counter-moment), so the placed pose is an exact equilibrium.

Time integration: Exudyn's implicit solver as damped Newmark (the bolt's millisecond
modes are of no interest, the servo moves over tens of ms) with full Newton (the contact
force's exact Jacobian supplied by the compiled law), initialised once per episode and
advanced incrementally by moving the solver's end time.
"""

from __future__ import annotations

import ctypes
import functools
import math
import weakref
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple

import exudyn as exu
import exudyn.itemInterface as eii
import numpy as np
from exudyn.rigidBodyUtilities import InertiaCylinder, RotationMatrix2RotXYZ

from twin.geometry import PLACED_BEARING_GAP_MM, STEEL_DENSITY_KG_M3, JointGeometry, Pose

MM = 1e-3
GRAVITY_M_S2 = 9.81
Vec3 = tuple[float, float, float] | list[float] | np.ndarray
Mat3 = Any  # 3x3 nested sequence or array, indexed rot[i][j]


class BoltModelError(RuntimeError):
    """The Exudyn solver could not integrate a step (e.g. Newton failed)."""


#: The bolt's posture (``twin.geometry.Pose``; the name this module has always used).
BoltPose = Pose


@dataclass(frozen=True)
class BoltModelParams:
    """Physical and numerical parameters of the bolt model (units in the names)."""

    geometry: JointGeometry
    """Bolt, hole and plate dimensions."""
    friction_wall: float = 0.15
    """Coulomb friction coefficient shank / hole edge."""
    friction_bearing: float = 0.15
    """Coulomb friction coefficient head bearing face / plate."""
    socket_stiffness_n_per_mm: float = 200.0
    """Lateral (x, y) stiffness of socket and spindle at the head centre."""
    socket_axial_stiffness_n_per_mm: float = 50.0
    """Axial (z) stiffness of the spring-loaded spindle."""
    socket_rot_stiffness_nmm_per_deg: float = 20.0
    """Tilt stiffness of the floating socket beyond its angular play."""
    socket_angular_play_deg: float = 0.02
    """Angular play of the head inside the socket (dead band of the tilt spring)."""
    socket_slip_moment_nmm: float = 3.0
    """Tilt moment at which the socket's float slips (then the float follows the bolt)."""
    socket_damping_ratio: float = 0.7
    """Damping ratio of the socket's lateral and tilt modes (spindle damping)."""
    wall_stiffness_n_per_mm: float = 20000.0
    """Penalty stiffness of the hole-edge contacts (steel edge, local flattening)."""
    bearing_stiffness_n_per_mm: float = 10000.0
    """Penalty stiffness of each bearing-face contact point."""
    washer_stiffness_n_per_mm: float = 0.0
    """Axial stiffness of the washer/gasket under the head, in series with the bearing
    contact (0: rigid or none)."""
    bearing_gap_mm: float = PLACED_BEARING_GAP_MM
    """Height of the head's lowest rim point above the plate as placed (the socket holds
    the bolt just clear: a contact starting exactly at zero gap chatters)."""
    n_bearing_points: int = 8
    """Number of contact points on the head's bearing-face rim."""
    friction_velocity_mm_s: float = 1.0
    """Regularisation velocity of the friction law: below it friction grows with the
    sliding speed. Smaller is stiffer and closer to stiction, and costs Newton iterations
    (0.05 mm/s ran 5x slower on random actions than 1 mm/s; the servo moves at 20 mm/s)."""
    weight_moment_every_pose: float = 0.0
    """0: the socket carries the bolt's weight and the weight's moment about the head
    centre as placed at reset (every initial pose is at rest, but after a pivot the
    moment left over turns the bolt back towards its initial tilt wherever it passes the
    float's slip moment: a heavy bolt, e.g. M24x90, turns back by up to 1.3 deg on
    leaving the wall). 1: it carries both at every pose (the posture never feels the
    weight). A Real 0/1, as an FMU parameter."""
    time_step_s: float = 1e-2
    """Fixed step of the implicit integrator."""
    newmark_gamma: float = 0.8
    """Newmark gamma (> 0.5 damps the bolt's millisecond modes; beta = (gamma+1/2)^2/4).
    Newmark keeps no algorithmic state, so a restored FMU state continues bit-exactly."""
    contact_law: Literal["compiled", "python"] = "compiled"
    """``compiled``: the contact law and its exact Jacobian from ``twin/contact`` (C++,
    built by ``make``); ``python``: the reference :class:`ContactModel` with a
    finite-difference Jacobian (same physics, 3-8x slower)."""


def _penalty(delta: float, width: float) -> float:
    """C1-smooth penalty depth: quadratic over the first ``width`` of overlap, then linear."""
    return delta * delta / (2.0 * width) if delta < width else delta - 0.5 * width


@dataclass(frozen=True)
class Wrench:
    """Resultant contact force (N) and moment about the bolt frame origin (Nm), with the
    normal force at each hole edge and each bearing rim point (N)."""

    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    wall_normal_n: tuple[float, ...]
    bearing_normal_n: tuple[float, ...]


@dataclass(frozen=True)
class ContactModel:
    """Smooth penalty contact with regularised Coulomb friction (SI units).

    Hole wall: the shank axis crosses each hole edge (``edge_z_m``) at a point whose
    radial distance beyond ``clearance_m`` is the penetration. Bearing face: rim points
    (body coordinates) below the plate's top face ``plate_z_m``. Normal force
    ``k * pen(delta) + c * ramp(delta) * d(delta)/dt`` (``pen``, ``ramp`` smooth over
    ``width_m``), friction ``-mu F_n v / sqrt(v^2 + v_reg^2)`` against the sliding
    velocity of the contact point. Plain-float code: called several times per time step
    with 10 contact points, where NumPy's per-call overhead would dominate.
    """

    clearance_m: float
    r_shank_m: float
    edge_z_m: tuple[float, ...]
    rim_local: tuple[tuple[float, float], ...]
    plate_z_m: float
    k_wall: float
    c_wall: float
    k_bearing: float
    c_bearing: float
    mu_wall: float
    mu_bearing: float
    v_reg: float
    width_m: float = 2e-6

    @classmethod
    def from_params(cls, p: BoltModelParams) -> ContactModel:
        g = p.geometry
        mass = g.mass_kg()
        n = p.n_bearing_points
        rim = 0.5 * g.bearing_diameter_mm * MM
        rim_local = tuple((rim * math.cos(2 * math.pi * i / n), rim * math.sin(2 * math.pi * i / n))
                          for i in range(n))
        k_w = p.wall_stiffness_n_per_mm * 1e3
        k_b = p.bearing_stiffness_n_per_mm * 1e3
        if p.washer_stiffness_n_per_mm > 0:  # washer in series, shared by the rim points
            k_washer = p.washer_stiffness_n_per_mm * 1e3 / n
            k_b = k_b * k_washer / (k_b + k_washer)
        return cls(clearance_m=g.radial_clearance_mm * MM, r_shank_m=0.5 * g.bolt_diameter_mm * MM,
                   edge_z_m=(0.0, -g.plate_thickness_mm * MM), rim_local=rim_local,
                   plate_z_m=g.washer_thickness_mm * MM, k_wall=k_w, c_wall=math.sqrt(k_w * mass),
                   k_bearing=k_b, c_bearing=math.sqrt(k_b * mass / n),
                   mu_wall=p.friction_wall, mu_bearing=p.friction_bearing,
                   v_reg=p.friction_velocity_mm_s * MM)

    def _normal(self, delta: float, delta_dot: float, k: float, c: float) -> float:
        w = self.width_m
        return max(0.0, k * _penalty(delta, w) + c * min(1.0, delta / w) * delta_dot)

    def wall_penetration(self, pos: Vec3, rot: Mat3) -> tuple[float, ...]:
        """Penetration (m) at each hole edge; negative = clear."""
        ax, ay, az = rot[0][2], rot[1][2], rot[2][2]
        out = []
        for z_e in self.edge_z_m:
            s = (z_e - pos[2]) / az
            out.append(math.hypot(pos[0] + s * ax, pos[1] + s * ay) - self.clearance_m)
        return tuple(out)

    def bearing_penetration(self, pos: Vec3, rot: Mat3) -> tuple[float, ...]:
        """Penetration (m) of each bearing rim point into the plate; negative = clear."""
        r20, r21 = rot[2][0], rot[2][1]
        return tuple(self.plate_z_m - (pos[2] + r20 * bx + r21 * by) for bx, by in self.rim_local)

    def wrench(self, pos: Vec3, rot: Mat3, vel: Vec3, omega: Vec3) -> Wrench:
        """All contact forces on the bolt in state (pos, rot, vel, omega), world frame."""
        px, py, pz = pos
        vx, vy, vz = vel
        wx, wy, wz = omega
        fx = fy = fz = tx = ty = tz = 0.0

        def add(rx: float, ry: float, rz: float, gx: float, gy: float, gz: float) -> None:
            nonlocal fx, fy, fz, tx, ty, tz
            fx, fy, fz = fx + gx, fy + gy, fz + gz
            tx += ry * gz - rz * gy
            ty += rz * gx - rx * gz
            tz += rx * gy - ry * gx

        wall = []
        for delta, z_e in zip(self.wall_penetration(pos, rot), self.edge_z_m, strict=True):
            if delta <= 0.0:
                wall.append(0.0)
                continue
            s = (z_e - pz) / rot[2][2]
            ex, ey = px + s * rot[0][2], py + s * rot[1][2]  # axis point at the edge
            rad = delta + self.clearance_m
            ux, uy = ex / rad, ey / rad
            rx, ry, rz = ex + self.r_shank_m * ux - px, ey + self.r_shank_m * uy - py, z_e - pz
            qx, qy, qz = vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx
            v_n = qx * ux + qy * uy
            fn = self._normal(delta, v_n, self.k_wall, self.c_wall)
            sx, sy, sz = qx - v_n * ux, qy - v_n * uy, qz
            mu = self.mu_wall * fn / math.sqrt(sx * sx + sy * sy + sz * sz + self.v_reg ** 2)
            add(rx, ry, rz, -fn * ux - mu * sx, -fn * uy - mu * sy, -mu * sz)
            wall.append(fn)

        bearing = []
        r = rot
        for (bx, by), delta in zip(self.rim_local, self.bearing_penetration(pos, rot),
                                   strict=True):
            if delta <= 0.0:
                bearing.append(0.0)
                continue
            rx = r[0][0] * bx + r[0][1] * by
            ry = r[1][0] * bx + r[1][1] * by
            rz = r[2][0] * bx + r[2][1] * by
            qx, qy, qz = vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx
            fn = self._normal(delta, -qz, self.k_bearing, self.c_bearing)
            mu = self.mu_bearing * fn / math.sqrt(qx * qx + qy * qy + self.v_reg ** 2)
            add(rx, ry, rz, -mu * qx, -mu * qy, fn)
            bearing.append(fn)
        return Wrench((fx, fy, fz), (tx, ty, tz), tuple(wall), tuple(bearing))

    def generalized(self, ref: Vec3, q: Vec3, q_t: Vec3) -> list[float]:
        """Generalized contact force on an Rxyz node's coordinates ``(x, y, z, a0, a1, a2)``
        (relative to the node's reference coordinates ``ref``) and their velocities."""
        rot, g_mat = _rot_xyz_and_g(ref[3] + q[3], ref[4] + q[4], ref[5] + q[5])
        omega = [g_mat[i][0] * q_t[3] + g_mat[i][1] * q_t[4] + g_mat[i][2] * q_t[5]
                 for i in range(3)]
        w = self.wrench((ref[0] + q[0], ref[1] + q[1], ref[2] + q[2]), rot,
                        (q_t[0], q_t[1], q_t[2]), omega)
        t = w.torque
        return [*w.force, *(g_mat[0][j] * t[0] + g_mat[1][j] * t[1] + g_mat[2][j] * t[2]
                            for j in range(3))]


# ---------------------------------------------------------------------- compiled contact law
CONTACT_LIBRARY = "bolt_contact.so"
_CONTACT_ABI_VERSION = 2  # BT_ABI_VERSION in twin/contact/bolt_contact.h
_MAX_RIM = 64  # BT_MAX_RIM
_HERE = Path(__file__).resolve().parent
_CONTACT_SOURCES = _HERE / "contact"  # present in the repository, not in the FMU


class _CContact(ctypes.Structure):
    """``bt_contact`` of ``twin/contact/bolt_contact.h``."""

    _fields_ = [*((name, ctypes.c_double) for name in (
        "clearance_m", "r_shank_m", "plate_z_m", "k_wall", "c_wall", "k_bearing", "c_bearing",
        "mu_wall", "mu_bearing", "v_reg", "width_m")),
        ("ref", ctypes.c_double * 6), ("n_edges", ctypes.c_int), ("n_rim", ctypes.c_int),
        ("edge_z_m", ctypes.c_double * 2), ("rim_local", (ctypes.c_double * 2) * _MAX_RIM)]


def contact_library_path() -> Path:
    """The compiled contact law: beside this module (inside the BoltExudyn FMU's resources)
    or in the repository's ``build/contact`` (built by ``make``)."""
    bundled = _HERE / CONTACT_LIBRARY
    if bundled.is_file():
        return bundled
    built = _HERE.parent / "build" / "contact" / CONTACT_LIBRARY
    if not built.is_file():
        raise BoltModelError(f"the compiled contact law {built} is missing: build it with "
                             "`make fmus` (or use contact_law='python')")
    sources = [f for f in _CONTACT_SOURCES.glob("*") if f.suffix in (".cpp", ".h", ".txt")]
    if any(f.stat().st_mtime > built.stat().st_mtime for f in sources):
        raise BoltModelError(f"{built} is older than its sources in {_CONTACT_SOURCES}: "
                             "rebuild it with `make fmus`")
    return built


_LIBRARY: list[ctypes.CDLL] = []  # loaded once per process


def _contact_library() -> ctypes.CDLL:
    if _LIBRARY:
        return _LIBRARY[0]
    path = contact_library_path()
    lib = ctypes.CDLL(str(path))
    lib.bt_abi_version.restype = ctypes.c_int
    lib.bt_abi_version.argtypes = []
    if lib.bt_abi_version() != _CONTACT_ABI_VERSION:
        raise BoltModelError(f"{path} was built from another bt_contact layout "
                             f"(ABI {lib.bt_abi_version()}, expected {_CONTACT_ABI_VERSION})")
    d, p, i = ctypes.c_double, ctypes.c_void_p, ctypes.c_int
    # Pointers go in as plain addresses (c_void_p from an int): the cheapest conversion
    # ctypes has (a call costs ~1 us; twelve double arguments cost 2 us).
    for name, args, res in (("bt_wrench", [p] * 8, i), ("bt_generalized_force", [p] * 4, i),
                            ("bt_generalized_jacobian", [p, p, p, d, d, p], i),
                            ("bt_deepest_penetration", [p] * 3, None),
                            ("bt_contact_outputs", [p] * 4, None)):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    _LIBRARY.append(lib)
    return lib


class CompiledContact:
    """:class:`ContactModel` compiled (``twin/contact/bolt_contact.cpp``, through ctypes).

    Same law, same operation order (agrees with the reference to rounding), plus its exact
    Jacobian by forward-mode differentiation. A force call costs about 1 us and a Jacobian
    2-4 us (ctypes) instead of 12 us and 200 us (Python, finite differences).
    """

    def __init__(self, model: ContactModel) -> None:
        if len(model.rim_local) > _MAX_RIM or len(model.edge_z_m) > 2:
            raise ValueError(f"the compiled contact law takes at most {_MAX_RIM} rim points "
                             "and 2 hole edges")
        self.model = model
        lib = _contact_library()
        c = self._c = _CContact()
        for name, _ in _CContact._fields_[:11]:
            setattr(c, name, getattr(model, name))
        c.n_edges, c.n_rim = len(model.edge_z_m), len(model.rim_local)
        c.edge_z_m[:len(model.edge_z_m)] = model.edge_z_m
        for i, (bx, by) in enumerate(model.rim_local):
            c.rim_local[i][0], c.rim_local[i][1] = bx, by
        self._addr = ctypes.addressof(c)
        dbl = ctypes.c_double
        # Argument and result buffers, reused by every call; their addresses once.
        self._q, self._q_t, self._out = (dbl * 6)(), (dbl * 6)(), (dbl * 6)()
        self._jac, self._pen, self._out4 = (dbl * 36)(), (dbl * 2)(), (dbl * 4)()
        self._a_q, self._a_q_t, self._a_out, self._a_jac, self._a_pen, self._a_out4 = (
            ctypes.addressof(b) for b in (self._q, self._q_t, self._out, self._jac,
                                          self._pen, self._out4))
        self._jac_np = np.ctypeslib.as_array(self._jac).reshape(6, 6)
        self._force = lib.bt_generalized_force
        self._jacobian = lib.bt_generalized_jacobian
        self._wrench = lib.bt_wrench
        self._penetration = lib.bt_deepest_penetration
        self._outputs = lib.bt_contact_outputs

    def set_reference(self, ref: Vec3) -> None:
        """Reference coordinates of the node the generalized force acts on."""
        self._c.ref[:] = [float(v) for v in ref]

    def generalized(self, q: Vec3, q_t: Vec3) -> list[float]:
        """:meth:`ContactModel.generalized` at the reference set by :meth:`set_reference`."""
        self._q[:], self._q_t[:] = q, q_t
        self._force(self._addr, self._a_q, self._a_q_t, self._a_out)
        return self._out[:]

    def jacobian(self, q: Vec3, q_t: Vec3, f_q: float, f_qt: float) -> np.ndarray:
        """``-(f_q dF/dq + f_qt dF/dq_t)`` (Exudyn's jacobianUserFunction); a view into a
        buffer the next call overwrites."""
        self._q[:], self._q_t[:] = q, q_t
        self._jacobian(self._addr, self._a_q, self._a_q_t, f_q, f_qt, self._a_jac)
        return self._jac_np

    # Exudyn's user-function signatures, one Python frame per call (they run every Newton
    # iteration).
    def force_user_function(self, mbs: Any, t: float, item: int, q: Vec3, q_t: Vec3
                            ) -> list[float]:
        self._q[:], self._q_t[:] = q, q_t
        self._force(self._addr, self._a_q, self._a_q_t, self._a_out)
        return self._out[:]

    def jacobian_user_function(self, mbs: Any, t: float, item: int, q: Vec3, q_t: Vec3,
                               f_ode2: float, f_ode2_t: float) -> np.ndarray:
        self._q[:], self._q_t[:] = q, q_t
        self._jacobian(self._addr, self._a_q, self._a_q_t, f_ode2, f_ode2_t, self._a_jac)
        return self._jac_np

    def deepest_penetration(self, q: Vec3) -> tuple[float, float]:
        """Deepest penetration (m, negative: clear) at the hole edges and the bearing rim
        with the node at ``q``."""
        self._q[:] = q
        self._penetration(self._addr, self._a_q, self._a_pen)
        return self._pen[0], self._pen[1]

    def outputs(self, q: Vec3, q_t: Vec3) -> tuple[float, float, float, float]:
        """Sums of the wall and of the bearing normal forces (N), deepest wall and bearing
        penetration (m, negative: clear) with the node at ``(q, q_t)``."""
        self._q[:], self._q_t[:] = q, q_t
        self._outputs(self._addr, self._a_q, self._a_q_t, self._a_out4)
        out = self._out4
        return out[0], out[1], out[2], out[3]

    def wrench(self, pos: Vec3, rot: Mat3, vel: Vec3, omega: Vec3) -> Wrench:
        """:meth:`ContactModel.wrench`, compiled."""
        dbl = ctypes.c_double
        n_e, n_r = len(self.model.edge_z_m), len(self.model.rim_local)
        wall, bearing = (dbl * n_e)(), (dbl * n_r)()
        r = np.asarray(rot, dtype=float).reshape(9)
        args = ((dbl * 3)(*pos), (dbl * 9)(*r), (dbl * 3)(*vel), (dbl * 3)(*omega), self._out,
                wall, bearing)  # alive until the call returns
        self._wrench(self._addr, *(ctypes.addressof(b) for b in args))
        out = self._out
        return Wrench((out[0], out[1], out[2]), (out[3], out[4], out[5]), tuple(wall),
                      tuple(bearing))


#: Sub-step refinements of a communication step that failed or ended implausibly.
RETRY_REFINEMENTS = (1, 8, 64)
#: A penetration this deep is a spurious root of Newton's iteration (the bolt flipped through
#: the wall), not a contact state: 0.1 mm of wall overlap carries 2 kN, several times what
#: the socket can push (shaft travel x socket stiffness, 600 N in the default station).
IMPLAUSIBLE_PENETRATION_M = 1e-4
#: The same for a bearing point, in force: 0.1 mm into the steel bearing face (10 kN/mm per
#: point) carries 1 kN. A washer or gasket in series is softer (the M16 gasket joint: 0.24
#: kN/mm per point), and there 0.1 mm of compression is 24 N, a real contact state, so a
#: bearing point is implausible only past the depth that carries this force (never less
#: than ``IMPLAUSIBLE_PENETRATION_M``, never more than the washer is thick: deeper, the head
#: has gone through it).
IMPLAUSIBLE_BEARING_FORCE_N = 1000.0

#: Parameters the BoltExudyn FMU exposes besides the geometry (the rest are numerics).
FMU_PHYSICS_PARAMS = ("friction_wall", "friction_bearing", "socket_stiffness_n_per_mm",
                      "socket_axial_stiffness_n_per_mm", "socket_rot_stiffness_nmm_per_deg",
                      "socket_angular_play_deg", "socket_slip_moment_nmm",
                      "washer_stiffness_n_per_mm", "weight_moment_every_pose", "time_step_s")


class BoltOutputs(NamedTuple):
    """What the model reports after a step (true values; units in the names)."""

    pose: BoltPose
    wall_force_n: float
    """Sum of the normal forces at the hole edges."""
    bearing_force_n: float
    """Sum of the normal forces at the bearing rim points."""
    wall_penetration_mm: float
    """Deepest penetration of the shank into a hole edge (0 if clear)."""
    bearing_penetration_mm: float
    """Deepest penetration of the bearing rim into the plate (0 if clear)."""


@dataclass
class _Handles:
    """Exudyn item indices of one built model."""

    body: Any
    node: Any
    socket: Any
    contact: Any
    shaft_marker: Any
    counter_moment: Any


class _Placed(NamedTuple):
    """What a placed pose sets in the system (see :meth:`BoltModel._placed`)."""

    rot: np.ndarray
    face: np.ndarray
    shaft_ht: Any
    weight: np.ndarray
    moment: np.ndarray


class BoltModel:
    """Incremental stepper for the bolt model.

    ``reset(pose)`` builds the multibody system for a placed bolt and initialises the
    solver once; ``advance(h, shaft_xy_mm)`` integrates ``h`` seconds while the shaft
    moves linearly from its current position to ``shaft_xy_mm``.
    """

    def __init__(self, params: BoltModelParams) -> None:
        if params.weight_moment_every_pose not in (0.0, 1.0):
            raise ValueError(f"weight_moment_every_pose = {params.weight_moment_every_pose}: "
                             "expected 0 (as placed) or 1 (at every pose)")
        self.params = params
        self.geometry = params.geometry
        self._sc: Any = None
        self._mbs: Any = None
        self._solver: Any = None
        self._settings = self._make_settings()
        self.time_s = 0.0
        self._shaft0_mm = (0.0, 0.0)  # shaft position at the start of the current step
        self._shaft1_mm = (0.0, 0.0)  # ... and at its end
        self._shaft_ref_mm = (0.0, 0.0)  # ... and at reset (socket resting on the head)
        self._t0 = 0.0
        self._h = 0.0
        self._float = (0.0, 0.0)  # float orientation (tilt about x, y) relative to placement
        self._placement: BoltPose | None = None
        self._outputs: BoltOutputs | None = None
        self.contact = ContactModel.from_params(params)
        self._washer_m = params.geometry.washer_thickness_mm * MM if \
            params.washer_stiffness_n_per_mm > 0 else math.inf
        self._compiled = CompiledContact(self.contact) if params.contact_law == "compiled" \
            else None
        self._handles: _Handles | None = None  # set once the system is complete

    # ------------------------------------------------------------------ building
    def _make_settings(self) -> Any:
        p = self.params
        s = exu.SimulationSettings()
        s.solution.file.write = False  # no solution files: the FMU/env read outputs directly
        s.solution.sensors.active = False
        s.timeIntegration.verboseMode = 0
        s.show.computationTime = False
        s.show.statistics = False
        s.linearSolver.solverType = exu.LinearSolverType.EXUdense
        ti = s.timeIntegration
        ga = ti.generalizedAlpha
        ga.useNewmark = True
        ga.newmarkGamma = p.newmark_gamma
        ga.newmarkBeta = 0.25 * (p.newmark_gamma + 0.5) ** 2
        # Full Newton: the contact Jacobian is exact and costs one compiled call, so a kept
        # (modified-Newton) Jacobian only adds iterations (5.7 -> 3.4 per step, rule).
        ti.newton.useModifiedNewton = self.params.contact_law == "python"
        ti.newton.modifiedNewtonContractivity = 0.9
        # Residuals are forces in N: 1e-4 N is far below every force of interest, while
        # 1e-10 N cannot be reached with stiff contacts and stalls Newton.
        ti.newton.relativeTolerance = 1e-5
        ti.newton.absoluteTolerance = 1e-4
        # In a hard jam a long Newton wander can end on a spurious root (the bolt flipped
        # through the wall). Judge convergence against the step's true initial residual and
        # give up after 12 iterations: the step is then halved, which converges.
        ti.newton.adaptInitialResidual = False
        ti.newton.maxIterations = 12
        ti.discontinuous.maxIterations = 3
        ti.discontinuous.iterationTolerance = 1e-4
        ti.adaptiveStep = True  # halve the step where a contact closes hard
        ti.stepInformation = 0
        ti.reuseConstantMassMatrix = False
        return s

    def _inertia(self) -> Any:
        return _bolt_inertia(self.geometry)

    def placement(self, pose: BoltPose) -> tuple[np.ndarray, np.ndarray]:
        """Rotation matrix and bearing-face centre (m) of a bolt placed in ``pose``."""
        axis, face = self.geometry.placement_mm(*pose, bearing_gap_mm=self.params.bearing_gap_mm)
        return _rotation_from_z(np.asarray(axis)), np.asarray(face) * MM

    def reset(self, pose: BoltPose, shaft_xy_mm: tuple[float, float] = (0.0, 0.0)) -> None:
        """Place the bolt in ``pose`` (must be feasible) and initialise the solver.

        ``shaft_xy_mm`` is the shaft position that corresponds to the socket resting on
        the placed head (the servo's position at reset).
        """
        g = self.geometry
        if not g.pose_is_feasible(*pose, bearing_gap_mm=self.params.bearing_gap_mm):
            raise ValueError(f"pose {tuple(pose)} puts the shank into the hole wall "
                             f"(radial clearance {g.radial_clearance_mm:.3f} mm, "
                             f"max tilt {g.max_tilt_deg:.2f} deg)")
        self._placement = BoltPose(*map(float, pose))
        self._build(self._placement)
        self._outputs = None
        self._shaft_ref_mm = _xy(shaft_xy_mm)
        self._shaft0_mm = self._shaft1_mm = self._shaft_ref_mm
        self._float = (0.0, 0.0)
        self.time_s = 0.0
        self._t0, self._h = 0.0, 0.0
        ti = self._settings.timeIntegration
        ti.startTime = 0.0
        ti.endTime = 0.0
        ti.numberOfSteps = 1
        ti.generalizedAlpha.computeInitialAccelerations = True
        self._solver = exu.MainSolverImplicitSecondOrder()
        self._solver.InitializeSolver(self._mbs, self._settings)
        self._fresh = True

    def _build(self, pose: BoltPose) -> None:
        """The multibody system for ``pose``: built on the first reset; later resets move
        the placed bolt in it (0.1 instead of 0.5 ms), which gives the same system."""
        placed = self._placed(pose)
        if self._handles is None:
            self._create(placed)
        else:
            self._move(placed)
        self._axis0 = [float(v) for v in placed.rot[:, 2]]

    def _placed(self, pose: BoltPose) -> _Placed:
        """Everything in the system that depends on the placed pose."""
        rot, face = self.placement(pose)
        inertia = self._inertia()
        k2 = self.geometry.head_centre_height_mm * MM
        head_world = face + rot[:, 2] * k2
        # The socket carries the weight as placed: counter-force at the head centre and
        # counter-moment of the weight about it (COM is below the head centre).
        com_world = face + rot @ np.asarray(inertia.com)
        weight = np.array([0.0, 0.0, -inertia.Mass() * self._gravity])
        moment = np.array(_cross(com_world - head_world, weight))
        # Socket frame = bolt frame as placed: the float takes the bolt's orientation.
        shaft_ht = exu.HT(rotation=rot.tolist(), translation=head_world.tolist())
        return _Placed(rot, face, shaft_ht, weight, moment)

    @property
    def _gravity(self) -> float:
        # Carried at every pose: the weight and the socket's counter-load cancel in every
        # pose, which is no weight and no counter-load at all.
        return 0.0 if self.params.weight_moment_every_pose else GRAVITY_M_S2

    def _create(self, placed: _Placed) -> None:
        p, g = self.params, self.geometry
        self._sc = exu.SystemContainer()
        mbs = self._sc.AddSystem()
        self._mbs = mbs
        inertia = self._inertia()
        mass = inertia.Mass()
        info = mbs.CreateRigidBody(inertia=inertia, referencePosition=placed.face.tolist(),
                                   referenceRotationMatrix=placed.rot.tolist(),
                                   gravity=[0.0, 0.0, -self._gravity],
                                   nodeType=exu.NodeType.RotationRxyz, returnDict=True)
        body, node = info["bodyNumber"], info["nodeNumber"]
        ground = mbs.AddObject(eii.ObjectGround())

        k2 = g.head_centre_height_mm * MM
        m_head = mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body, localPosition=[0, 0, k2]))
        m_shaft = mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=ground, localHT=placed.shaft_ht))
        socket = mbs.AddObject(eii.ObjectConnectorRigidBodySpringDamper(
            markerNumbers=[m_shaft, m_head], stiffness=self._socket_stiffness().tolist(),
            damping=self._socket_damping(mass, inertia).tolist(), offset=[0.0] * 6))

        m_head_pos = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=body,
                                                          localPosition=[0, 0, k2]))
        mbs.AddLoad(eii.LoadForceVector(markerNumber=m_head_pos,
                                        loadVector=(-placed.weight).tolist()))
        m_body = mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body, localPosition=[0, 0, 0]))
        counter_moment = mbs.AddLoad(eii.LoadTorqueVector(
            markerNumber=m_body, loadVector=(-placed.moment).tolist()))

        self._ref = [float(v) for v in mbs.GetNodeParameter(node, "referenceCoordinates")]
        contact = self._add_contact_forces(mbs, node)
        # A weak reference: the system must not keep its model alive through a cycle that
        # runs through C++ (Python's collector cannot see it; the FMU leaked 40 kB/reset).
        model = weakref.ref(self)

        def pre_step(mbs: Any, t: float) -> bool:
            live = model()
            return True if live is None else live._pre_step(mbs, t)

        mbs.SetPreStepUserFunction(pre_step)
        mbs.Assemble()
        self._handles = _Handles(body, node, socket, contact, m_shaft, counter_moment)
        socket_rot_k = p.socket_rot_stiffness_nmm_per_deg * 1e-3 * 180.0 / math.pi
        self._play_rad = math.radians(p.socket_angular_play_deg)
        self._slip_rad = p.socket_slip_moment_nmm * 1e-3 / socket_rot_k  # elastic range

    def _move(self, placed: _Placed) -> None:
        """Place the bolt of the built system as ``placed``: the node's reference (as
        ``CreateRigidBody`` computes it), the socket's frame, the counter-moment, and the
        socket offset the last episode's pre-steps left (the initial accelerations read
        it)."""
        mbs, h = self._mbs, self._handles
        assert h is not None
        # The bolt starts at rest (zero initial velocities, kept from the build).
        rot_params = list(RotationMatrix2RotXYZ(placed.rot.tolist()))
        mbs.SetNodeParameter(h.node, "referenceCoordinates", placed.face.tolist() + rot_params)
        mbs.SetMarkerParameter(h.shaft_marker, "localHT", placed.shaft_ht)
        mbs.SetLoadParameter(h.counter_moment, "loadVector", (-placed.moment).tolist())
        mbs.SetObjectParameter(h.socket, "offset", [0.0] * 6)
        mbs.Assemble()
        self._ref[:] = [float(v) for v in mbs.GetNodeParameter(h.node, "referenceCoordinates")]
        if self._compiled is not None:
            self._compiled.set_reference(self._ref)

    def _socket_stiffness(self) -> np.ndarray:
        p = self.params
        k_lat = p.socket_stiffness_n_per_mm * 1e3
        k_ax = p.socket_axial_stiffness_n_per_mm * 1e3
        k_rot = p.socket_rot_stiffness_nmm_per_deg * 1e-3 * 180.0 / math.pi  # Nm/rad
        k_spin = 10.0 * k_rot  # the hex grips the head about its axis
        return np.diag([k_lat, k_lat, k_ax, k_rot, k_rot, k_spin])

    def _socket_damping(self, mass: float, inertia: Any) -> np.ndarray:
        zeta = self.params.socket_damping_ratio
        k = np.diag(self._socket_stiffness())
        # Tilt inertia about the head centre (parallel axis from the COM).
        k2 = self.geometry.head_centre_height_mm * MM
        lever = k2 - inertia.com[2]
        j_tilt = inertia.Inertia()[0][0] + mass * lever * lever
        j_spin = inertia.Inertia()[2][2]
        m_eff = np.array([mass, mass, mass, j_tilt, j_tilt, j_spin])
        return np.diag(2.0 * zeta * np.sqrt(k * m_eff))

    def _add_contact_forces(self, mbs: Any, node: Any) -> Any:
        """All hole-wall and bearing contacts as one generalized force on the bolt's node.

        Exudyn's own contact objects (sphere-sphere, sphere-triangle) switch contact and
        stick/slip states in a discontinuous iteration; here that iteration failed to
        converge whenever a contact grazed or friction reversed. A C1-smooth penalty
        evaluated on the current Newton iterate, with its Jacobian supplied, converges.
        """
        ref = self._ref  # the reference law reads it; _move updates it in place
        if self._compiled is not None:
            self._compiled.set_reference(ref)
            force, jac = self._compiled.force_user_function, self._compiled.jacobian_user_function
        else:
            force, jac = self._reference_contact_functions(ref)
        return mbs.AddObject(eii.ObjectGenericODE2(
            # Zero mass: the ObjectRigidBody on the same node carries the inertia.
            nodeNumbers=[node], massMatrix=np.zeros((6, 6)), forceUserFunction=force,
            jacobianUserFunction=jac))

    def _reference_contact_functions(self, ref: list[float]) -> tuple[Any, Any]:
        """Force and finite-difference Jacobian user functions of the Python reference law."""
        contact = self.contact

        def force(mbs: Any, t: float, item: int, q: Any, q_t: Any) -> list[float]:
            return contact.generalized(ref, q, q_t)

        def clear_of_contact(q: list[float], margin: float = 1e-6) -> bool:
            rot, _ = _rot_xyz_and_g(ref[3] + q[3], ref[4] + q[4], ref[5] + q[5])
            pos = (ref[0] + q[0], ref[1] + q[1], ref[2] + q[2])
            return (max(contact.wall_penetration(pos, rot)) < -margin
                    and max(contact.bearing_penetration(pos, rot)) < -margin)

        def jacobian(mbs: Any, t: float, item: int, q: Any, q_t: Any, f_ode2: float,
                     f_ode2_t: float) -> np.ndarray:
            # Jacobian of the LHS (minus the force) by forward differences.
            q, q_t = list(q), list(q_t)
            jac = np.zeros((6, 6))
            if clear_of_contact(q):  # no force nearby: skip the 13 evaluations
                return jac
            f0 = np.asarray(contact.generalized(ref, q, q_t))
            for vec, fac, eps in ((q, f_ode2, 1e-9), (q_t, f_ode2_t, 1e-6)):
                if fac == 0.0:
                    continue
                for i in range(6):
                    orig = vec[i]
                    vec[i] = orig + eps
                    jac[:, i] -= fac * (np.asarray(contact.generalized(ref, q, q_t)) - f0) / eps
                    vec[i] = orig
            return jac

        return force, jacobian

    # ------------------------------------------------------------------ stepping
    def _pre_step(self, mbs: Any, t: float) -> bool:
        """Shaft position (linear within the communication step) and socket float update.

        Plain floats: called every solver step, where NumPy's per-call overhead would cost
        more than the arithmetic (10 us -> 3 us).
        """
        frac = 1.0 if self._h <= 0.0 else min(1.0, max(0.0, (t - self._t0) / self._h))
        (x0, y0), (x1, y1), (xr, yr) = self._shaft0_mm, self._shaft1_mm, self._shaft_ref_mm
        dx = (x0 + frac * (x1 - x0) - xr) * MM
        dy = (y0 + frac * (y1 - y0) - yr) * MM
        rot = mbs.GetNodeOutput(self._handles.node, exu.OutputVariableType.RotationMatrix)
        # Tilt relative to the placement, small rotations about x and y: (R0^T R)[2, 1] and
        # -(R0^T R)[2, 0], with R0's third column a0.
        a0 = self._axis0
        tilt_x = a0[0] * rot[1] + a0[1] * rot[4] + a0[2] * rot[7]
        tilt_y = -(a0[0] * rot[0] + a0[1] * rot[3] + a0[2] * rot[6])
        off_x, off_y = self._float_update(tilt_x, tilt_y)
        mbs.SetObjectParameter(self._handles.socket, "offset", [dx, dy, 0.0, off_x, off_y, 0.0])
        return True

    def _float_update(self, tilt_x: float, tilt_y: float) -> tuple[float, float]:
        """Spring rest angle giving dead band, stiff spring and slip of the float."""
        play, slip = self._play_rad, self._slip_rad
        fx, fy = self._float
        dev_x, dev_y = tilt_x - fx, tilt_y - fy
        n = math.hypot(dev_x, dev_y)
        if n > play + slip:  # the float slips and follows the bolt
            scale = (play + slip) / n
            fx, fy = tilt_x - dev_x * scale, tilt_y - dev_y * scale
            self._float = (fx, fy)
            dev_x, dev_y = tilt_x - fx, tilt_y - fy
            n = play + slip
        # Rest angle = float orientation + the part of the deviation inside the play.
        inside = 1.0 if n <= play else play / n
        return fx + dev_x * inside, fy + dev_y * inside

    def advance(self, h: float, shaft_xy_mm: tuple[float, float]) -> None:
        """Integrate ``h`` seconds with the shaft moving linearly to ``shaft_xy_mm``."""
        self.advance_to(self.time_s + h, shaft_xy_mm)

    def advance_to(self, t_end_s: float, shaft_xy_mm: tuple[float, float]) -> None:
        """Integrate up to ``t_end_s`` with the shaft moving linearly to ``shaft_xy_mm``.

        The solver is initialised once per episode; later calls only move its end time,
        so all solver data are reused across calls. A step that fails, or whose Newton
        iteration ends in an implausible state (see ``IMPLAUSIBLE_PENETRATION_M``), is
        integrated again from its start with 8, then 64 times as many sub-steps;
        ``BoltModelError`` only if that fails too.
        """
        if self._solver is None:
            raise RuntimeError("BoltModel.advance called before reset")
        h = t_end_s - self.time_s
        if not h > 0.0:
            raise ValueError(f"advance_to({t_end_s}): end time must exceed {self.time_s}")
        self._shaft0_mm = self._shaft1_mm
        self._shaft1_mm = _xy(shaft_xy_mm)
        self._t0, self._h = self.time_s, h
        n = max(1, round(h / self.params.time_step_s))
        self._outputs = None
        start = self._step_start()
        error = ""
        for refine in RETRY_REFINEMENTS:
            if refine > 1:
                self._restart_from(start)
            error = self._solve(t_end_s, n * refine)
            if not error:
                self.time_s = t_end_s
                return
        raise BoltModelError(f"Exudyn solver failed between t = {self.time_s:.6f} s and "
                             f"{t_end_s:.6f} s (also with {n * RETRY_REFINEMENTS[-1]} "
                             f"sub-steps): {error}")

    def _solve(self, t_end_s: float, n: int) -> str:
        """``n`` equal steps to ``t_end_s`` (halved where Newton fails); "" or the error."""
        solver = self._solver
        if self._fresh:
            ti = self._settings.timeIntegration
            ti.startTime, ti.endTime, ti.numberOfSteps = self.time_s, t_end_s, n
            solver.InitializeSolverInitialConditions(self._mbs, self._settings)
            self._fresh = False
        it = solver.it
        it.startTime, it.endTime = self.time_s, t_end_s
        # Every call starts at the nominal step (not at one the adaptive control reduced in
        # an earlier call), so a restored state continues exactly like the original. (The
        # step size, not numberOfSteps, is what SolveSteps reads; each set costs ~0.7 us.)
        step = (t_end_s - self.time_s) / n
        if it.currentStepSize != step or it.maxStepSize != step:
            it.maxStepSize = it.currentStepSize = step
        if not solver.SolveSteps(self._mbs, self._settings):
            return str(solver.GetErrorString())
        wall, bearing = self._deepest_penetration(self._mbs.systemData.GetODE2Coordinates())
        limit_wall, limit_bearing = self.implausible_depths_m()
        if not (wall < limit_wall and bearing < limit_bearing):  # NaN included
            where, deepest = ("wall", wall) if not wall < limit_wall else ("bearing", bearing)
            return (f"Newton ended in an implausible state ({deepest / MM:.3g} mm {where} "
                    "penetration)")
        return ""

    def implausible_depths_m(self) -> tuple[float, float]:
        """Wall and bearing penetration (m) past which a Newton root counts as spurious:
        ``IMPLAUSIBLE_PENETRATION_M`` at the wall; at a bearing point the depth that carries
        ``IMPLAUSIBLE_BEARING_FORCE_N``, at least that, at most the washer's thickness."""
        bearing = min(IMPLAUSIBLE_BEARING_FORCE_N / self.contact.k_bearing, self._washer_m)
        return IMPLAUSIBLE_PENETRATION_M, max(IMPLAUSIBLE_PENETRATION_M, bearing)

    def _step_start(self) -> tuple[tuple[float, float], Any]:
        """What :meth:`_restart_from` needs to integrate the current step again."""
        if self._fresh:  # the solver starts from the Initial configuration, still intact
            return self._float, None
        sd = self._mbs.systemData
        return self._float, (sd.GetSystemState(), sd.GetODE2Coordinates_tt())

    def _restart_from(self, start: tuple[tuple[float, float], Any]) -> None:
        self._float, saved = start
        if saved is not None:
            system, ode2_tt = saved
            sd, config = self._mbs.systemData, exu.ConfigurationType
            sd.SetSystemState(system, configuration=config.Initial)
            sd.SetSystemState(system, configuration=config.Current)
            sd.SetODE2Coordinates_tt(ode2_tt, configuration=config.Initial)
            self._settings.timeIntegration.generalizedAlpha.computeInitialAccelerations = False
        self._fresh = True

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> BoltOutputs:
        """Posture, contact forces and penetrations now, from one read of the node's state
        (kept until the state changes: the FMU and the plant ask for several of them)."""
        if self._outputs is None:
            self._outputs = self._compute_outputs()
        return self._outputs

    def _compute_outputs(self) -> BoltOutputs:
        sd = self._mbs.systemData
        q = sd.GetODE2Coordinates().tolist()
        q_t = sd.GetODE2Coordinates_t().tolist()
        ref = self._ref
        if self._compiled is not None:  # one compiled call instead of ~15 us of Python
            wall_n, bearing_n, wall_pen, bearing_pen = self._compiled.outputs(q, q_t)
        else:
            rot, g_mat = _rot_xyz_and_g(ref[3] + q[3], ref[4] + q[4], ref[5] + q[5])
            omega = [g_mat[i][0] * q_t[3] + g_mat[i][1] * q_t[4] + g_mat[i][2] * q_t[5]
                     for i in range(3)]
            pos = (ref[0] + q[0], ref[1] + q[1], ref[2] + q[2])
            w = self.contact.wrench(pos, rot, q_t[:3], omega)
            wall_n, bearing_n = sum(w.wall_normal_n), sum(w.bearing_normal_n)
            wall_pen, bearing_pen = self._deepest_penetration(q)
        # Bolt axis: third column of Rx(a0) Ry(a1) Rz(a2) (see _rot_xyz_and_g).
        a0, a1 = ref[3] + q[3], ref[4] + q[4]
        c1 = math.cos(a1)
        ax, ay, az = math.sin(a1), -math.sin(a0) * c1, math.cos(a0) * c1
        k2 = self.geometry.head_centre_height_mm * MM  # head centre on the axis
        pose = BoltPose(math.degrees(math.atan2(ax, az)), math.degrees(math.atan2(ay, az)),
                        (ref[0] + q[0] + k2 * ax) / MM, (ref[1] + q[1] + k2 * ay) / MM)
        return BoltOutputs(pose, wall_n, bearing_n, max(0.0, wall_pen) / MM,
                           max(0.0, bearing_pen) / MM)

    def _deepest_penetration(self, q: list[float]) -> tuple[float, float]:
        """Deepest wall and bearing penetration (m, negative: clear) with the node at q."""
        if self._compiled is not None:
            return self._compiled.deepest_penetration(q)
        ref = self._ref
        rot, _ = _rot_xyz_and_g(ref[3] + q[3], ref[4] + q[4], ref[5] + q[5])
        pos = (ref[0] + q[0], ref[1] + q[1], ref[2] + q[2])
        return (max(self.contact.wall_penetration(pos, rot)),
                max(self.contact.bearing_penetration(pos, rot)))

    def pose(self) -> BoltPose:
        """Current posture (true, noise-free)."""
        return self.outputs().pose

    def contact_forces_n(self) -> tuple[float, float]:
        """Sum of the normal force magnitudes at the hole edges and at the bearing face (N)."""
        out = self.outputs()
        return out.wall_force_n, out.bearing_force_n

    def wall_penetration_mm(self) -> float:
        """Deepest penetration of the shank into a hole edge (mm, 0 if clear)."""
        return self.outputs().wall_penetration_mm

    def bearing_penetration_mm(self) -> float:
        """Deepest penetration of the bearing rim into the plate (mm, 0 if clear)."""
        return self.outputs().bearing_penetration_mm

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue the integration elsewhere (JSON-serialisable)."""
        sd = self._mbs.systemData
        state = [np.asarray(v).tolist() for v in sd.GetSystemState()]
        return {"placement": list(self._placement), "time_s": self.time_s,
                "shaft_ref_mm": list(self._shaft_ref_mm),
                "shaft1_mm": list(self._shaft1_mm), "float": list(self._float),
                "system_state": state,
                "ode2_tt": np.asarray(sd.GetODE2Coordinates_tt()).tolist()}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (rebuilds the model if needed)."""
        placement = BoltPose(*state["placement"])
        if self._placement != placement or self._solver is None:
            self.reset(placement, tuple(state["shaft_ref_mm"]))
        # Placed the same way, the model may have run an episode with another servo start
        self._shaft_ref_mm = _xy(state["shaft_ref_mm"])
        self.time_s = float(state["time_s"])
        self._shaft1_mm = _xy(state["shaft1_mm"])
        fx, fy = map(float, state["float"])
        self._float = (fx, fy)
        sd = self._mbs.systemData
        sys_state = [np.asarray(v) for v in state["system_state"]]
        sd.SetSystemState(sys_state, configuration=exu.ConfigurationType.Initial)
        sd.SetSystemState(sys_state, configuration=exu.ConfigurationType.Current)
        sd.SetODE2Coordinates_tt(np.asarray(state["ode2_tt"]),
                                 configuration=exu.ConfigurationType.Initial)
        self._settings.timeIntegration.generalizedAlpha.computeInitialAccelerations = False
        self._fresh = True  # the next advance starts the solver from this state
        self._outputs = None


@functools.lru_cache(maxsize=16)
def _bolt_inertia(g: JointGeometry) -> Any:
    """Inertia of the bolt about its body frame (cached: every new model needs it, and it
    costs 0.2 ms of Exudyn's Python utilities)."""
    r_shank = 0.5 * g.bolt_diameter_mm * MM
    shank = InertiaCylinder(STEEL_DENSITY_KG_M3, g.bolt_length_mm * MM, r_shank, axis=2)
    # Hex head as a cylinder of equal area (same mass, near-identical inertia).
    s = g.head_across_flats_mm * MM
    r_head = math.sqrt((math.sqrt(3.0) / 2.0) * s * s / math.pi)
    head = InertiaCylinder(STEEL_DENSITY_KG_M3, g.head_height_mm * MM, r_head, axis=2)
    return (shank.Translated([0, 0, -0.5 * g.bolt_length_mm * MM])
            + head.Translated([0, 0, 0.5 * g.head_height_mm * MM]))


def _xy(values: Any) -> tuple[float, float]:
    x, y = values
    return float(x), float(y)


def _rot_xyz_and_g(a0: float, a1: float, a2: float
                   ) -> tuple[list[list[float]], list[list[float]]]:
    """Rotation matrix of Tait-Bryan angles ``Rx(a0) Ry(a1) Rz(a2)`` (Exudyn's Rxyz) and
    the matrix ``G`` with world angular velocity ``omega = G @ d(angles)/dt``."""
    c0, c1, c2 = math.cos(a0), math.cos(a1), math.cos(a2)
    s0, s1, s2 = math.sin(a0), math.sin(a1), math.sin(a2)
    rot = [[c1 * c2, -c1 * s2, s1],
           [c0 * s2 + s0 * s1 * c2, c0 * c2 - s0 * s1 * s2, -s0 * c1],
           [s0 * s2 - c0 * s1 * c2, s0 * c2 + c0 * s1 * s2, c0 * c1]]
    g_mat = [[1.0, 0.0, s1], [0.0, c0, -s0 * c1], [0.0, s0, c0 * c1]]
    return rot, g_mat


def _cross(a: Vec3, b: Vec3) -> list[float]:
    """``np.cross`` of two 3-vectors in plain floats: the same products and differences
    (the same bits), without its 20 us of array handling."""
    a0, a1, a2 = (float(v) for v in a)
    b0, b1, b2 = (float(v) for v in b)
    return [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]


def _rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """Smallest rotation taking the z axis onto unit vector ``axis`` (Rodrigues)."""
    v = np.array(_cross((0.0, 0.0, 1.0), axis))
    c = float(axis[2])
    if np.linalg.norm(v) < 1e-15:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def default_params(geometry: JointGeometry | None = None, **overrides: Any) -> BoltModelParams:
    """Parameters for the default joint (M12, ISO 273 medium) with optional overrides."""
    params = BoltModelParams(geometry=geometry or JointGeometry.iso())
    return replace(params, **overrides) if overrides else params
