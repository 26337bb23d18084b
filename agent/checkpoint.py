"""Reading the project's torch files (training checkpoints, trained models, priors) with
one set of checks, so every bad file gets the same kind of message naming it."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch


def read_checkpoint(path: str | Path, what: str, fmt: str, required: Iterable[str],
                    version: int | None = None, missing_hint: str = "") -> dict[str, Any]:
    """The dict saved at ``path`` (``weights_only=True``), checked for its ``format`` tag,
    ``version`` (if given) and ``required`` entries. Otherwise ``ValueError`` naming ``what``
    (e.g. "checkpoint"), the file and the problem; ``missing_hint`` follows "no such file"."""
    path = Path(path)

    def fail(problem: str) -> ValueError:
        return ValueError(f"{what} {str(path)!r}: {problem}")

    if not path.is_file():
        raise fail(f"no such file{missing_hint}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file (pickle, zip, EOF)
        # its first sentence (torch's zip errors go on for a paragraph), whole
        msg = str(exc).splitlines()[0].split(". ")[0][:300] if str(exc) else ""
        raise fail(f"not a readable torch file: cut short, or not written by torch "
                   f"({type(exc).__name__}: {msg})") from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise fail(f"not a {what} (expected format {fmt!r})")
    if version is not None and data.get("version") != version:
        raise fail(f"version {data.get('version')!r}, this code reads {version}")
    missing = set(required) - set(data)
    if missing:
        raise fail(f"missing entries {sorted(missing)}")
    return data
