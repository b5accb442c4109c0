"""Escaping user-supplied text for the three places it is shown: Markdown, CSV and a terminal.

Map file names, run and source paths, map names, attack and defence labels read from a store,
and the error text of a failed job all come from users (or from a store that anyone may hand
to ``gradband report``). None of them may change what the output *means*: a file named
``<img src=x onerror=alert(1)>|x.txt`` must show as that text in ``report.md``, not as an
image or an extra table cell; a name starting with ``=`` must not become a spreadsheet formula
in a CSV table; an ``ESC [31m`` in a file name must not recolour the user's terminal. The rules:

:func:`markdown_cell` -- inline Markdown text (a table cell, or prose) that renders as the given
text, literally, in GitHub Markdown (cmark-gfm) and in any CommonMark renderer, with or without
raw HTML passed through:

- line breaks (everything :meth:`str.splitlines` splits on) and tabs become one space each, so
  that a cell stays on its row and prose stays in its paragraph;
- the remaining control characters are shown as :func:`terminal` shows them (``\\x1b``);
- ``&``, ``<`` and ``>`` become the entities ``&amp;``, ``&lt;``, ``&gt;`` (no HTML tag, no
  autolink, no entity survives);
- ``\\``, `````, ``*``, ``[``, ``]``, ``|``, ``~`` and ``$`` are backslash-escaped (no code
  span, emphasis, link, image, table cell boundary, strikethrough or math), and so is ``_``
  except between two letters or digits, where CommonMark never reads it as emphasis (so that
  ``defence_gb`` stays as it is written);
- what is left (letters, digits, spaces, other punctuation) is Markdown-inert inside a line.
  GitHub may still turn a bare ``www.`` / ``http://`` address into a link or an ``:emoji:`` code
  into a picture: the text stays the same.

:func:`markdown_code` -- the text as a code span (monospace, nothing inside interpreted): a
fence of one backtick more than the longest run of backticks in the text; line breaks and
control characters as in :func:`markdown_cell`; inside a table (the default) ``|`` as ``\\|``,
which GitHub's table parser turns back into ``|`` before it reads the code span. A text holding
``<`` or ``>`` is given as :func:`markdown_cell` gives it instead, not as a code span: inside a
code span nothing can be escaped, and a ``<img ...>`` there, though Markdown shows it as text,
would reach the file raw for whatever reads ``report.md`` as HTML or text.

:func:`csv_text` -- a CSV text cell that no spreadsheet reads as a formula (CSV injection,
OWASP's rule): a text starting with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return is
prefixed with a single quote ``'``; so is one that starts with ``'`` itself, which makes the rule
exactly invertible (:func:`csv_untext`). A text that is a plain decimal number (``-3``,
``+2.5e-3``) is left alone: it is a number to a spreadsheet, not a formula. Only *text* is
escaped; a number column's cells (a negative real, ``-0.25``) are written as numbers by their
writers and never pass through here. :func:`csv_row_texts` applies it to every string value of
a row before it goes to a typed CSV writer.

Which CSVs are escaped (the choice): those meant for spreadsheets -- ``gradband report``'s
``report/*.csv`` (:mod:`gradband.report.markdown`, :mod:`gradband.report.sensitivity`) and the
tables of ``gradband attack`` / ``defend`` / ``certify`` (:func:`gradband.attack.validation.write_csv`).
``gradband export --format csv`` is NOT escaped: it is the store's machine-readable interchange
format, read back exactly by ``gradband report`` / ``merge``
(:mod:`gradband.experiments.merge`), and a rewritten text there would either change the data
or need every reader to undo it; its cells are the store's values, byte for byte
(``tests/test_escaping.py`` checks the round trip). Open an export in a spreadsheet only through
its import dialog, with text columns typed as text.

:func:`terminal` -- text for stdout / stderr: every C0 control character (``\\x00``-``\\x1f``,
ESC included), DEL, every C1 control (``\\x80``-``\\x9f``), the Unicode line and paragraph
separators and the bidirectional-text controls (U+061C, U+200E, U+200F, U+202A-U+202E,
U+2066-U+2069, which can reorder what a terminal shows) become visible escapes: ``\\t``, ``\\n``,
``\\r``, ``\\x1b``, ``\\u202e``. A lone surrogate -- how Python decodes a file name's bytes that
are not UTF-8 (``os.fsdecode``'s ``surrogateescape``) -- shows as the byte it stands for
(``\\xff``), so printing it cannot raise ``UnicodeEncodeError``. Printable Unicode (accents,
CJK, emoji) and backslashes are kept as they are: this is for people to read, not an encoding
to decode.

:func:`csv_writer` -- the one CSV writer of every CSV gradband writes (export, report, attack,
defend, certify): records end in ``\n`` as before, and a field holding a carriage return is
quoted like one holding a line feed. (Python's ``csv.writer`` quotes a field only for the
characters of its own line terminator, so with ``lineterminator="\n"`` a lone ``\r`` in an
error text was written bare and split the record when it was read back.)

Every function takes and returns ``str``; this module imports nothing but :mod:`csv` and :mod:`re`.
"""

from __future__ import annotations

import csv
import re
import typing
from collections.abc import Mapping

__all__ = [
    "csv_dict_writer",
    "csv_row_texts",
    "csv_text",
    "csv_untext",
    "csv_writer",
    "markdown_cell",
    "markdown_code",
    "terminal",
]

#: Characters :func:`terminal` shows as escapes (see the module docstring).
_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028-\u202e\u2066-\u2069\ud800-\udfff]")
_NAMED = {"\t": "\\t", "\n": "\\n", "\r": "\\r"}
#: Markdown characters escaped with a backslash; ``_`` is handled by :data:`_UNDERSCORE`.
_MARKDOWN_SPECIAL = re.compile(r"[\\`*\[\]|~$]")
#: A ``_`` not between two letters or digits.
_UNDERSCORE = re.compile(r"(?<![^\W_])_|_(?![^\W_])")
_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}
#: The first characters that make a spreadsheet read a cell as a formula (OWASP), and ``'``.
_FORMULA_START = frozenset("=+-@\t\r'")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)


def _visible(match: re.Match[str]) -> str:
    ch = match.group()
    if ch in _NAMED:
        return _NAMED[ch]
    code = ord(ch)
    if 0xDC80 <= code <= 0xDCFF:  # a byte that was not UTF-8, decoded with surrogateescape
        return f"\\x{code - 0xDC00:02x}"
    return f"\\x{code:02x}" if code <= 0xFF else f"\\u{code:04x}"


def terminal(text: str) -> str:
    """``text`` safe to print on a terminal: control characters as visible escapes (module docstring)."""
    return _UNSAFE.sub(_visible, text)


def _one_line(text: str) -> str:
    """Line breaks and tabs as spaces, then the other control characters as :func:`terminal` shows them."""
    return terminal(" ".join(text.replace("\t", " ").splitlines()))


def markdown_cell(text: str) -> str:
    """``text`` as inline Markdown that renders as exactly that text, on one line (module docstring)."""
    out = _one_line(text)
    out = _MARKDOWN_SPECIAL.sub(lambda m: "\\" + m.group(), out)
    out = _UNDERSCORE.sub(r"\\_", out)
    return re.sub("[&<>]", lambda m: _ENTITIES[m.group()], out)


def markdown_code(text: str, *, table: bool = True) -> str:
    """``text`` as a Markdown code span (plain :func:`markdown_cell` text if it holds ``<`` or
    ``>``); ``table``: it goes into a table cell (``|`` as ``\\|``)."""
    out = _one_line(text)
    if not out:
        return ""
    if "<" in out or ">" in out:
        return markdown_cell(text)
    if table:
        out = out.replace("|", "\\|")
    longest = max((len(run) for run in re.findall("`+", out)), default=0)
    fence = "`" * (longest + 1)
    edge = out[0] == "`" or out[-1] == "`" or (out[0] == " " and out[-1] == " " and bool(out.strip(" ")))
    space = " " if edge else ""
    return f"{fence}{space}{out}{space}{fence}"


def csv_text(text: str) -> str:
    """``text`` as a CSV text cell no spreadsheet reads as a formula (module docstring)."""
    if text[:1] in _FORMULA_START and not _NUMBER.fullmatch(text):
        return "'" + text
    return text


def csv_untext(cell: str) -> str:
    """The text :func:`csv_text` was given: ``csv_untext(csv_text(t)) == t`` for every ``t``."""
    return cell[1:] if cell.startswith("'") else cell


def csv_row_texts(row: Mapping[str, object]) -> dict[str, object]:
    """``row`` with :func:`csv_text` applied to each string value (numbers, None and the rest as they are)."""
    return {k: csv_text(v) if isinstance(v, str) else v for k, v in row.items()}


class _LineFeedRecords:
    """A text sink for a ``csv`` writer whose line terminator is ``\r\n`` (so that it quotes every
    field holding ``\r`` or ``\n``): each record it is given (one ``write`` per record) goes to
    ``out`` ending in ``\n``."""

    def __init__(self, out: _TextSink) -> None:
        self._out = out

    def write(self, record: str) -> int:
        return self._out.write(record[:-2] + "\n" if record.endswith("\r\n") else record)


class _TextSink(typing.Protocol):
    def write(self, text: str, /) -> int: ...


def csv_writer(out: _TextSink) -> typing.Any:
    """A ``csv.writer`` on ``out`` (records end in ``\n``; fields holding ``\r`` or ``\n`` quoted)."""
    return csv.writer(_LineFeedRecords(out), lineterminator="\r\n")


def csv_dict_writer(out: _TextSink, fieldnames: list[str]) -> csv.DictWriter[str]:
    """A ``csv.DictWriter`` on ``out`` as :func:`csv_writer` writes (a key not in ``fieldnames`` raises)."""
    return csv.DictWriter(_LineFeedRecords(out), fieldnames=fieldnames, extrasaction="raise", lineterminator="\r\n")
