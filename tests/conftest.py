"""Shared fixtures: the built FMUs in build/fmus/ (built through fmus/build.py when needed)."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest
from filelock import FileLock

REPO_DIR = Path(__file__).resolve().parent.parent
FMU_DIR = REPO_DIR / "build" / "fmus"
FMU_SOURCES = REPO_DIR / "fmus"
#: What an FMU is built from, as in the Makefile: the FMU sources and the twin package
#: (BoltExudyn bundles twin/bolt_model.py).
SOURCE_DIRS = (FMU_SOURCES, REPO_DIR / "twin")
#: The shared FMI 2.0 skeleton of the C FMUs (``fmus/fmi2_common/``).
FMI2_SKELETON_FILES = ("fmi2_skeleton.c", "fmi2_skeleton.h", "fmi2_fmu.cmake")
#: Test modules that share one pytest-xdist process (``make test``: ``--dist loadgroup``):
#: those that start a local Ray (two Ray instances would contend for the two cores), and
#: those that use the session's trained run and policy FMU (built once, not per process).
#: Every other module is a group of its own, so its module fixtures are built once.
SHARED_PROCESS = {"tests/agent/test_train_ray.py": "ray", "tests/agent/test_evaluate.py": "ray",
                  "tests/agent/test_export.py": "policy-fmu",
                  "tests/agent/test_ssp.py": "policy-fmu",
                  "tests/fmus/test_fmi2_skeleton.py": "policy-fmu"}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The pytest-xdist group of every test (see ``SHARED_PROCESS``)."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        module = item.nodeid.split("::")[0]
        group = SHARED_PROCESS.get(module, module)
        item.add_marker(pytest.mark.xdist_group(group))


def _load_build_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("_fmus_build", FMU_SOURCES / "build.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _newest_source_mtime() -> float:
    return max((p.stat().st_mtime for d in SOURCE_DIRS for p in d.rglob("*")
                if p.is_file() and "__pycache__" not in p.parts), default=0.0)


#: How long a test process waits for another's FMU build (a few minutes at most) before
#: it fails with filelock's Timeout instead of waiting on a hung build for ever.
BUILD_LOCK_TIMEOUT_S = 900


@pytest.fixture(scope="session")
def fmu_dir() -> Path:
    """``build/fmus`` with every FMU of ``fmus/build.py`` built.

    An FMU is (re)built when it is missing or older than any file under ``fmus/`` or ``twin/``
    (the Makefile's rule), so tests never run a stale binary. A failed build is remembered,
    not raised here: only the tests that need that FMU fail (see ``fmu_path``).
    """
    build = _load_build_script()
    newest = _newest_source_mtime()
    errors: dict[str, Exception] = {}
    FMU_DIR.mkdir(parents=True, exist_ok=True)
    # pytest-xdist's processes check in turn: the first builds, the others find it built.
    with FileLock(str(FMU_DIR.parent / ".fmus.lock"), timeout=BUILD_LOCK_TIMEOUT_S):
        for name, builder in build.BUILDERS.items():
            target = FMU_DIR / f"{name}.fmu"
            if target.is_file() and target.stat().st_mtime >= newest:
                continue
            try:
                builder(FMU_DIR)
            except Exception as exc:
                errors[name] = exc
    _BUILD_ERRORS.update(errors)
    return FMU_DIR


_BUILD_ERRORS: dict[str, Exception] = {}


@pytest.fixture(scope="session")
def fmu_path(fmu_dir: Path) -> Callable[[str], Path]:
    """``fmu_path("ServoXY")`` -> path of that built FMU (the test fails if it did not build)."""

    def get(name: str) -> Path:
        path = fmu_dir / f"{name}.fmu"
        if name in _BUILD_ERRORS or not path.is_file():
            pytest.fail(f"{name}.fmu is not available: {_BUILD_ERRORS.get(name, 'not built')}")
        return path

    return get


def _rebuild_from_sources(fmu: Path, folder: Path, route: str) -> Path:
    """Unpack the C FMU ``fmu`` into ``folder`` and build its binary anew from ``sources/``
    alone: with the CMakeLists.txt there (``route="cmake"``) or, as a generic FMI tool would,
    by compiling the modelDescription's SourceFiles with cc (``route="source_files"``).
    Returns ``folder``, the unpacked FMU with the rebuilt binary in place of its own."""
    from fmpy import extract, platform, read_model_description

    extract(str(fmu), unzipdir=str(folder))
    md = read_model_description(str(folder))
    identifier = md.coSimulation.modelIdentifier
    binary = folder / "binaries" / platform / f"{identifier}.so"
    binary.unlink()
    headers = _load_build_script().fmi_headers_dir()
    sources = folder / "sources"
    build_dir = folder.parent / f"{folder.name}-build"
    if route == "cmake":
        for cmd in (["cmake", "-S", str(sources), "-B", str(build_dir),
                     f"-DFMI_HEADERS_DIR={headers}"], ["cmake", "--build", str(build_dir)]):
            subprocess.run(cmd, check=True, capture_output=True)
        shutil.copyfile(build_dir / "binaries" / f"{identifier}.so", binary)
    else:
        files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
        subprocess.run(["cc", "-shared", "-fPIC", "-std=c99", "-O2", f"-I{sources}",
                        f"-I{headers}", *(str(sources / name) for name in files), "-o",
                        str(binary), "-lm"], check=True, capture_output=True)
    return folder


def _assert_rebuilds_from_sources(fmu: Path, folder: Path, route: str,
                                  start_values: dict[str, float]) -> None:
    """``fmu``'s sources/ carry the shared FMI 2.0 skeleton as it is in ``fmus/fmi2_common/``
    and list it among the SourceFiles; rebuilt from sources/ alone (``_rebuild_from_sources``),
    the binary simulates exactly as the shipped one (0.2 s, ``start_values`` set)."""
    import numpy as np
    from fmpy import read_model_description, simulate_fmu

    rebuilt = _rebuild_from_sources(fmu, folder, route)
    for name in FMI2_SKELETON_FILES:
        assert (rebuilt / "sources" / name).read_bytes() == \
            (FMU_SOURCES / "fmi2_common" / name).read_bytes()
    md = read_model_description(str(rebuilt))
    source_files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert "fmi2_skeleton.c" in source_files
    assert all((rebuilt / "sources" / name).is_file() for name in source_files)
    kwargs = {"stop_time": 0.2, "step_size": 0.01, "start_values": start_values}
    want = simulate_fmu(str(fmu), **kwargs)
    got = simulate_fmu(str(rebuilt), **kwargs)
    assert got.dtype.names == want.dtype.names
    for name in want.dtype.names:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@pytest.fixture(scope="session")
def assert_rebuilds_from_sources() -> Callable[[Path, Path, str, dict[str, float]], None]:
    """``assert_rebuilds_from_sources(fmu, folder, route, start_values)``: a C FMU on the
    shared skeleton rebuilds from its sources/ alone (``route``: "cmake" or "source_files")."""
    return _assert_rebuilds_from_sources


@pytest.fixture(scope="session")
def servo_fmu_path(fmu_path: Callable[[str], Path]) -> Path:
    return fmu_path("ServoXY")


@pytest.fixture
def one_thread() -> Iterator[None]:
    """Torch on one thread for the test (small nets: threads only add noise), then restored."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def ray_worker_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temp dir of ``local_ray``'s workers (FMU folders they leave can be counted)."""
    return tmp_path_factory.mktemp("ray-workers")


@pytest.fixture(scope="session")
def local_ray(ray_worker_tmp: Path) -> Iterator[ModuleType]:
    """One local Ray for the session (its start takes about 10 s here): the modules that use
    it share one test process (``SHARED_PROCESS``)."""
    ray = pytest.importorskip("ray", reason="Ray is the optional extra bolttwin[ray]")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"TMPDIR": str(ray_worker_tmp)}})
    yield ray
    ray.shutdown()
