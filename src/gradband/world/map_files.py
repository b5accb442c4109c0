"""Map files: load and save a :class:`~gradband.world.maps.GridMap` as text (``.txt``), JSON,
NumPy (``.npz``) or MovingAI (``.map``, :mod:`gradband.world.movingai`), chosen by suffix.

The text format is :func:`gradband.world.maps.parse_rows`'s; JSON is
``{"format": "gradband-map", "version": 1, "name", "width", "height", "start", "goal", "rows"}``;
``.npz`` holds ``obstacles`` (bool, H x W), ``start`` and ``goal`` (x, y). Every write is atomic.

Every read goes through :mod:`gradband.files`: regular files only (no device, pipe or socket,
never blocking), at most :data:`~gradband.files.MAP_TEXT_LIMIT` bytes of text (``.txt``,
``.json``, ``.map``) or :data:`NPZ_LIMIT` bytes of archive; JSON nested at most
:data:`~gradband.files.JSON_MAX_DEPTH` deep; an ``.npz`` member's shape and dtype are read from
its ``.npy`` header and checked against the map limits before it is decompressed. Every problem
is a one-line :class:`~gradband.errors.MapError` naming the file.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from gradband.atomic import atomic_write_bytes
from gradband.errors import MapError
from gradband.files import MAP_TEXT_LIMIT, MiB, read_file_bytes, read_json, read_map_text
from gradband.world.maps import MAX_SIZE, GridMap, parse_rows, require_solvable

__all__ = ["MAP_TEXT_LIMIT", "NPZ_LIMIT", "load_json", "load_map", "load_npz", "load_text", "save_map"]

#: Cap on an ``.npz`` map file (compressed). An uncompressed archive of a 1024 x 1024 map, the
#: largest legal one, is about 1 MiB; each member's declared shape is checked against the map
#: limits before it is decompressed.
NPZ_LIMIT = 4 * MiB


def load_text(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    return parse_rows(read_map_text(path).splitlines(), source=str(path))


def _shown(value: object) -> str:
    """``repr(value)``, cut to one short line for a message."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."


def _same(value: object, expect: int | list[int]) -> bool:
    """Whether the JSON ``value`` is the integer (or list of integers) ``expect``; booleans are
    not integers here (``true == 1`` in Python)."""
    if isinstance(expect, list):
        return (
            isinstance(value, list)
            and len(value) == len(expect)
            and all(_same(v, e) for v, e in zip(value, expect, strict=True))
        )
    return type(value) is int and value == expect


def load_json(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    doc = read_json(path, limit=MAP_TEXT_LIMIT, error=MapError, what="a map file")
    if not isinstance(doc, dict):
        raise MapError(f"{path}: expected a JSON object with a 'rows' list")
    if doc.get("format", "gradband-map") != "gradband-map":
        raise MapError(f"{path}: unknown format {_shown(doc.get('format'))}, expected 'gradband-map'")
    if "version" in doc and not _same(doc["version"], 1):
        raise MapError(f"{path}: map format version {_shown(doc['version'])} is not supported (expected 1)")
    name = doc.get("name", "")
    if not isinstance(name, str):
        raise MapError(f"{path}: 'name' must be a string, got {type(name).__name__} {_shown(name)}")
    rows = doc.get("rows")
    if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
        raise MapError(f"{path}: 'rows' must be a list of strings")
    gm = parse_rows(rows, source=f"{path}: row", first_line=1)
    for key, expect in (("width", gm.width), ("height", gm.height), ("start", list(gm.start)), ("goal", list(gm.goal))):
        if key in doc and not _same(doc[key], expect):
            raise MapError(f"{path}: '{key}' is {_shown(doc[key])} but the rows give {expect!r}")
    return GridMap(gm.obstacles, gm.start, gm.goal, name=name or path.stem)


_NPY_MAGIC = b"\x93NUMPY"
_NPZ_ARRAYS = ("obstacles", "start", "goal")


def _check_npy_header(path: Path, label: str, shape: tuple[int, ...], dtype: np.dtype) -> None:
    """Refuse an array of ``shape`` and ``dtype`` that cannot be the member ``label`` of a map
    archive, before it is decompressed."""
    if dtype.hasobject:
        raise MapError(f"{path}: not a readable .npz file ('{label}' holds Python objects)")
    if label == "obstacles":
        if dtype != np.bool_:
            raise MapError(f"{path}: 'obstacles' must have dtype bool, got {dtype}")
        if len(shape) != 2 or 0 in shape:
            raise MapError(f"{path}: 'obstacles' must be a non-empty 2-D array, got shape {shape}")
        h, w = shape
        if h > MAX_SIZE or w > MAX_SIZE:
            raise MapError(f"{path}: map size {w} x {h} outside 1..{MAX_SIZE}")
    elif shape != (2,) or not np.issubdtype(dtype, np.integer):
        raise MapError(f"{path}: '{label}' must be 2 integers (x, y), got shape {shape} dtype {dtype}")


def _read_npy_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, label: str, path: Path) -> np.ndarray:
    """The array of one archive member: its .npy header is read and checked first, then exactly
    the bytes the header declares are decompressed (never more than a legal map needs)."""
    with zf.open(info) as fh:
        if fh.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
            raise MapError(f"{path}: not a readable .npz file ('{label}' is not a .npy array)")
        version = tuple(fh.read(2))
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise MapError(f"{path}: not a readable .npz file ('{label}' is .npy version {version})")
        _check_npy_header(path, label, shape, dtype)
        nbytes = math.prod(shape) * dtype.itemsize
        if info.file_size != fh.tell() + nbytes:
            raise MapError(
                f"{path}: not a readable .npz file ('{label}' is {info.file_size} bytes, its header "
                f"declares {fh.tell() + nbytes})"
            )
        raw = fh.read(nbytes)
        if len(raw) != nbytes or fh.read(1):  # the read to the end checks the CRC
            raise MapError(f"{path}: not a readable .npz file ('{label}' is truncated)")
    order = "F" if fortran else "C"
    if dtype == np.bool_:
        return (np.frombuffer(raw, dtype=np.uint8) != 0).reshape(shape, order=order)
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order=order).copy()


def load_npz(path: str | os.PathLike[str]) -> GridMap:
    path = Path(path)
    data = read_file_bytes(path, limit=NPZ_LIMIT, error=MapError, what="an .npz map file")
    if data.startswith(_NPY_MAGIC):
        raise MapError(f"{path}: holds a single .npy array, not an .npz archive")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = {info.filename: info for info in zf.infolist()}
            missing = [k for k in _NPZ_ARRAYS if f"{k}.npy" not in members]
            if missing:
                raise MapError(f"{path}: missing array(s) {', '.join(missing)}")
            obs, start, goal = (_read_npy_member(zf, members[f"{k}.npy"], k, path) for k in _NPZ_ARRAYS)
    except MapError:
        raise
    except (
        ValueError,
        OSError,
        zipfile.BadZipFile,
        zlib.error,
        struct.error,
        EOFError,
        TypeError,
        RuntimeError,
        NotImplementedError,
    ) as exc:  # a corrupted archive: zipfile and zlib raise all of these
        raise MapError(f"{path}: not a readable .npz file ({' '.join(str(exc).split())[:200]})") from None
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
