"""Progress on stderr, shared by the commands and the sweep driver: every bar is a
:class:`ProgressBar` (nothing else imports tqdm).

- :class:`ProgressBar`: one bar; it counts up to a total, shows a postfix text and, with
  ``enabled=False`` (``--quiet``), draws nothing. Only where stderr is a terminal is it a tqdm
  bar redrawn in place; where stderr is a file or a pipe it writes plain, complete lines (no
  ``\\r``, no escape sequence): one at the first change, then at most one per
  :data:`PLAIN_SECONDS` (10 s) while the count or the text changes, and the last state when it
  closes;
- :class:`TrainerProgress`: the progress callback of the batched trainer
  (:meth:`gradband.agents.a2c.BatchedTrainer.train`): a bar of the agents well trained so far,
  read from the records' ``charts/solved_share`` (and ``agents``, the number of agents, where the
  caller adds it), with a postfix made from each record;
- :func:`write`: a line on stderr that does not break the bars (:func:`stderr_is_terminal`: whether
  there are bars to break);
- :class:`ScalarLog`: TensorBoard scalars (``--tensorboard DIR`` of ``train``, ``defend`` and
  ``sweep``, ours), through ``torch.utils.tensorboard`` (``pip install 'gradband[tensorboard]'``).

tqdm is imported when the first bar is drawn on a terminal, TensorBoard's writer when the first
log is made, so importing this module costs nothing.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

__all__ = [
    "PLAIN_SECONDS",
    "TENSORBOARD_HINT",
    "ProgressBar",
    "ScalarLog",
    "TrainerProgress",
    "stderr_is_terminal",
    "tensorboard_available",
    "write",
]

#: How to install what ``--tensorboard`` needs.
TENSORBOARD_HINT = "pip install 'gradband[tensorboard]'"


#: Seconds between two lines of one bar where stderr is not a terminal (:class:`ProgressBar`).
PLAIN_SECONDS = 10.0


def _monotonic() -> float:
    """The clock of the plain lines' interval (a test replaces it)."""
    return time.monotonic()


def stderr_is_terminal() -> bool:
    """Whether stderr is a terminal: where a bar is drawn (tqdm) rather than written as lines."""
    isatty = getattr(sys.stderr, "isatty", None)
    try:
        return bool(isatty is not None and isatty())
    except (ValueError, OSError):  # a closed or detached stream
        return False


def _clock(seconds: float) -> str:
    """``MM:SS``, or ``H:MM:SS`` from an hour on (as tqdm writes the elapsed time)."""
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


class ProgressBar:
    """One progress bar on stderr: the one place every command and the sweep show progress.

    Where stderr is a terminal, a tqdm bar, redrawn in place. Elsewhere (redirected to a file, a
    pipe, a CI log) no cursor movement at all: plain, complete lines ``desc: n/total counting
    (P %), MM:SS elapsed, postfix``, with no carriage return and no escape sequence (the text
    goes through :func:`gradband.escape.terminal`): one when the count first changes, then at most
    one every :data:`PLAIN_SECONDS` seconds while it changes, and the last state at
    :meth:`close`. ``enabled=False`` (``--quiet``) shows nothing either way.

    ``counting``: the text after ``n/total`` (e.g. ``"maps solved"``), which gives the bar the
    layout ``desc: n/total counting |bar| elapsed, postfix``; None: tqdm's own layout (rate and
    time left) and, in lines, the plural of ``unit``. ``position``: the row of the bar when
    several are shown at once in a terminal.
    """

    def __init__(
        self,
        total: int,
        *,
        desc: str,
        unit: str,
        enabled: bool = True,
        counting: str | None = None,
        initial: int = 0,
        position: int | None = None,
    ) -> None:
        self.enabled = enabled
        self.plain = enabled and not stderr_is_terminal()
        """Whether the bar is written as lines (stderr is not a terminal)."""
        self.count = initial
        """What the bar counts so far."""
        self._total = total
        self._desc = desc
        self._counting = counting if counting is not None else f"{unit}s"
        self._postfix = ""
        self._start = _monotonic()
        self._line_at = -math.inf
        self._shown: tuple[int, int, str] | None = None
        self._closed = False
        self._bar: Any = None
        if not enabled or self.plain:
            return
        from tqdm import tqdm

        options: dict[str, Any] = {
            "total": total,
            "initial": initial,
            "desc": desc,
            "unit": unit,
            "file": sys.stderr,
            "dynamic_ncols": True,
            "leave": True,
        }
        if counting is not None:
            options["bar_format"] = "{desc}: {n}/{total} " + counting + " |{bar}| {elapsed}{postfix}"
        if position is not None:
            options["position"] = position
        self._bar = tqdm(**options)

    @property
    def total(self) -> int:
        """The count the bar fills up to."""
        return self._total

    def line(self) -> str:
        """The bar's state as one plain line (what a non-terminal stderr gets)."""
        share = f" ({100 * self.count / self._total:.0f} %)" if self._total > 0 else ""
        text = f"{self._desc}: {self.count}/{self._total} {self._counting}{share}, "
        text += f"{_clock(_monotonic() - self._start)} elapsed"
        return text + (f", {self._postfix}" if self._postfix else "")

    def _show(self, final: bool = False) -> None:
        """Write :meth:`line` (plain mode) when the count, the total or the postfix differs from
        what the last line said, and :data:`PLAIN_SECONDS` have passed since it (``final``: at
        once)."""
        now = _monotonic()
        if not final and now - self._line_at < PLAIN_SECONDS:
            return
        state = (self.count, self._total, self._postfix)
        if state == self._shown:
            return  # nothing new since the last line but the elapsed time
        self._line_at, self._shown = now, state
        write(self.line(), bars_shown=False)

    def set_total(self, total: int) -> None:
        """Change the total (redrawn at once)."""
        if total == self._total:
            return
        self._total = total
        if self._bar is not None:
            self._bar.total = total
            self._bar.refresh()
        elif self.plain:
            self._show()

    def set_postfix(self, text: str) -> None:
        """The text after the bar (shown at the next redraw)."""
        self._postfix = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=False)

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more."""
        self.count += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.plain:
            self._show()

    def set_count(self, count: int) -> None:
        """Count ``count`` in all (redrawn even when unchanged, to show a new postfix)."""
        if count != self.count:
            self.advance(count - self.count)
        elif self._bar is not None:
            self._bar.refresh()
        elif self.plain:
            self._show()

    def close(self) -> None:
        """Leave the bar as it is on the screen, or write its last line (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.plain:
            self._show(final=True)

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class TrainerProgress:
    """The batched trainer's progress callback: ``desc: solved/total counting |bar| ...``.

    Each record (a dict of floats: ``update``, ``seconds``, ``samples``, ``charts/solved_share``
    and, from :func:`gradband.defence.defend.defend`, ``agents``) moves the bar to
    ``round(solved_share x total)`` and sets the postfix to :meth:`postfix` of the record.
    ``total`` follows the records' ``agents`` where they carry it.
    """

    #: Seconds between two redraws when the count does not change (records may come every update).
    REDRAW_SECONDS = 0.1

    def __init__(
        self, total: int, *, desc: str, counting: str, enabled: bool = True, log: ScalarLog | None = None
    ) -> None:
        self.bar = ProgressBar(total, desc=desc, unit="map", enabled=enabled, counting=counting)
        self.log = log
        """Where every record's scalars also go (None: nowhere)."""
        self._drawn = -math.inf
        self._pending: Mapping[str, float] | None = None

    @property
    def solved(self) -> int:
        """Agents well trained, as the bar shows them."""
        return self.bar.count

    def postfix(self, rec: Mapping[str, float]) -> str:
        """The text after the bar for the record ``rec`` (override to show more)."""
        return f"update {int(rec['update'])}, {rec['seconds']:.1f} s"

    def __call__(self, rec: Mapping[str, float]) -> None:
        if self.log is not None:
            self.log.record(rec)
        total = int(rec.get("agents", 0))
        if total:
            self.bar.set_total(total)
        share = float(rec["charts/solved_share"])
        count = int(round(share * (self.bar.total or 1)))
        now = time.monotonic()
        if count == self.bar.count and now - self._drawn < self.REDRAW_SECONDS:
            self._pending = rec  # nothing new to show yet: shown at the next redraw or the close
            return
        self._drawn, self._pending = now, None
        self.bar.set_postfix(self.postfix(rec))
        self.bar.set_count(count)

    def close(self, solved: int | None = None) -> None:
        """Show ``solved`` (when given) as the final count and close the bar (the log stays
        open: its owner closes it)."""
        if self._pending is not None:
            self.bar.set_postfix(self.postfix(self._pending))
        if solved is not None:
            self.bar.set_count(solved)
        self.bar.close()


def tensorboard_available() -> bool:
    """Whether the ``tensorboard`` package can be imported (``torch.utils.tensorboard`` needs it)."""
    return importlib.util.find_spec("tensorboard") is not None


def run_name() -> str:
    """A new run's subdirectory name: its UTC start time and the process id
    (``20261224-231702-4242``), unique on a machine and sorted by time."""
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{os.getpid()}"


class ScalarLog:
    """TensorBoard scalars in ``log_dir`` (ours; needs :data:`TENSORBOARD_HINT`).

    Each run writes into a subdirectory of its own, ``log_dir/<run_name()>``. :meth:`record`
    logs a trainer record (:class:`TrainerProgress`): every key with a ``/``
    (``losses/...``, ``charts/...``, CleanRL's names: ``charts/episodic_return``,
    ``charts/episodic_length``) plus ``charts/samples_per_second`` and ``charts/updates``, at
    step ``samples``, under ``prefix`` (``"defence/gb/"``: one series per defence);
    :meth:`scalars` logs any values at a given step.
    """

    def __init__(self, log_dir: str, prefix: str = "", run: str | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir = Path(log_dir) / (run or run_name())
        """Where this run's events go: one subdirectory of ``log_dir`` per run, so that a rerun
        into the same ``log_dir`` is a run of its own in TensorBoard, not a second series mixed
        into the first's steps."""
        self.writer = SummaryWriter(log_dir=str(self.run_dir))
        self.prefix = prefix
        """Put before every tag."""

    def scalars(self, values: Mapping[str, float | None], step: int) -> None:
        """Log each defined value (None and NaN are skipped) as ``prefix + tag`` at ``step``."""
        for tag, value in values.items():
            if value is not None and math.isfinite(float(value)):
                self.writer.add_scalar(self.prefix + tag, float(value), global_step=step)

    def record(self, rec: Mapping[str, float]) -> None:
        """Log one trainer record at step ``samples``."""
        update, samples, seconds = rec["update"], rec["samples"], rec["seconds"]
        values: dict[str, float | None] = {k: v for k, v in rec.items() if "/" in k}
        values["charts/samples_per_second"] = samples / max(seconds, 1e-9)
        values["charts/updates"] = update
        self.scalars(values, int(samples))

    def close(self) -> None:
        """Flush and close the writer (idempotent)."""
        self.writer.flush()
        self.writer.close()


def write(message: str, bars_shown: bool = True) -> None:
    """``message`` as one line on stderr: above the bars while ``bars_shown`` and stderr is a
    terminal (where bars are drawn), else plainly; its control characters (a file name's ESC,
    say) as visible escapes (:func:`gradband.escape.terminal`)."""
    from gradband.escape import terminal

    message = terminal(message)
    if bars_shown and stderr_is_terminal():
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)
    else:
        print(message, file=sys.stderr, flush=True)
