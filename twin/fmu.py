"""Load, validate and drive FMI 2.0 / 3.0 co-simulation FMUs (one interface over FMPy).

``CoSimFMU`` wraps FMPy's ``FMU2Slave`` / ``FMU3Slave``: it checks the archive once, extracts
it once (every episode reuses the extraction; ``reset()`` and FMU-state restore never touch the
zip) and turns every non-OK FMI status into a typed :class:`FMUCallError`.

Per-step calls (``do_step``, ``read``, ``write``) go straight to the FMU's C functions through
ctypes with value-reference and value arrays built once (:class:`RealRefs`): the master calls
them every communication step, so their Python overhead is kept to about a microsecond. Life-cycle
calls go through FMPy.

Messages the FMU logs are forwarded to the ``twin.fmu`` logger, and the most recent warning or
error is quoted in the next :class:`FMUCallError`.

Extraction folders live in the temp dir as ``bolttwin-fmu-<pid>-<pidns>-<model>-<random>``;
``close()`` removes them, but a process killed with SIGKILL cannot, so the first ``CoSimFMU``
of every process removes those of processes that no longer run
(:func:`sweep_stale_extractions`; only this user's, only in this PID namespace).
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import os
import re
import shutil
import struct
import tempfile
import weakref
import zipfile
import zlib
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

import fmpy
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

_log = logging.getLogger(__name__)

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_LOG_LEVELS = {0: logging.DEBUG, 1: logging.WARNING, 2: logging.WARNING}

#: Types that hold a double, by FMI version naming.
REAL_TYPES = frozenset({"Real", "Float64"})
_INTEGER_TYPES = frozenset({"Integer", "Int32"})

# Life-cycle phases of one CoSimFMU (what the master may call next).
NOT_INSTANTIATED = "not instantiated"
INSTANTIATED = "instantiated"
STEPPING = "stepping"
TERMINATED = "terminated"


# ------------------------------------------------------------------------------ exceptions


class FMUError(Exception):
    """Base class of every error raised by the FMU layer."""


class FMUFileError(FMUError):
    """The FMU file cannot be used: missing, corrupt, wrong kind, no binary for this platform."""

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.path, self.reason)


class FMUVariableError(FMUFileError):
    """A variable the caller maps is missing from the FMU or has the wrong causality or type."""


class FMUCallError(FMUError):
    """An FMI function returned a status worse than Warning.

    ``fmu`` is the instance name, ``function`` the FMI function (e.g. ``"fmi2DoStep"``) and
    ``status`` the raw status code. The master fills in ``component`` and ``time`` when the call
    happened inside a co-simulation step.
    """

    def __init__(self, fmu: str, function: str, status: int, detail: str = ""):
        self.fmu = fmu
        self.function = function
        self.status = status
        self.detail = detail
        self.component: str | None = None
        self.time: float | None = None
        super().__init__(fmu, function, status, detail)

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status] if 0 <= self.status < len(STATUS_NAMES) else (
            f"status {self.status}")

    def __str__(self) -> str:
        who = self.fmu if self.component in (None, self.fmu) else f"{self.component} ({self.fmu})"
        text = f"{who}: {self.function} returned {self.status_name}"
        if self.time is not None:
            text += f" at t = {self.time:.9g} s"
        # FMUs often start their message with the function name; do not say it twice.
        detail = self.detail.removeprefix(f"{self.function}: ")
        return f"{text}: {detail}" if detail else text


class FMUDiscard(FMUCallError):
    """Status Discard: the step was not (fully) taken; the instance is still usable."""


class FMUCallFailed(FMUCallError):
    """Status Error (or an unknown status): reset or free the instance."""


class FMUFatal(FMUCallError):
    """Status Fatal: the FMU's memory may be corrupt; only free it."""


def call_error(fmu: str, function: str, status: int, detail: str = "") -> FMUCallError:
    """The :class:`FMUCallError` subclass that matches ``status``."""
    cls = {2: FMUDiscard, 4: FMUFatal}.get(status, FMUCallFailed)
    return cls(fmu, function, status, detail)


# ------------------------------------------------------------------------------ small types


class Variable(NamedTuple):
    """One model variable: value reference, causality and FMI type name."""

    value_reference: int
    causality: str
    type: str


class RealRefs:
    """Real (Float64) variables resolved once: value references plus a value buffer.

    Built by :meth:`CoSimFMU.refs`; :meth:`CoSimFMU.read` fills ``values`` and
    :meth:`CoSimFMU.write` sends it, with no allocation per call.
    """

    __slots__ = ("n", "names", "values", "vrs")

    def __init__(self, names: Sequence[str], vrs: Sequence[int]):
        self.names = tuple(names)
        self.n = len(self.names)
        self.vrs = (ctypes.c_uint * self.n)(*vrs)
        self.values = (ctypes.c_double * self.n)()

    def __repr__(self) -> str:
        return f"RealRefs({', '.join(self.names)})"


@dataclass(eq=False)
class FMUState:
    """An FMU state taken by :meth:`CoSimFMU.get_state` (valid until freed or the FMU is)."""

    handle: ctypes.c_void_p
    phase: str
    """Life-cycle phase when taken; ``set_state`` brings it back along with the state."""


# ------------------------------------------------------------------------------ logging bridge


class _LogSink:
    """The last messages one instance logged (the detail for the next FMUCallError)."""

    __slots__ = ("__weakref__", "messages")

    def __init__(self) -> None:
        self.messages: deque[tuple[int, str]] = deque(maxlen=32)

    def add(self, status: int, text: str) -> None:
        self.messages.append((status, text))

    def take_detail(self) -> str:
        """Newest warning/error text, then forget all, so a later error never quotes it."""
        detail = next((text for status, text in reversed(self.messages) if status >= 1), "")
        self.messages.clear()
        return detail


_SINKS: weakref.WeakValueDictionary[int, _LogSink] = weakref.WeakValueDictionary()
_TOKENS = itertools.count(1)


def _emit(sink: _LogSink | None, name: str, status: int, category: str, text: str) -> None:
    if sink is not None:
        sink.add(status, text)
    _log.log(_LOG_LEVELS.get(status, logging.ERROR), "%s [%s] %s: %s", name,
             STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else status, category, text)


def _decode(raw: bytes | None) -> str:
    return raw.decode("utf-8", "replace") if raw else ""


def _fmi2_logger(env: int | None, name: bytes | None, status: int, category: bytes | None,
                 message: bytes | None) -> None:
    _emit(_SINKS.get(env or 0), _decode(name), status, _decode(category), _decode(message))


# FMI 2.0 loggers are variadic; FMPy's native proxy formats the message and forwards it to
# ONE global Python target. We make that target _fmi2_logger and route by the environment
# token, so each instance still gets its own messages (FMPy's own default callbacks then also
# land in the `twin.fmu` logger instead of stdout).
_FMI2_LOGGER = fmi2CallbackLoggerTYPE(_fmi2_logger)
# Memory callbacks point at libc directly: no Python thunk per allocation.
_FMI2_CALLOC = ctypes.cast(fmpy.calloc, fmi2CallbackAllocateMemoryTYPE)
_FMI2_FREE = ctypes.cast(fmpy.free, fmi2CallbackFreeMemoryTYPE)


def _fmi2_callbacks(token: int) -> fmi2CallbackFunctions:
    from fmpy.logging import addLoggerProxy

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _FMI2_LOGGER
    callbacks.allocateMemory = _FMI2_CALLOC
    callbacks.freeMemory = _FMI2_FREE
    callbacks.componentEnvironment = token
    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks


# ------------------------------------------------------------------------------ file checks


def elf_cut_short(path: Path) -> str:
    """Why a 64-bit little-endian ELF shared library is cut short (its headers or segments
    reach past its end), or "". Loading such a file maps pages that do not exist, and the
    first touch kills the process with SIGBUS, where a plain load error could be said; a
    file that is not such an ELF is left to the loader (which says so itself)."""
    try:
        with path.open("rb") as f:
            head = f.read(64)
            size = path.stat().st_size
            if len(head) < 64 or head[:4] != b"\x7fELF" or head[4:6] != b"\x02\x01":
                return ""
            phoff, shoff = struct.unpack_from("<QQ", head, 32)
            phentsize, phnum, shentsize, shnum = struct.unpack_from("<HHHH", head, 54)
            ends = [phoff + phentsize * phnum, shoff + shentsize * shnum]
            f.seek(phoff)
            table = f.read(phentsize * phnum)
    except OSError:
        return ""
    for k in range(len(table) // 56 if phentsize == 56 else 0):  # p_offset + p_filesz
        offset, _, _, filesz = struct.unpack_from("<QQQQ", table, k * 56 + 8)
        ends.append(offset + filesz)
    need = max(ends)
    return "" if need <= size else (f"{path.name} is cut short: its ELF headers reach byte "
                                    f"{need}, the file has {size} (a damaged or partly copied "
                                    "FMU: build or copy it again)")


def _binary_member(fmi_version: str, model_identifier: str) -> str:
    platform = fmpy.platform if fmi_version == "2.0" else fmpy.platform_tuple
    return f"binaries/{platform}/{model_identifier}{fmpy.sharedLibraryExtension}"


def _inspect(path: Path) -> Any:
    """Read and check the model description; raise FMUFileError naming the reason."""
    if not path.exists():
        raise FMUFileError(path, "file not found")
    if path.is_dir():
        raise FMUFileError(path, "is a directory, expected an .fmu (zip) file")
    if not path.is_file():  # a device or FIFO: zipfile would read it forever
        raise FMUFileError(path, "not a regular file, expected an .fmu (zip) file")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            broken = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise FMUFileError(path, f"not a valid zip archive ({exc})") from None
    except zlib.error as exc:  # testzip() lets a broken deflate stream through
        raise FMUFileError(path, f"corrupt zip archive ({exc})") from None
    if broken is not None:
        raise FMUFileError(path, f"corrupt zip archive (bad CRC in {broken})")
    if "modelDescription.xml" not in names:
        raise FMUFileError(path, "no modelDescription.xml in the archive")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # lxml / FMPy raise many types; the reason is what matters
        raise FMUFileError(path, f"cannot read modelDescription.xml ({exc})") from None

    if md.fmiVersion not in ("2.0", "3.0"):
        raise FMUFileError(path, f"unsupported FMI version {md.fmiVersion} "
                                 "(expected 2.0 or 3.0)")
    if md.coSimulation is None:
        kinds = "only Model Exchange" if md.modelExchange is not None else "no CoSimulation"
        raise FMUFileError(path, f"not a co-simulation FMU ({kinds})")
    member = _binary_member(md.fmiVersion, md.coSimulation.modelIdentifier)
    if member not in names:
        found = sorted({n.split("/")[1] for n in names
                        if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]})
        platform = member.split("/")[1]
        raise FMUFileError(path, f"no binary for platform {platform} (expected {member}; "
                                 f"binaries for: {', '.join(found) or 'none'})")
    return md


# ------------------------------------------------------------------------------ extraction

#: Start of an extraction folder's name in the temp dir (then ``<pid>-<pidns>-``).
EXTRACT_PREFIX = "bolttwin-fmu-"
_EXTRACT_NAME = re.compile(re.escape(EXTRACT_PREFIX) + r"(\d+)-(\d+)-.+")
_swept = False


def _pid_namespace() -> int:
    """Inode of this process's PID namespace (0 where there is no /proc): a PID is only
    meaningful inside its namespace, e.g. in containers that share a temp dir."""
    try:
        return os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        return 0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: it runs, as another user; anything else: assume it runs
        return True
    return True


def extraction_prefix(model_identifier: str) -> str:
    """Name prefix of this process's extraction folders for one model."""
    return f"{EXTRACT_PREFIX}{os.getpid()}-{_pid_namespace()}-{model_identifier}-"


def sweep_stale_extractions(temp_dir: str | Path | None = None) -> list[Path]:
    """Remove extraction folders left by processes that no longer run (``kill -9``).

    Only folders named ``bolttwin-fmu-<pid>-<pidns>-...`` in ``temp_dir`` (default: the
    temp dir), owned by this user, of this PID namespace and of a PID that is not running
    are removed; symbolic links, other names and live processes' folders are never
    touched. Returns the removed folders.
    """
    root = Path(temp_dir if temp_dir is not None else tempfile.gettempdir())
    namespace, uid, removed = _pid_namespace(), os.getuid(), []
    try:
        entries = list(os.scandir(root))
    except OSError:
        return removed
    for entry in entries:
        match = _EXTRACT_NAME.fullmatch(entry.name)
        if match is None or int(match.group(2)) != namespace:
            continue
        pid = int(match.group(1))
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if (not entry.is_dir(follow_symlinks=False) or info.st_uid != uid
                or pid == os.getpid() or _pid_alive(pid)):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)  # another sweeper may be at it too
        removed.append(Path(entry.path))
    if removed:
        _log.info("removed %d FMU extraction folder(s) of ended processes in %s",
                  len(removed), root)
    return removed


def _sweep_once() -> None:
    global _swept
    if not _swept:
        _swept = True
        sweep_stale_extractions()


# ------------------------------------------------------------------------------ the FMU


class CoSimFMU:
    """One FMI 2.0 / 3.0 co-simulation FMU: checked and extracted once, instantiated on demand.

    Life cycle: ``instantiate()`` -> ``setup(start_time, parameters)`` -> ``do_step`` ... ->
    ``terminate()`` -> ``free()``; ``reset()`` goes back to just after ``instantiate()``.
    ``close()`` (or leaving a ``with`` block) frees everything including the extraction.
    """

    def __init__(self, path: str | Path, instance_name: str | None = None,
                 unzip_dir: str | Path | None = None):
        self.path = Path(path)
        md = _inspect(self.path)
        self.model_description = md
        self.fmi_version: str = md.fmiVersion
        cs = md.coSimulation
        self.model_identifier: str = cs.modelIdentifier
        self.instance_name = instance_name or self.model_identifier
        self.can_get_and_set_state = bool(cs.canGetAndSetFMUstate)
        self.variables: dict[str, Variable] = {
            v.name: Variable(int(v.valueReference), v.causality, v.type)
            for v in md.modelVariables}

        if unzip_dir is None:
            _sweep_once()  # the first extraction of a process cleans up after killed ones
            self.unzip_dir = Path(tempfile.mkdtemp(prefix=extraction_prefix(
                self.model_identifier)))
            self._remove_dir = weakref.finalize(self, shutil.rmtree, self.unzip_dir, True)
        else:
            self.unzip_dir = Path(unzip_dir)
            self.unzip_dir.mkdir(parents=True, exist_ok=True)
            self._remove_dir = None
        try:
            fmpy.extract(str(self.path), str(self.unzip_dir))
        except Exception as exc:
            self._cleanup_dir()
            raise FMUFileError(self.path, f"cannot extract ({exc})") from None

        self.phase = NOT_INSTANTIATED
        self._slave: FMU2Slave | FMU3Slave | None = None
        self._live: list[int | None] = [None]  # instance pointer, shared with the fast path
        self._sink = _LogSink()
        self._token = next(_TOKENS)
        _SINKS[self._token] = self._sink
        self._refs_cache: dict[tuple[str, ...], RealRefs] = {}
        self._broken = False  # an Error/Fatal status was returned (see _note_failure)
        self._pythonfmu = (md.generationTool or "").startswith("PythonFMU")
        self._logging_on = False
        self._poisoned = False  # see _note_failure

    def __repr__(self) -> str:
        return (f"CoSimFMU({self.instance_name!r}, FMI {self.fmi_version}, {self.phase}, "
                f"{self.path})")

    def __enter__(self) -> CoSimFMU:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -------------------------------------------------------------- variables

    def require_variable(self, name: str, causality: str | tuple[str, ...] | None = None,
                         type: str | None = None) -> Variable:
        """The variable ``name``; FMUVariableError if it is missing or of the wrong kind.

        ``type="Real"`` and ``"Float64"`` are the same (FMI 2.0 vs 3.0 naming).
        """
        var = self.variables.get(name)
        wanted = (causality,) if isinstance(causality, str) else causality
        if var is None:
            similar = sorted(n for n, v in self.variables.items()
                             if wanted is None or v.causality in wanted)
            kind = f"{'/'.join(wanted)} " if wanted else ""
            raise FMUVariableError(self.path, f"{self.instance_name} has no variable {name!r} "
                                              f"({kind}variables: {', '.join(similar) or 'none'})")
        if wanted is not None and var.causality not in wanted:
            raise FMUVariableError(self.path, f"variable {name!r} of {self.instance_name} has "
                                              f"causality {var.causality!r}, expected "
                                              f"{' or '.join(map(repr, wanted))}")
        if type is not None and not _same_type(var.type, type):
            raise FMUVariableError(self.path, f"variable {name!r} of {self.instance_name} has "
                                              f"type {var.type}, expected {type}")
        return var

    def refs(self, names: Sequence[str]) -> RealRefs:
        """Resolve Real variables once for the fast :meth:`read` / :meth:`write` path."""
        if isinstance(names, str):
            names = (names,)
        vrs = [self.require_variable(n, type="Real").value_reference for n in names]
        return RealRefs(names, vrs)

    def _resolve(self, names: Sequence[str] | RealRefs) -> RealRefs:
        if isinstance(names, RealRefs):
            return names
        key = (names,) if isinstance(names, str) else tuple(names)
        refs = self._refs_cache.get(key)
        if refs is None:
            refs = self._refs_cache[key] = self.refs(key)
        return refs

    # -------------------------------------------------------------- life cycle

    @property
    def instantiated(self) -> bool:
        return self._slave is not None

    @property
    def log_messages(self) -> list[tuple[int, str]]:
        """Recent (status, text) messages the FMU logged (cleared by each FMUCallError)."""
        return list(self._sink.messages)

    def instantiate(self, logging_on: bool | None = None) -> None:
        """Load the binary and create the instance (reusing the extracted files).

        ``logging_on`` None: on for FMUs that PythonFMU generated (it tells only a logging
        instance why the model raised, so the error would say just "Fatal"; they log
        nothing else while all goes well), off for the others (a vendor's FMU may log
        every step at debug level)."""
        if self._slave is not None:
            raise FMUError(f"{self.instance_name}: already instantiated")
        if not self.unzip_dir.is_dir():
            raise FMUError(f"{self.instance_name}: closed (the extracted files are gone)")
        if logging_on is None:
            logging_on = self._pythonfmu
        self._logging_on = logging_on
        kwargs = dict(guid=self.model_description.guid, unzipDirectory=str(self.unzip_dir),
                      modelIdentifier=self.model_identifier, instanceName=self.instance_name)
        v2 = self.fmi_version == "2.0"
        # the platform binary and any library it loads from its resources (the bolt FMU's
        # compiled contact law): one cut short would end the process with SIGBUS
        for library in [self.unzip_dir / _binary_member(self.fmi_version,
                                                        self.model_identifier),
                        *sorted((self.unzip_dir / "resources").rglob("*.so"))]:
            short = elf_cut_short(library)
            if short:
                where = library.relative_to(self.unzip_dir).parent.as_posix()
                raise FMUFileError(self.path, f"cannot load the binary ({where}/{short})")
        cwd = os.getcwd()
        try:
            slave = FMU2Slave(**kwargs) if v2 else FMU3Slave(**kwargs)
        except Exception as exc:
            raise FMUFileError(self.path, f"cannot load the binary ({exc})") from None
        finally:
            # FMPy changes into the binary's folder to load it and, when the load fails,
            # stays there (a folder removed with the extraction): every relative path the
            # command used afterwards (a run folder to clean up, an output) went astray
            os.chdir(cwd)
        try:
            if v2:
                self._callbacks = _fmi2_callbacks(self._token)
                slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
            else:
                slave.instantiate(loggingOn=logging_on, logMessage=self._fmi3_logger())
        except Exception:  # FMPy raises a bare Exception when the FMU returns NULL
            slave.freeLibrary()
            function = "fmi2Instantiate" if v2 else "fmi3InstantiateCoSimulation"
            raise call_error(self.instance_name, function, 3, self._sink.take_detail()) from None
        self._slave = slave
        self._live = [slave.component]
        self._bind_fast_path()
        self.phase = INSTANTIATED

    def setup(self, start_time: float = 0.0, parameters: Mapping[str, float] | None = None,
              stop_time: float | None = None, tolerance: float | None = None) -> None:
        """Set parameters / start values, then enter and exit initialisation mode."""
        if self._poisoned:
            self._not_instantiated()
        if self.phase != INSTANTIATED:
            raise FMUError(f"{self.instance_name}: setup() needs a freshly instantiated or reset "
                           f"FMU, not one that is {self.phase}")
        slave = self._slave
        assert slave is not None
        start_values = self._start_values(parameters or {})  # check names before any FMI call
        with self._guard():
            if self.fmi_version == "2.0":
                slave.setupExperiment(tolerance=tolerance, startTime=start_time,
                                      stopTime=stop_time)
                self._apply_start_values(start_values)
                slave.enterInitializationMode()
            else:
                self._apply_start_values(start_values)
                slave.enterInitializationMode(tolerance=tolerance, startTime=start_time,
                                              stopTime=stop_time)
            slave.exitInitializationMode()
        self.phase = STEPPING

    def _start_values(self, values: Mapping[str, float]) -> dict[str, tuple[list[int], list]]:
        """Value references and values grouped by kind ("real", "int", "bool")."""
        by_kind: dict[str, tuple[list[int], list]] = {}
        for name, value in values.items():
            var = self.require_variable(name, causality=("parameter", "input"))
            if var.type in REAL_TYPES:
                kind, value = "real", float(value)
            elif var.type in _INTEGER_TYPES:
                kind, value = "int", int(value)
            elif var.type == "Boolean":
                kind, value = "bool", bool(value)
            else:
                raise FMUVariableError(self.path, f"variable {name!r} has type {var.type}; "
                                                  "setup() sets Real, Integer and Boolean only")
            vrs, vals = by_kind.setdefault(kind, ([], []))
            vrs.append(var.value_reference)
            vals.append(value)
        return by_kind

    def _apply_start_values(self, by_kind: dict[str, tuple[list[int], list]]) -> None:
        slave = self._slave
        assert slave is not None
        v2 = self.fmi_version == "2.0"
        setters = {"real": slave.setReal if v2 else slave.setFloat64,
                   "int": slave.setInteger if v2 else slave.setInt32,
                   "bool": slave.setBoolean}
        for kind, (vrs, vals) in by_kind.items():
            setters[kind](vrs, vals)

    def terminate(self) -> None:
        """End the simulation (no-op unless stepping, or after an Error/Fatal status)."""
        if self.phase != STEPPING or self._broken:
            self.phase = TERMINATED if self.phase == STEPPING else self.phase
            return
        assert self._slave is not None
        with self._guard():
            self._slave.terminate()
        self.phase = TERMINATED

    def reset(self) -> None:
        """Back to the state right after ``instantiate()``; call ``setup()`` next."""
        if self._slave is None:
            raise FMUError(f"{self.instance_name}: not instantiated")
        if self._poisoned:  # a new instance instead (see _note_failure)
            self.free()
            self.instantiate(self._logging_on)
            return
        with self._guard():
            self._slave.reset()
        self._broken = False
        self.phase = INSTANTIATED

    def free(self) -> None:
        """Free the instance and unload the binary; safe to call twice."""
        slave, self._slave = self._slave, None
        self._unbind_fast_path()
        self._live[0] = None
        self._live = [None]
        self.phase = NOT_INSTANTIATED
        poisoned, self._poisoned, self._broken = self._poisoned, False, False
        if slave is not None and not poisoned:
            slave.freeInstance()  # void in FMI; also unloads the library

    def close(self) -> None:
        """Terminate, free and delete the extraction (if this object made it)."""
        try:
            self.terminate()
        finally:
            self.free()
            self._cleanup_dir()

    def _cleanup_dir(self) -> None:
        if self._remove_dir is not None:
            self._remove_dir()

    # -------------------------------------------------------------- values (general path)

    def get_real(self, names: Sequence[str] | RealRefs) -> list[float]:
        """Current values of Real variables (names are resolved once and cached)."""
        return list(self.read(self._resolve(names)))

    def set_real(self, names: Sequence[str] | RealRefs, values: Sequence[float]) -> None:
        """Set Real variables (inputs, or parameters before initialisation ends)."""
        self.write(self._resolve(names), values)

    # -------------------------------------------------------------- fast path

    # These class-level versions only run while no instance exists; instantiate() shadows them
    # with per-instance bound methods that call the C functions directly.

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` by ``h``."""
        self._not_instantiated()

    def read(self, refs: RealRefs) -> ctypes.Array[ctypes.c_double]:
        """Fill and return ``refs.values`` (no allocation; copy it to keep the values)."""
        self._not_instantiated()

    def write(self, refs: RealRefs, values: Sequence[float] | None = None) -> None:
        """Send ``values`` (or what is already in ``refs.values``) to the FMU."""
        self._not_instantiated()

    @property
    def terminate_requested(self) -> bool:
        """FMI 3.0: the last ``do_step`` asked to end the simulation (always False for 2.0)."""
        return self.fmi_version == "3.0" and bool(self._terminate_flag.value)

    def _not_instantiated(self) -> NoReturn:
        if self._poisoned:
            raise FMUError(f"{self.instance_name}: returned Fatal, after which this PythonFMU "
                           "instance cannot be called again; call reset() for a new one")
        raise FMUError(f"{self.instance_name}: not instantiated (call instantiate() first)")

    def _bind_fast_path(self) -> None:
        dll = self._slave.dll
        c_void_p, c_double, c_size_t = ctypes.c_void_p, ctypes.c_double, ctypes.c_size_t
        p_uint, p_double = ctypes.POINTER(ctypes.c_uint), ctypes.POINTER(c_double)
        # dll[name] makes a fresh function object, so FMPy's own argtypes stay untouched.
        if self.fmi_version == "2.0":
            do_step = _c_function(dll, "fmi2DoStep", c_void_p, c_double, c_double, ctypes.c_int)
            get = _c_function(dll, "fmi2GetReal", c_void_p, p_uint, c_size_t, p_double)
            put = _c_function(dll, "fmi2SetReal", c_void_p, p_uint, c_size_t, p_double)
            self.do_step = self._make_do_step2(do_step)
            self.read = self._make_read(get, "fmi2GetReal", v3=False)
            self.write = self._make_write(put, "fmi2SetReal", v3=False)
        else:
            p_bool = ctypes.POINTER(ctypes.c_bool)
            do_step = _c_function(dll, "fmi3DoStep", c_void_p, c_double, c_double, ctypes.c_bool,
                                  p_bool, p_bool, p_bool, p_double)
            get = _c_function(dll, "fmi3GetFloat64", c_void_p, p_uint, c_size_t, p_double,
                              c_size_t)
            put = _c_function(dll, "fmi3SetFloat64", c_void_p, p_uint, c_size_t, p_double,
                              c_size_t)
            self.do_step = self._make_do_step3(do_step)
            self.read = self._make_read(get, "fmi3GetFloat64", v3=True)
            self.write = self._make_write(put, "fmi3SetFloat64", v3=True)

    def _unbind_fast_path(self) -> None:
        for name in ("do_step", "read", "write"):
            self.__dict__.pop(name, None)

    # Closures keep each per-step call to one Python frame plus the ctypes call. They read the
    # instance pointer from a shared cell that free() empties, so a stale reference to them
    # raises FMUError instead of calling into an unloaded library.

    def _make_do_step2(self, c_do_step: Any) -> Any:
        live, fail = self._live, self._fail

        def do_step(t: float, h: float) -> None:
            comp = live[0]
            if comp is None:
                self._not_instantiated()
            # noSetFMUStatePriorToCurrentPoint = False: the master may restore older snapshots.
            status = c_do_step(comp, t, h, 0)
            if status > 1:  # Warning still means the step was taken
                fail("fmi2DoStep", status)

        return do_step

    def _make_do_step3(self, c_do_step: Any) -> Any:
        live, fail = self._live, self._fail
        flags = [ctypes.c_bool() for _ in range(3)]
        self._terminate_flag = flags[1]
        event, term, early = (ctypes.pointer(f) for f in flags)
        last = ctypes.pointer(ctypes.c_double())

        def do_step(t: float, h: float) -> None:
            comp = live[0]
            if comp is None:
                self._not_instantiated()
            status = c_do_step(comp, t, h, False, event, term, early, last)
            if status > 1:
                fail("fmi3DoStep", status)

        return do_step

    def _make_read(self, c_get: Any, function: str, v3: bool) -> Any:
        live, fail = self._live, self._fail

        def read(refs: RealRefs) -> ctypes.Array[ctypes.c_double]:
            comp = live[0]
            if comp is None:
                self._not_instantiated()
            if v3:
                status = c_get(comp, refs.vrs, refs.n, refs.values, refs.n)
            else:
                status = c_get(comp, refs.vrs, refs.n, refs.values)
            if status > 1:
                fail(function, status)
            return refs.values

        return read

    def _make_write(self, c_set: Any, function: str, v3: bool) -> Any:
        live, fail = self._live, self._fail

        def write(refs: RealRefs, values: Sequence[float] | None = None) -> None:
            comp = live[0]
            if comp is None:
                self._not_instantiated()
            if values is not None:
                refs.values[:] = values
            if v3:
                status = c_set(comp, refs.vrs, refs.n, refs.values, refs.n)
            else:
                status = c_set(comp, refs.vrs, refs.n, refs.values)
            if status > 1:
                fail(function, status)

        return write

    # -------------------------------------------------------------- FMU state

    def get_state(self) -> FMUState:
        """Snapshot of the complete FMU state (free it with :meth:`free_state`)."""
        slave = self._require_state_support("get_state")
        with self._guard():
            handle = slave.getFMUState()
        return FMUState(handle, self.phase)

    def set_state(self, state: FMUState) -> None:
        """Restore a snapshot taken from this instance (it stays valid for reuse)."""
        slave = self._require_state_support("set_state")
        if not state.handle:
            raise FMUError(f"{self.instance_name}: set_state() got a freed FMU state")
        with self._guard():
            slave.setFMUState(state.handle)
        self._broken = False
        self.phase = state.phase

    def free_state(self, state: FMUState) -> None:
        """Release a snapshot; safe to call twice and after ``free()``."""
        if not state.handle:
            return
        if self._slave is not None:
            with self._guard():
                self._slave.freeFMUState(state.handle)
        state.handle.value = None  # some FMUs do not clear it

    def _require_state_support(self, what: str) -> FMU2Slave | FMU3Slave:
        if not self.can_get_and_set_state:
            raise FMUError(f"{self.instance_name}: {what}() needs canGetAndSetFMUstate, which "
                           "this FMU does not declare")
        if self._slave is None or self._poisoned:
            self._not_instantiated()
        return self._slave

    # -------------------------------------------------------------- error conversion

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """The one place where FMPy's FMICallException becomes a typed FMUCallError."""
        try:
            yield
        except FMICallException as exc:
            self._note_failure(exc.status)
            raise call_error(self.instance_name, exc.function, exc.status,
                             self._sink.take_detail()) from None

    def _fail(self, function: str, status: int) -> None:
        self._note_failure(status)
        raise call_error(self.instance_name, function, status, self._sink.take_detail())

    def _note_failure(self, status: int) -> None:
        # After Error or Fatal, FMI allows only reset/state restore/free: terminate would
        # fail again, so close() skips it (set_state/reset clear the flag).
        if status >= 3:
            self._broken = True
        # PythonFMU answers a model's exception with Fatal after releasing the instance's
        # Python objects, and releases them again on fmi2Reset or fmi2FreeInstance: a
        # double release that crashes the process later. Such an instance is left as it
        # is (a leak) and never called again.
        if status == 4 and self._pythonfmu:
            self._poisoned = True
            self._unbind_fast_path()  # do_step/read/write now raise (_not_instantiated)

    def _fmi3_logger(self) -> Any:
        sink, name = self._sink, self.instance_name

        def log_message(env: int | None, status: int, category: bytes | None,
                        message: bytes | None) -> None:
            _emit(sink, name, status, _decode(category), _decode(message))

        return log_message


def _same_type(actual: str, wanted: str) -> bool:
    return actual == wanted or {actual, wanted} <= REAL_TYPES


def _c_function(dll: ctypes.CDLL, name: str, *argtypes: Any) -> Any:
    func = dll[name]
    func.argtypes = argtypes
    func.restype = ctypes.c_int
    return func
