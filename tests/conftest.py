"""Shared fixtures: the built FMUs in build/fmus/ (built through fmus/build.py when needed)."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest

REPO_DIR = Path(__file__).resolve().parent.parent
FMU_DIR = REPO_DIR / "build" / "fmus"
FMU_SOURCES = REPO_DIR / "fmus"
#: What an FMU is built from, as in the Makefile: the FMU sources and the twin package
#: (BoltExudyn bundles twin/bolt_model.py).
SOURCE_DIRS = (FMU_SOURCES, REPO_DIR / "twin")


def _load_build_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("_fmus_build", FMU_SOURCES / "build.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _newest_source_mtime() -> float:
    return max((p.stat().st_mtime for d in SOURCE_DIRS for p in d.rglob("*")
                if p.is_file() and "__pycache__" not in p.parts), default=0.0)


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
