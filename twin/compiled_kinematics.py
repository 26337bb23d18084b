"""The joint model of ``twin.kinematics``, compiled (``twin/kinematics_c``, through ctypes).

``twin.kinematics.JointKinematics`` is the reference; ``CompiledKinematics`` is the same
class with its forward and inverse models in C, written operation by operation after the
Python (CPython's ``math.hypot``, Python's ``max``/``min``, no FMA contraction), so that it
returns the same floats (``tests/twin/test_compiled_kinematics.py`` compares both on
random poses and moves). It is the environment's fast path: a rotation move costs a
couple of microseconds instead of 0.3-1 ms of Python (several hundred forward-model calls
in the Newton inverse and the estimator's Jacobian).

``kinematics(...)`` gives the compiled model where the library is built (``make fmus``)
and loads, and the Python one elsewhere (with one warning saying why, unless the Python
model was asked for): both give the same results. The C code follows CPython 3.11's
``math.hypot`` (3.12 changed its algorithm), so other Python versions use the reference.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import sys
import warnings
from pathlib import Path
from typing import Any

from twin.kinematics import TRANSLATION_MARGIN_MM, JointKinematics, Motion, Pose, Vec2

_HERE = Path(__file__).resolve().parent
LIBRARY = "joint_kinematics.so"
_SOURCES = _HERE / "kinematics_c"
_ABI_VERSION = 1
_CONTACT = ("none", "bottom", "top")
_AXES = {"xy": 0, "x": 1, "y": 2}
#: Set to 1 to use the Python reference everywhere (for comparisons).
ENV_PYTHON_ONLY = "BOLTTWIN_PYTHON_KINEMATICS"


class _CJoint(ctypes.Structure):
    """``jk_joint`` of ``twin/kinematics_c/joint_kinematics.h``."""

    _fields_ = [(name, ctypes.c_double) for name in (
        "clearance_mm", "lever_mm", "top_lever_mm", "friction", "saturation_mm")]


def sources_digest(folder: Path = _SOURCES) -> str:
    """SHA-256 of the library's sources (names and bytes): ``fmus/build.py`` writes it
    beside the library (``<library>.sources``), so a library built from other sources is
    recognised whatever its file times (copies, caches)."""
    h = hashlib.sha256()
    for f in sorted(folder.iterdir()):
        if f.suffix in (".c", ".h", ".txt"):
            h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def library_path() -> Path | None:
    """The built library (``build/kinematics``, by ``fmus/build.py``), or None where it is
    missing or was built from other sources than these."""
    built = _HERE.parent / "build" / "kinematics" / LIBRARY
    stamp = built.with_name(built.name + ".sources")
    if not (built.is_file() and stamp.is_file()):
        return None
    return built if stamp.read_text().strip() == sources_digest() else None


#: The Python whose ``math.hypot`` the C code reproduces bit for bit.
_PYTHON = (3, 11)


def _fallback(reason: str) -> None:
    warnings.warn(f"compiled joint model not used ({reason}); the Python reference runs "
                  "instead (same results, slower)", RuntimeWarning, stacklevel=3)


@functools.cache
def _library() -> ctypes.CDLL | None:
    """The loaded library, or None (with one warning) where it cannot be used."""
    if os.environ.get(ENV_PYTHON_ONLY) == "1":
        return None
    if sys.version_info[:2] != _PYTHON:
        _fallback(f"Python {sys.version_info[0]}.{sys.version_info[1]}: its math.hypot "
                  f"differs from the {_PYTHON[0]}.{_PYTHON[1]} one the C code follows")
        return None
    path = library_path()
    if path is None:
        _fallback(f"{LIBRARY} is not built from the sources in {_SOURCES}: run `make fmus`")
        return None
    try:
        lib = ctypes.CDLL(str(path))
        lib.jk_abi_version.restype = ctypes.c_int
        version = lib.jk_abi_version()
    except (OSError, AttributeError) as exc:  # corrupt, foreign platform, not ours
        _fallback(f"{path} does not load: {exc}")
        return None
    if version != _ABI_VERSION:
        _fallback(f"{path} has ABI version {version}, expected {_ABI_VERSION}: rebuild it")
        return None
    d, p, i = ctypes.c_double, ctypes.c_void_p, ctypes.c_int
    for name, args, res in (("jk_predict", [p] * 4, i), ("jk_wall_gap", [p, p], d),
                            ("jk_rotation_move", [p, p, p, i, d, p], None),
                            ("jk_translation_move", [p, p, p, d, p], None),
                            ("jk_fd_jacobian", [p] * 6, None)):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    return lib


def available() -> bool:
    """Whether the compiled model is built and loads."""
    return _library() is not None


class CompiledKinematics(JointKinematics):
    """``JointKinematics`` with ``predict``, ``rotation_move``, ``translation_move``,
    ``wall_gap_mm`` and the estimator's ``fd_jacobian`` compiled (same results)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled joint model is not built ({_SOURCES}): run "
                               "`make fmus`")
        joint = _CJoint(self.clearance_mm, self.lever_mm, self.top_lever_mm, self.friction,
                        self.saturation_mm)
        dbl = ctypes.c_double
        bufs = (dbl * 4)(), (dbl * 2)(), (dbl * 4)(), (dbl * 2)(), (dbl * 4)(), (dbl * 16)()
        # Argument buffers reused by every call, passed as plain addresses (the cheapest
        # ctypes conversion); object.__setattr__: the dataclass is frozen.
        for name, value in (("_joint", joint), ("_bufs", bufs), ("_lib", lib),
                            ("_addr", ctypes.addressof(joint)),
                            ("_a", tuple(ctypes.addressof(b) for b in bufs))):
            object.__setattr__(self, name, value)

    def __reduce__(self) -> tuple[Any, tuple[float, ...]]:
        # pickles and copies as its fields; the receiving process picks compiled or Python
        return kinematics, (self.clearance_mm, self.lever_mm, self.top_lever_mm,
                            self.friction, self.saturation_mm)

    def predict(self, pose: Pose, move: Vec2) -> Motion:
        pose_b, move_b, out_b = self._bufs[0], self._bufs[1], self._bufs[2]
        pose_b[:] = pose
        move_b[0], move_b[1] = move
        code = self._lib.jk_predict(self._addr, self._a[0], self._a[1], self._a[2])
        return Motion(Pose(*out_b), _CONTACT[code & 3], bool(code & 4))

    def wall_gap_mm(self, pose: Pose) -> float:
        self._bufs[0][:] = pose
        return float(self._lib.jk_wall_gap(self._addr, self._a[0]))

    def rotation_move(self, pose: Pose, dtheta_deg: Vec2, axes: str = "xy",
                      other_mm: float = 0.0) -> Vec2:
        if axes not in _AXES:
            raise ValueError(f"axes = {axes!r}: expected 'xy', 'x' or 'y'")
        pose_b, arg_b, out_b = self._bufs[0], self._bufs[1], self._bufs[3]
        pose_b[:] = pose
        arg_b[0], arg_b[1] = dtheta_deg
        self._lib.jk_rotation_move(self._addr, self._a[0], self._a[1], _AXES[axes],
                                   float(other_mm), self._a[3])
        return out_b[0], out_b[1]

    def translation_move(self, pose: Pose, offset_mm: Vec2,
                         margin_mm: float = TRANSLATION_MARGIN_MM) -> Vec2:
        pose_b, arg_b, out_b = self._bufs[0], self._bufs[1], self._bufs[3]
        pose_b[:] = pose
        arg_b[0], arg_b[1] = offset_mm
        self._lib.jk_translation_move(self._addr, self._a[0], self._a[1], float(margin_mm),
                                      self._a[3])
        return out_b[0], out_b[1]

    def fd_jacobian(self, start: Pose, move: Vec2, x_pred: Pose,
                    steps: tuple[float, float, float, float]) -> list[list[float]]:
        """``JointKinematics.fd_jacobian``, compiled."""
        pose_b, move_b, pred_b, steps_b, jac_b = (self._bufs[0], self._bufs[1],
                                                  self._bufs[2], self._bufs[4], self._bufs[5])
        pose_b[:] = start
        move_b[0], move_b[1] = move
        pred_b[:] = x_pred
        steps_b[:] = steps
        self._lib.jk_fd_jacobian(self._addr, self._a[0], self._a[1], self._a[2], self._a[4],
                                 self._a[5])
        flat = jac_b[:]
        return [flat[0:4], flat[4:8], flat[8:12], flat[12:16]]


@functools.lru_cache(maxsize=64)
def kinematics(clearance_mm: float, lever_mm: float, top_lever_mm: float,
               friction: float = 0.0, saturation_mm: float = 0.0) -> JointKinematics:
    """The joint model (compiled where built, else the Python reference); one instance per
    joint (cached: the environment asks for it every step)."""
    cls = CompiledKinematics if available() else JointKinematics
    return cls(clearance_mm, lever_mm, top_lever_mm, friction, saturation_mm)


__all__ = ["CompiledKinematics", "available", "kinematics", "library_path", "sources_digest"]
