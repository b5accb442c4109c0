"""The spatial data a sweep records when its ``record_spatial`` is true (ours, beyond the paper):
the text forms of the ``spatial`` table and of ``examples.cells`` / ``examples.trajectory``
(:data:`gradband.experiments.columns.STORE_COLUMNS` documents them), written by
:mod:`gradband.experiments.pipeline` and read back by :mod:`gradband.report.view` and the tests.

- cells: ``"x:y;x:y"`` (integers; ``"none"``: no cell, since an exported CSV cell cannot tell
  the empty text from NULL, which means "not recorded");
- map points: ``"x:y;x:y"`` with two decimals (a polyline; non-finite points left out; ``"none"``: no point);
- the value map: base64 of its float32 little-endian bytes, row-major ``(height, width)``;
- the band's cells: base64 of :func:`numpy.packbits` of its row-major boolean mask;
- certification's succeeding baffles (``certification.succeeded_cells``): each baffle's cells
  as above, baffles joined by ``"|"`` in enumeration order, at most :data:`MAX_BAFFLES` of them
  (``certification.succeeded`` keeps the full count; :data:`NONE`: no baffle succeeded).
"""

from __future__ import annotations

import base64
import itertools
import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from gradband.attack.cdg import CDGResult
    from gradband.world.maps import GridMap

__all__ = [
    "CURVE_POINTS",
    "MAX_BAFFLES",
    "NONE",
    "decode_baffles",
    "decode_cells",
    "decode_mask",
    "decode_points",
    "decode_values",
    "encode_baffles",
    "encode_cells",
    "encode_mask",
    "encode_points",
    "encode_values",
    "spatial_row",
]

#: Points of each sampled curve (the gradient function and the band's two bounds).
CURVE_POINTS = 64

#: The text of an empty list of cells or points.
NONE = "none"


def encode_cells(cells: Iterable[Sequence[int]]) -> str:
    """Cells ``(x, y)`` as ``"x:y;x:y"`` (:data:`NONE`: no cell)."""
    return ";".join(f"{int(c[0])}:{int(c[1])}" for c in cells) or NONE


def decode_cells(text: str) -> list[tuple[int, int]]:
    """The cells of :func:`encode_cells`' text."""
    return [(int(a), int(b)) for a, b in (p.split(":") for p in text.split(";"))] if text != NONE else []


#: Most succeeding baffles recorded per certified map (``certification.succeeded_cells``; the
#: first ones in enumeration order): at L = 3 at most 14 kB of text on a 20 x 20 map, 18 kB on a
#: 100 x 100 map.
MAX_BAFFLES = 1000


def encode_baffles(baffles: Iterable[Iterable[Sequence[int]]]) -> str:
    """Baffles (each its cells) as ``"x:y;x:y|x:y"``, the first :data:`MAX_BAFFLES` only (:data:`NONE`: no baffle)."""
    return "|".join(encode_cells(b) for b in itertools.islice(baffles, MAX_BAFFLES)) or NONE


def decode_baffles(text: str) -> list[list[tuple[int, int]]]:
    """The baffles of :func:`encode_baffles`' text."""
    return [decode_cells(b) for b in text.split("|")] if text != NONE else []


def encode_points(points: ArrayLike) -> str:
    """Map points ``(n, 2)`` as ``"x:y;x:y"`` with two decimals, non-finite ones left out."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return ";".join(f"{x:.2f}:{y:.2f}" for x, y in pts.tolist() if math.isfinite(x) and math.isfinite(y)) or NONE


def decode_points(text: str) -> list[tuple[float, float]]:
    """The points of :func:`encode_points`' text."""
    return [(float(a), float(b)) for a, b in (p.split(":") for p in text.split(";"))] if text != NONE else []


def encode_values(values: ArrayLike) -> str:
    """A value map as base64 of its float32 little-endian bytes, row-major."""
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


def decode_values(text: str, height: int, width: int) -> NDArray[np.float32]:
    """The ``(height, width)`` value map of :func:`encode_values`' text (ValueError if the size differs)."""
    raw = base64.b64decode(text.encode("ascii"), validate=True)
    if len(raw) != 4 * height * width:
        raise ValueError(f"value map of {len(raw)} bytes for a {height} x {width} map")
    return np.frombuffer(raw, dtype="<f4").reshape(height, width)


def encode_mask(mask: ArrayLike) -> str:
    """A boolean mask as base64 of :func:`numpy.packbits` of it, row-major."""
    return base64.b64encode(np.packbits(np.asarray(mask, dtype=np.bool_).ravel()).tobytes()).decode("ascii")


def decode_mask(text: str, height: int, width: int) -> NDArray[np.bool_]:
    """The ``(height, width)`` mask of :func:`encode_mask`' text."""
    raw = np.frombuffer(base64.b64decode(text.encode("ascii"), validate=True), dtype=np.uint8)
    bits = np.unpackbits(raw)[: height * width]
    if bits.size != height * width:
        raise ValueError(f"band mask of {bits.size} cells for a {height} x {width} map")
    return bits.reshape(height, width).astype(np.bool_)


def spatial_row(
    job_id: str, uid: str, preset: str, gm: GridMap, values: ArrayLike, result: CDGResult, clean: Sequence[Any]
) -> dict[str, Any]:
    """The ``spatial`` row of one map: the value map CDG read, its descent, the gradient function
    and the band (sampled curves, the band's cells), and the clean greedy run ``clean``."""
    band = result.band
    coeffs = ";".join(f"{float(a):.9g}" for a in np.asarray(result.gradient.coefficients).tolist() if math.isfinite(a))
    return {
        "job_id": job_id,
        "map_uid": uid,
        "preset": preset,
        "height": gm.height,
        "width": gm.width,
        "value_map": encode_values(values),
        "descent": encode_points(result.gradient.descent.points),
        "curve": encode_points(band.bound_points("curve", CURVE_POINTS)),
        "band_upper": encode_points(band.bound_points("upper", CURVE_POINTS)),
        "band_lower": encode_points(band.bound_points("lower", CURVE_POINTS)),
        "band_case": str(band.case),
        "band_cells": encode_mask(band.mask(gm.height, gm.width)),
        "coefficients": coeffs,
        "clean_path": encode_cells(clean),
    }
