"""Build BoltExudyn.fmu with pythonfmu, bundling the model source from ``twin/`` and the
compiled contact law (``bolt_contact.so``, built by ``fmus/build.py``) beside it."""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

from fmpy import platform
from pythonfmu.builder import FmuBuilder

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
MODEL_SOURCES = ("geometry.py", "bolt_model.py")


def _keep_binaries(built: Path, target: Path, keep: str) -> None:
    """``built`` without the binaries of platforms other than ``keep``: pythonfmu ships its
    wrapper for Windows too, but the compiled contact law in the resources is built for
    this platform only, so the FMU must not tell a tool that it runs elsewhere."""
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(target, "w") as dst:
        for info in src.infolist():
            parts = info.filename.split("/")
            if parts[0] == "binaries" and len(parts) > 2 and parts[1] != keep:
                continue
            dst.writestr(info, src.read(info))  # same name, date and compression
    built.unlink()


def build_bolt(out_dir: Path, contact_library: Path) -> Path:
    """Build ``out_dir/BoltExudyn.fmu`` around ``contact_library``; returns its path."""
    out_dir = Path(out_dir).resolve()
    stage = out_dir / "_stage_bolt"
    if stage.exists():
        shutil.rmtree(stage)
    package = stage / "twin"
    package.mkdir(parents=True)
    # Only the model's modules travel (not the env, which needs gymnasium).
    (package / "__init__.py").write_text('"""Bolt model sources bundled by fmus/bolt_exudyn."""\n')
    for name in MODEL_SOURCES:
        shutil.copy2(ROOT / "twin" / name, package / name)
    # twin/bolt_model.py loads the library from its own folder first: the FMU's resources.
    shutil.copy2(contact_library, package / Path(contact_library).name)
    shutil.copy2(HERE / "BoltExudyn.py", stage / "BoltExudyn.py")
    # Build beside the target and rename: a reader never sees a half-written archive.
    part = out_dir / "BoltExudyn.fmu.part"
    built = FmuBuilder.build_FMU(stage / "BoltExudyn.py", dest=stage / "BoltExudyn.fmu",
                                 project_files=[package], canGetAndSetFMUstate=True,
                                 canSerializeFMUstate=True, needsExecutionTool=True)
    _keep_binaries(Path(built), part, platform)
    target = out_dir / "BoltExudyn.fmu"
    os.replace(part, target)
    shutil.rmtree(stage)
    return target
