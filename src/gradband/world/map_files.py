"""Map files: load and save a :class:`~gradband.world.maps.GridMap` as text (``.txt``), JSON,
NumPy (``.npz``) or MovingAI (``.map``, :mod:`gradband.world.movingai`), chosen by suffix.

The text format is :func:`gradband.world.maps.parse_rows`'s; JSON is
``{"format": "gradband-map", "version": 1, "name", "width", "height", "start", "goal", "rows"}``;
``.npz`` holds ``obstacles`` (bool, H x W), ``start`` and ``goal`` (x, y). Every write is atomic.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from gradband.atomic import atomic_write_bytes
from gradband.errors import MapError
from gradband.files import read_map_text
from gradband.world.maps import GridMap, parse_rows, require_solvable

__all__ = ["load_json", "load_map", "load_npz", "load_text", "save_map"]


def load_text(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    return parse_rows(read_map_text(path).splitlines(), source=str(path))


def load_json(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    try:
        doc = json.loads(read_map_text(path))
    except json.JSONDecodeError as exc:
        raise MapError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    if not isinstance(doc, dict):
        raise MapError(f"{path}: expected a JSON object with a 'rows' list")
    if doc.get("format", "gradband-map") != "gradband-map":
        raise MapError(f"{path}: unknown format {doc.get('format')!r}, expected 'gradband-map'")
    rows = doc.get("rows")
    if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
        raise MapError(f"{path}: 'rows' must be a list of strings")
    gm = parse_rows(rows, source=f"{path}: row", first_line=1)
    for key, expect in (("width", gm.width), ("height", gm.height), ("start", list(gm.start)), ("goal", list(gm.goal))):
        if key in doc and doc[key] != expect:
            raise MapError(f"{path}: '{key}' is {doc[key]!r} but the rows give {expect!r}")
    return GridMap(gm.obstacles, gm.start, gm.goal, name=str(doc.get("name") or path.stem))


def load_npz(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    if not path.exists():
        raise MapError(f"{path}: no such file")
    try:
        # Open the file here (not np.load(path)): np.load leaks its handle when the archive is
        # corrupt, and an .npy payload comes back as an ndarray, not a context manager.
        with path.open("rb") as fh:
            data = np.load(fh, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise MapError(f"{path}: holds a single .npy array, not an .npz archive")
            with data:
                missing = [k for k in ("obstacles", "start", "goal") if k not in data.files]
                if missing:
                    raise MapError(f"{path}: missing array(s) {', '.join(missing)}")
                obs, start, goal = data["obstacles"], data["start"], data["goal"]
    except MapError:
        raise
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, TypeError, AttributeError) as exc:
        raise MapError(f"{path}: not a readable .npz file ({exc})") from None
    if obs.dtype != np.bool_:
        raise MapError(f"{path}: 'obstacles' must have dtype bool, got {obs.dtype}")
    if obs.ndim != 2 or 0 in obs.shape:
        raise MapError(f"{path}: 'obstacles' must be a non-empty 2-D array, got shape {obs.shape}")
    for label, arr in (("start", start), ("goal", goal)):
        if arr.shape != (2,) or not np.issubdtype(arr.dtype, np.integer):
            raise MapError(f"{path}: '{label}' must be 2 integers (x, y), got shape {arr.shape} dtype {arr.dtype}")
    try:
        gm = GridMap(obs, (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1])), name=path.stem)
    except MapError as exc:
        raise MapError(f"{path}: {exc}") from None
    require_solvable(gm, str(path))
    return gm


def load_map(path: str | os.PathLike[str], **kwargs: object) -> GridMap:
    """Load a map, choosing the format by suffix (``.txt``, ``.json``, ``.npz``, ``.map``).

    Extra keyword arguments go to the MovingAI loader (start/destination choice).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".txt", ""):
        return load_text(path)
    if suffix == ".json":
        return load_json(path)
    if suffix == ".npz":
        return load_npz(path)
    if suffix == ".map":
        from gradband.world.movingai import load_movingai

        return load_movingai(path, **kwargs)  # type: ignore[arg-type]
    raise MapError(f"{path}: unknown map format {suffix!r} (use .txt, .json, .npz or .map)")


def save_map(gm: GridMap, path: str | os.PathLike[str]) -> Path:
    """Write a map atomically in the format given by the suffix; returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".txt", ""):
        data = gm.to_text().encode()
    elif suffix == ".json":
        doc = {
            "format": "gradband-map",
            "version": 1,
            "name": gm.name,
            "width": gm.width,
            "height": gm.height,
            "start": list(gm.start),
            "goal": list(gm.goal),
            "rows": gm.to_rows(),
        }
        data = (json.dumps(doc, indent=1) + "\n").encode()
    elif suffix == ".npz":
        import io

        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            obstacles=gm.obstacles,
            start=np.asarray(gm.start, dtype=np.int64),
            goal=np.asarray(gm.goal, dtype=np.int64),
        )
        data = buf.getvalue()
    elif suffix == ".map":
        from gradband.world.movingai import to_movingai_text

        data = to_movingai_text(gm).encode()
    else:
        raise MapError(f"{path}: unknown map format {suffix!r} (use .txt, .json, .npz or .map)")
    atomic_write_bytes(path, data)
    return path
