"""Reading the files users give the toolkit: every failure is one :class:`~gradband.errors.GradbandError`
line that names the file (the CLI prints it and exits with status 2)."""

from __future__ import annotations

from pathlib import Path

from gradband.errors import MapError

__all__ = ["read_map_text"]


def read_map_text(path: Path) -> str:
    """The UTF-8 text of a map file; every failure is a one-line MapError naming the file."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise MapError(f"{path}: is a directory, not a map file") from None
    except UnicodeDecodeError:
        raise MapError(f"{path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise MapError(f"{path}: cannot read ({exc.strerror})") from None
