"""The FMI 2.0 skeleton that ServoXY, Faulty and BoltPolicy share (fmus/fmi2_common/): written
once, shipped in each FMU's sources/, which rebuild on their own (BoltPolicy's rebuild is
tested with the export, tests/agent/test_export.py)."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest

FMUS = Path(__file__).resolve().parents[2] / "fmus"
MODELS = ("servo_xy/servo_xy.c", "faulty/faulty.c", "policy_fmu/policy_fmu.c")
#: A definition of an FMI 2.0 function, e.g. ``FMI2_Export fmi2Status fmi2DoStep(``.
FMI2_DEFINITION = re.compile(r"^FMI2_Export\b[^(;]*\bfmi2\w+\(", re.MULTILINE)


def test_the_fmi2_skeleton_is_written_once() -> None:
    defining = sorted(str(p.relative_to(FMUS)) for p in FMUS.rglob("*.c")
                      if FMI2_DEFINITION.search(p.read_text()))
    assert defining == ["fmi2_common/fmi2_skeleton.c"]
    for model in MODELS:
        text = (FMUS / model).read_text()
        assert '#include "fmi2_skeleton.h"' in text and "const Fmi2Model fmi2_model" in text
    # ... and one build of it: each C FMU's CMakeLists calls fmi2_fmu() (fmi2_fmu.cmake)
    for folder in ("servo_xy", "faulty", "policy_fmu"):
        cmake = (FMUS / folder / "CMakeLists.txt").read_text()
        assert "fmi2_fmu(" in cmake and "add_library" not in cmake
    # The vendor servo stands for a third party's FMU: it must not share our skeleton.
    assert not any("fmi2_skeleton" in p.read_text()
                   for p in (FMUS / "vendor_servo_fmi3").iterdir() if p.is_file())


@pytest.mark.parametrize("route", ["cmake", "source_files"])
@pytest.mark.parametrize(("name", "start_values"), [
    ("ServoXY", {"x_set_mm": 0.3, "y_set_mm": -0.2}),
    ("Faulty", {"u": 2.5}),
])
def test_a_c_fmu_rebuilds_from_its_own_sources(
        name: str, start_values: dict[str, float], route: str, tmp_path: Path,
        fmu_path: Callable[[str], Path],
        assert_rebuilds_from_sources: Callable[[Path, Path, str, dict[str, float]], None]
) -> None:
    assert_rebuilds_from_sources(fmu_path(name), tmp_path / name, route, start_values)
