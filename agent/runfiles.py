"""The files of a run and of an evaluation: atomic writes, the metrics table, the revision.

Every file the project writes for the user (checkpoints, models, priors, configs, metrics,
evaluation parts) goes through ``atomic_write``, so an interrupted job never leaves half a
file where a resume would read it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import subprocess
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` for the block to write; it then replaces ``path``
    (``os.replace``, after an fsync), so readers see the old file or the new one, never
    half. The file is created first, so an unwritable place fails before any work; a
    failed block removes it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.touch()
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: Path, write: Callable[[Path], Any]) -> None:
    """``write(tmp)`` inside ``atomic_path(path)``."""
    with atomic_path(path) as tmp:
        write(tmp)


def save_torch(path: Path, data: Any) -> None:
    """``atomic_write`` of ``torch.save(data)``, through a file object: given a path, torch
    names the archive's records after the file, so the temporary name would end up in the
    bytes and two saves of the same data would differ."""
    import torch  # lazy: this module serves torch-free commands too

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            torch.save(data, f)

    atomic_write(path, write)


def write_bytes(path: Path, data: bytes) -> None:
    """``atomic_write`` of ``data``."""
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def write_text(path: Path, text: str) -> None:
    """``atomic_write`` of UTF-8 text."""
    write_bytes(path, text.encode("utf-8"))


def read_json_object(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``, or {} where there is none (missing, unreadable, not
    an object): for records that only add detail, such as an evaluation's manifest."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def outermost_missing(folder: Path) -> Path | None:
    """The outermost of ``folder`` and its parents that does not exist yet (what a
    ``mkdir(parents=True)`` will create), or None if ``folder`` exists."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    return missing[-1] if missing else None


def remove_made_parents(folder: Path, created: Path | None) -> None:
    """After ``folder`` itself was removed: remove its parents up to ``created`` (the
    outermost one a run made, ``outermost_missing``) while they are empty."""
    if created is None or created == folder:
        return
    for parent in folder.parents:
        try:
            parent.rmdir()  # only an empty one
        except OSError:
            return
        if parent == created:
            return


def git_revision() -> str:
    """``git rev-parse HEAD`` of the project, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def _metric_columns(rows: Sequence[dict[str, float]]) -> list[str]:
    keys = {k for row in rows for k in row} - {"global_step", "wall_s"}
    return ["global_step", "wall_s", *sorted(keys)]


def write_metrics_csv(path: Path, rows: Sequence[dict[str, float]]) -> None:
    """All rows, union of their columns; a value a row lacks is empty; floats as repr."""
    buf = io.StringIO()
    columns = _metric_columns(rows)
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if k not in row else repr(float(row[k])) for k in columns])
    write_text(path, buf.getvalue())


def read_metrics_csv(path: Path) -> list[dict[str, float]]:
    """Rows of ``write_metrics_csv`` (empty cells left out)."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


__all__ = ["atomic_path", "atomic_write", "git_revision", "read_metrics_csv", "save_torch",
           "write_bytes", "write_metrics_csv", "write_text"]
