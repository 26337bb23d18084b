"""Build every FMU of the twin into one folder.

    python fmus/build.py --out build/fmus            # all FMUs (and joint_kinematics.so)
    python fmus/build.py --out build/fmus --only ServoXY

``BUILDERS`` maps an FMU name to a function ``build(out_dir) -> path of the .fmu``. C FMUs are
compiled with cmake + gcc against FMPy's bundled FMI headers, in a throw-away build folder
under ``build/`` (never /tmp, so concurrent builds of different checkouts stay apart). The
bolt model's compiled contact law (``twin/contact``, C++) is built the same way into
``build/contact/`` (where the in-process model loads it) and bundled into BoltExudyn; the
environment's compiled joint model (``twin/kinematics_c``, C) into ``build/kinematics/``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

FMUS_DIR = Path(__file__).resolve().parent
REPO_DIR = FMUS_DIR.parent
BUILD_DIR = REPO_DIR / "build"
CONTACT_SOURCES = REPO_DIR / "twin" / "contact"
CONTACT_LIBRARY = BUILD_DIR / "contact" / "bolt_contact.so"
#: The FMI 2.0 skeleton that ServoXY, Faulty and BoltPolicy share; each FMU's ``sources/`` gets
#: a copy, so each rebuilds on its own (their CMakeLists look beside themselves first).
FMI2_SKELETON = (FMUS_DIR / "fmi2_common" / "fmi2_skeleton.c",
                 FMUS_DIR / "fmi2_common" / "fmi2_skeleton.h",
                 FMUS_DIR / "fmi2_common" / "fmi2_fmu.cmake")
KINEMATICS_SOURCES = REPO_DIR / "twin" / "kinematics_c"
KINEMATICS_LIBRARY = BUILD_DIR / "kinematics" / "joint_kinematics.so"

#: Fixed timestamp for the archive members, so rebuilding unchanged sources gives the same zip.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class BuildError(RuntimeError):
    """An FMU could not be built; the message says which step failed and why."""


def fmi_headers_dir() -> Path:
    """FMPy's copy of the FMI 2.0/3.0 C headers."""
    import fmpy  # deferred: only the C builds need it

    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise BuildError(f"FMPy has no FMI headers in {path}")
    return path


def fmi2_platform() -> str:
    """FMI 2.0 binaries folder name for this machine (e.g. ``linux64``)."""
    import fmpy

    if fmpy.platform != "linux64":
        raise BuildError(f"only linux64 builds are set up; this machine is {fmpy.platform}")
    return fmpy.platform


def _run(cmd: Sequence[str], what: str) -> None:
    try:
        proc = subprocess.run(list(cmd), capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise BuildError(f"{what}: {cmd[0]} not found on PATH") from exc
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise BuildError(f"{what} failed (exit {proc.returncode}):\n{tail}")


def write_fmu(fmu_path: Path, files: dict[str, Path]) -> Path:
    """Zip ``{archive name: file}`` into ``fmu_path``, replacing it atomically.

    Readers (tests, other engineers' runs) never see a half-written archive.
    """
    fmu_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{fmu_path.stem}-", suffix=".part",
                                    dir=fmu_path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as zf:
            for arcname, src in sorted(files.items()):
                info = zipfile.ZipInfo(arcname, date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, src.read_bytes())
        os.chmod(tmp_name, 0o644)  # mkstemp makes it private; the FMU is a shared artefact
        os.replace(tmp_name, fmu_path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return fmu_path


def build_cmake_fmu(src_dir: Path, model_identifier: str, out_dir: Path,
                    sources: Sequence[str | Path] = (), fmi3: bool = False) -> Path:
    """Compile a C FMU with cmake and package modelDescription.xml, binary and sources.

    ``sources`` go into the FMU's ``sources/`` under their file names: a ``str`` is a file of
    ``src_dir``, a ``Path`` is taken as it is (the shared ``FMI2_SKELETON``). FMI 2.0 puts the
    binary in ``binaries/linux64/``, FMI 3.0 in ``binaries/x86_64-linux/``.
    """
    import fmpy

    fmi2_platform()  # linux64-only check (FMI 3.0 names the same platform x86_64-linux)
    platform = fmpy.platform_tuple if fmi3 else fmpy.platform
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"cmake-{model_identifier}-", dir=BUILD_DIR) as tmp:
        _run(["cmake", "-S", str(src_dir), "-B", tmp, "-DCMAKE_BUILD_TYPE=Release",
              f"-DFMI_HEADERS_DIR={fmi_headers_dir()}"], f"{model_identifier}: cmake configure")
        _run(["cmake", "--build", tmp, "--parallel", "2"], f"{model_identifier}: cmake build")
        binary = Path(tmp) / "binaries" / f"{model_identifier}.so"
        if not binary.is_file():
            raise BuildError(f"{model_identifier}: cmake did not produce {binary}")
        files = {"modelDescription.xml": src_dir / "modelDescription.xml",
                 f"binaries/{platform}/{model_identifier}.so": binary}
        for source in sources:
            path = source if isinstance(source, Path) else src_dir / source
            files[f"sources/{path.name}"] = path
        return write_fmu(Path(out_dir) / f"{model_identifier}.fmu", files)


def _build_library(sources: Path, target: Path, what: str) -> Path:
    """A ctypes library: ``cmake -S sources``, its ``lib/<target name>`` copied to
    ``target``."""
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"cmake-{what}-", dir=BUILD_DIR) as tmp:
        _run(["cmake", "-S", str(sources), "-B", tmp, "-DCMAKE_BUILD_TYPE=Release"],
             f"{what}: cmake configure")
        _run(["cmake", "--build", tmp, "--parallel", "2"], f"{what}: cmake build")
        built = Path(tmp) / "lib" / target.name
        if not built.is_file():
            raise BuildError(f"{what}: cmake did not produce {built}")
        # Replace atomically: a running process may have the old library mapped.
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(target.name + ".part")
        shutil.copy2(built, part)
        os.replace(part, target)
    return target


def build_contact_library(target: Path = CONTACT_LIBRARY) -> Path:
    """``bolt_contact.so``: the bolt model's contact law and its Jacobian (C++, ctypes)."""
    return _build_library(CONTACT_SOURCES, target, "bolt_contact")


def build_kinematics_library(target: Path = KINEMATICS_LIBRARY) -> Path:
    """``joint_kinematics.so``: the environment's compiled joint model (C, ctypes; not part
    of an FMU: ``twin.compiled_kinematics`` loads it from ``build/kinematics``)."""
    library = _build_library(KINEMATICS_SOURCES, target, "joint_kinematics")
    # The digest of the sources it was built from, which the loader compares (file times
    # survive neither copies nor caches).
    sys.path.insert(0, str(REPO_DIR))
    from twin.compiled_kinematics import sources_digest

    library.with_name(library.name + ".sources").write_text(sources_digest() + "\n")
    return library


def build_servo(out_dir: Path) -> Path:
    """ServoXY: the x-y servo stage (C, FMI 2.0 co-simulation)."""
    return build_cmake_fmu(FMUS_DIR / "servo_xy", "ServoXY", out_dir,
                           sources=("CMakeLists.txt", "servo_xy.c", "servo_xy.h", *FMI2_SKELETON))


def build_vendor_servo(out_dir: Path) -> Path:
    """VendorServo: ServoXY's dynamics behind another vendor's interface (C, FMI 3.0 CS, SI)."""
    return build_cmake_fmu(FMUS_DIR / "vendor_servo_fmi3", "VendorServo", out_dir,
                           sources=("buildDescription.xml", "vendor_servo.c", "vendor_servo.h"),
                           fmi3=True)


def build_faulty(out_dir: Path) -> Path:
    """Faulty: fault injection for the fault-handling tests (C, FMI 2.0 co-simulation)."""
    return build_cmake_fmu(FMUS_DIR / "faulty", "Faulty", out_dir,
                           sources=("CMakeLists.txt", "faulty.c", "faulty.h", *FMI2_SKELETON))


def _optional_builder(path: Path, func_name: str, **kwargs: Callable[[], Path]
                      ) -> Callable[[Path], Path]:
    """Builder defined in another file, imported by path only when it runs; each keyword
    argument is built first (``name=builder``) and passed on as ``name=path``.

    Importing lazily keeps ``--only ServoXY`` working even while that file is broken.
    """
    def build(out_dir: Path) -> Path:
        spec = importlib.util.spec_from_file_location(f"_fmu_builder_{path.parent.name}", path)
        if spec is None or spec.loader is None:
            raise BuildError(f"cannot import {path}")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        func = getattr(module, func_name, None)
        if not callable(func):
            raise BuildError(f"{path} defines no function {func_name}(out_dir)")
        return Path(func(Path(out_dir), **{name: dep() for name, dep in kwargs.items()}))

    build.__doc__ = f"{func_name}() from {path.relative_to(REPO_DIR)}"
    return build


BUILDERS: dict[str, Callable[[Path], Path]] = {"ServoXY": build_servo,
                                               "VendorServo": build_vendor_servo,
                                               "Faulty": build_faulty}

_BOLT_BUILD = FMUS_DIR / "bolt_exudyn" / "build.py"
if _BOLT_BUILD.is_file():
    BUILDERS["BoltExudyn"] = _optional_builder(_BOLT_BUILD, "build_bolt",
                                               contact_library=build_contact_library)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Build the twin's FMUs.")
    parser.add_argument("--out", type=Path, default=BUILD_DIR / "fmus",
                        help="output folder for the .fmu files (default: build/fmus)")
    parser.add_argument("--only", metavar="NAME", action="append",
                        help=f"build only this FMU (repeatable): {', '.join(BUILDERS)}")
    args = parser.parse_args(argv)

    names = args.only or list(BUILDERS)
    unknown = [n for n in names if n not in BUILDERS]
    if unknown:
        parser.error(f"unknown FMU {', '.join(unknown)}; available: {', '.join(BUILDERS)}")

    out_dir = args.out.resolve()
    failed = []
    if not args.only:  # not an FMU, but the environment's fast path: built with them all
        try:
            print(f"joint_kinematics: {build_kinematics_library()}")
        except Exception as exc:
            failed.append("joint_kinematics")
            print(f"joint_kinematics: FAILED: {exc}", file=sys.stderr)
    for name in names:
        try:
            path = BUILDERS[name](out_dir)
        except Exception as exc:  # report every FMU, then fail once at the end
            failed.append(name)
            print(f"{name}: FAILED: {exc}", file=sys.stderr)
            continue
        print(f"{name}: {path}")
    if failed:
        print(f"build.py: {len(failed)} of {len(names)} FMU(s) failed: {', '.join(failed)}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
