"""Atomic, strict file writing for every output of the package (nothing half-written)."""

from __future__ import annotations

import importlib.resources
import json
import math
from pathlib import Path


def json_safe(obj):
    """Replace non-finite floats by None so the file is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def write_json(path, data, indent: int = 2) -> Path:
    """Write ``data`` as strict JSON (non-finite floats as null), atomically."""
    return write_text(path, json.dumps(json_safe(data), indent=indent, allow_nan=False) + "\n")


def shipped(*parts: str) -> Path:
    """The path of a file or folder shipped inside the package (``lmpcil/data/...``): the track
    and the demonstrations, read with :mod:`importlib.resources`, so an installed wheel finds
    them as an editable checkout does (the repository's top-level ``data`` links to them)."""
    return Path(str(importlib.resources.files("lmpcil").joinpath("data", *parts)))
