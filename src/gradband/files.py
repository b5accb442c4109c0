"""Reading the files users give the toolkit: every failure is one :class:`~gradband.errors.GradbandError`
line that names the file (the CLI prints it and exits with status 2).

A user's file (a map, a checkpoint's metadata or weights) is read by :func:`read_file_bytes`:

- it is opened as a regular file only. Directories, devices (``/dev/zero``), named pipes and
  sockets are refused without reading from them and without blocking (the file is classified
  with ``stat`` and opened with ``O_NONBLOCK``, then checked again with ``fstat``); a symbolic
  link is followed only to a regular file;
- it is read up to a size cap the caller gives (``limit``): a larger file is refused, with its
  size and the cap, before anything is read, and a file that grows while it is read is refused
  once it passes the cap, so no file makes the reader allocate more than ``limit + 1`` bytes.

:func:`read_file_text` decodes the bytes as UTF-8, :func:`read_json` parses them as JSON with a
bound on the nesting depth that is checked *before* parsing (so no input reaches Python's
recursion limit), and refuses ``NaN`` / ``Infinity`` and numbers that overflow to an infinity
(strict JSON has neither). The error class is the caller's: ``MapError`` for maps,
``CheckpointError`` for checkpoints.

A file read line by line (an exported table, plain or gzip'd) is read by :func:`read_lines`,
opened the same way and streamed: each line is read with ``readline(limit)``, so no line longer
than ``line_limit`` bytes is ever held whole, and the bytes read in all (decompressed, for a
gzip'd file) are capped at ``total_limit``, so a small file that decompresses to gigabytes (a
decompression bomb) is refused once it passes the cap.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import re
import stat
import zlib
from collections.abc import Iterator
from itertools import accumulate
from pathlib import Path
from typing import Any

from gradband.errors import GradbandError, MapError

__all__ = [
    "JSON_MAX_DEPTH",
    "decimal_float",
    "decimal_int",
    "MAP_TEXT_LIMIT",
    "MiB",
    "json_depth_exceeds",
    "parse_json",
    "read_file_bytes",
    "read_file_text",
    "read_json",
    "read_lines",
    "read_map_text",
]

MiB = 1 << 20
#: Cap on a text map file (``.txt``, ``.json``, MovingAI ``.map``): a 1024 x 1024 map, the
#: largest legal one, is about 1 MiB of text.
MAP_TEXT_LIMIT = 4 * MiB
#: Default bound on the nesting depth of a JSON document (the toolkit's own files nest 4 deep).
JSON_MAX_DEPTH = 64

_CHUNK = 1 << 16

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a named pipe"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def _not_regular(path: Path, mode: int, what: str, error: type[GradbandError]) -> GradbandError:
    kind = _kind(mode)
    link = ""
    if os.path.islink(path):
        link = f" (a link to {os.path.realpath(path)})"
    if kind == "a directory":
        return error(f"{path}: is a directory{link}, not {what}")
    return error(f"{path}: is {kind}{link}, not a regular file; {what} must be a regular file")


def _size(n: int) -> str:
    if n >= MiB:
        return f"{n:,} bytes ({n / MiB:.1f} MiB)"
    return f"{n:,} bytes"


def _too_big(path: Path, size: str, limit: int, what: str, error: type[GradbandError]) -> GradbandError:
    return error(f"{path}: {size}, more than the limit of {_size(limit)} for {what}")


def _open_regular(path: Path, what: str, error: type[GradbandError], limit: int | None = None) -> int:
    """A read-only descriptor of the regular file ``path`` (module docstring: classified with
    ``stat``, opened with ``O_NONBLOCK``, checked again with ``fstat``), of at most ``limit``
    bytes where one is given."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(path, st.st_mode, what, error)
    if limit is not None and st.st_size > limit:
        raise _too_big(path, _size(st.st_size), limit, what, error)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    try:
        st = os.fstat(fd)  # the file opened may not be the one classified above
        if not stat.S_ISREG(st.st_mode):
            raise _not_regular(path, st.st_mode, what, error)
        if limit is not None and st.st_size > limit:
            raise _too_big(path, _size(st.st_size), limit, what, error)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_file_bytes(
    path: str | os.PathLike[str],
    *,
    limit: int,
    error: type[GradbandError] = MapError,
    what: str = "a file",
) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them (module docstring).

    Args:
        path: the file; a symbolic link is followed only to a regular file.
        limit: the largest size accepted, in bytes.
        error: the GradbandError subclass raised for every failure (one line naming the file).
        what: what the file is, for the messages (``"a map file"``).
    """
    path = Path(path)
    fd = _open_regular(path, what, error, limit)
    try:
        chunks: list[bytes] = []
        total = 0
        while True:
            try:
                chunk = os.read(fd, min(_CHUNK, limit + 1 - total))
            except OSError as exc:
                raise error(f"{path}: cannot read ({exc.strerror})") from None
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise _too_big(path, "grew while being read", limit, what, error)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _decode(data: bytes, source: str, error: type[GradbandError]) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{source}: not a UTF-8 text file (invalid byte at offset {exc.start})") from None


def read_file_text(
    path: str | os.PathLike[str],
    *,
    limit: int,
    error: type[GradbandError] = MapError,
    what: str = "a text file",
) -> str:
    """The UTF-8 text of the regular file ``path`` of at most ``limit`` bytes (:func:`read_file_bytes`)."""
    path = Path(path)
    return _decode(read_file_bytes(path, limit=limit, error=error, what=what), str(path), error)


# A JSON string (RFC 8259): quote, then runs of unescaped characters and escapes, then quote. On
# UTF-8 bytes, since no byte of a multi-byte character is a quote or a backslash.
_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
_SIGNED = bytes.maketrans(b"[{]}", b"\x01\x01\xff\xff")


def json_depth_exceeds(data: bytes | str, max_depth: int) -> bool:
    """Whether the JSON text ``data`` nests arrays and objects deeper than ``max_depth``.

    Brackets inside strings do not count. Linear time and no recursion; the scan stops at the
    first bracket past the limit. For a text that is not valid JSON the answer concerns the
    prefix a parser would read before failing, which is what matters for its recursion.
    """
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    brackets = _JSON_STRING.sub(b"", raw).translate(None, _NOT_BRACKETS).translate(_SIGNED)
    steps = memoryview(brackets).cast("b")
    depth = 0
    for start in range(0, len(steps), _CHUNK):
        part = steps[start : start + _CHUNK]
        deepest = max(accumulate(part, initial=depth))
        if deepest > max_depth:
            return True
        depth = sum(part, depth)
    return False


def parse_json(
    data: bytes | str,
    source: str,
    *,
    error: type[GradbandError] = MapError,
    max_depth: int = JSON_MAX_DEPTH,
) -> Any:
    """The JSON document ``data`` (UTF-8 bytes or text), or one-line ``error`` naming ``source``:
    invalid JSON (with line and column), nesting deeper than ``max_depth``, ``NaN`` /
    ``Infinity`` or a number too large for a float, an integer of more digits than Python
    converts."""
    text = _decode(data, source, error) if isinstance(data, bytes | bytearray) else data
    if json_depth_exceeds(text, max_depth):
        raise error(f"{source}: invalid JSON: nested more than {max_depth} levels deep")

    def constant(name: str) -> float:
        raise error(f"{source}: invalid JSON: {name} is not a JSON number (use a finite number or null)")

    def finite(literal: str) -> float:
        value = float(literal)
        if not math.isfinite(value):
            raise error(f"{source}: invalid JSON: number {literal[:40]} is too large for a float")
        return value

    try:
        return json.loads(text, parse_constant=constant, parse_float=finite)
    except json.JSONDecodeError as exc:
        raise error(f"{source}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:  # not reached below the depth limit; kept so it can never escape
        raise error(f"{source}: invalid JSON: nested too deeply") from None
    except GradbandError:  # constant() / finite() above: named already (MapError is a ValueError)
        raise
    except ValueError as exc:  # e.g. an integer of more digits than int() converts
        raise error(f"{source}: invalid JSON: {' '.join(str(exc).split())}") from None


def read_json(
    path: str | os.PathLike[str],
    *,
    limit: int,
    error: type[GradbandError] = MapError,
    what: str = "a JSON file",
    max_depth: int = JSON_MAX_DEPTH,
) -> Any:
    """The JSON document in the regular file ``path`` of at most ``limit`` bytes
    (:func:`read_file_bytes`, :func:`parse_json`)."""
    path = Path(path)
    data = read_file_bytes(path, limit=limit, error=error, what=what)
    return parse_json(data, str(path), error=error, max_depth=max_depth)


def read_lines(
    path: str | os.PathLike[str],
    *,
    line_limit: int,
    total_limit: int,
    error: type[GradbandError] = MapError,
    what: str = "a text file",
    compressed: bool | None = None,
) -> Iterator[str]:
    """The lines of the regular file ``path`` as UTF-8 text, each with its line ending, streamed
    (module docstring); every failure is one ``error`` line naming the file (and the line).

    Args:
        line_limit: the longest line accepted, in bytes (with its line ending); a longer one is
            refused after reading ``line_limit + 1`` bytes of it.
        total_limit: the most bytes read in all (decompressed, for a gzip'd file).
        error: the GradbandError subclass raised for every failure.
        what: what the file is, for the messages (``"an exported table"``).
        compressed: gzip'd (None: when the name ends in ``.gz``).
    """
    path = Path(path)
    if compressed is None:
        compressed = path.name.endswith(".gz")
    stream = raw = os.fdopen(_open_regular(path, what, error), "rb")
    number = total = 0
    try:
        if compressed:
            stream = gzip.GzipFile(fileobj=raw, mode="rb")
        while True:
            try:
                line = stream.readline(line_limit + 1)
            except (OSError, EOFError, zlib.error) as exc:  # gzip.BadGzipFile is an OSError
                raise error(f"{path}: cannot read ({' '.join(str(exc).split()) or type(exc).__name__})") from None
            if not line:
                return
            number += 1
            if len(line) > line_limit:
                raise error(f"{path}: line {number}: longer than {_size(line_limit)}, the limit for a line of {what}")
            total += len(line)
            if total > total_limit:
                raise error(
                    f"{path}: more than {_size(total_limit)}{' decompressed' if compressed else ''}, "
                    f"the limit for {what}"
                )
            try:
                yield line.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise error(f"{path}: line {number}: not UTF-8 text ({exc.reason})") from None
    finally:
        stream.close()
        raw.close()


def read_map_text(path: Path, limit: int = MAP_TEXT_LIMIT) -> str:
    """The UTF-8 text of a map file of at most ``limit`` bytes; every failure is a one-line
    MapError naming the file."""
    return read_file_text(path, limit=limit, error=MapError, what="a map file")


_DECIMAL_INT = re.compile(r"[+-]?[0-9]+\Z")
_DECIMAL_FLOAT = re.compile(r"[+-]?(([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?|inf|infinity|nan)\Z", re.IGNORECASE)


def decimal_int(text: str) -> int:
    """``text`` as an integer written in ASCII decimal digits (an optional sign): what a file's
    number is. Python's ``int()`` also takes ``1_0``, surrounding spaces and other scripts'
    digits (``'١٠'``); those raise ``ValueError`` here, as any other non-number."""
    if not _DECIMAL_INT.match(text):
        raise ValueError(f"not a decimal integer: {text[:40]!r}")
    return int(text)


def decimal_float(text: str) -> float:
    """``text`` as a decimal real number (``12``, ``-0.5``, ``1e3``, and ``inf`` / ``nan``, which
    the caller refuses with a message of its own where a finite number is needed; ASCII only, no
    ``_``, no surrounding spaces); anything else raises ``ValueError``."""
    if not _DECIMAL_FLOAT.match(text):
        raise ValueError(f"not a decimal number: {text[:40]!r}")
    return float(text)
