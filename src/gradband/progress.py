"""Progress bars on stderr (tqdm), shared by the commands and the sweep driver.

- :class:`ProgressBar`: one bar; it counts up to a total, shows a postfix text and, with
  ``enabled=False`` (``--quiet``), draws nothing;
- :class:`TrainerProgress`: the progress callback of the batched trainer
  (:meth:`gradband.agents.a2c.BatchedTrainer.train`): a bar of the agents well trained so far,
  read from the records' ``charts/solved_share`` (and ``agents``, the number of agents, where the
  caller adds it), with a postfix made from each record;
- :func:`write`: a line on stderr that does not break the bars;
- :class:`ScalarLog`: TensorBoard scalars (``--tensorboard DIR`` of ``train``, ``defend`` and
  ``sweep``, ours), through ``torch.utils.tensorboard`` (``pip install 'gradband[tensorboard]'``).

tqdm is imported when the first bar is made, TensorBoard's writer when the first log is made, so
importing this module costs nothing.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from collections.abc import Mapping
from types import TracebackType
from typing import Any

__all__ = ["TENSORBOARD_HINT", "ProgressBar", "ScalarLog", "TrainerProgress", "tensorboard_available", "write"]

#: How to install what ``--tensorboard`` needs.
TENSORBOARD_HINT = "pip install 'gradband[tensorboard]'"


class ProgressBar:
    """One tqdm bar on stderr.

    ``counting``: the text after ``n/total`` (e.g. ``"maps solved"``), which gives the bar the
    layout ``desc: n/total counting |bar| elapsed, postfix``; None: tqdm's own layout (rate and
    time left). ``position``: the row of the bar when several are shown at once.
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
        from tqdm import tqdm

        options: dict[str, Any] = {
            "total": total,
            "initial": initial,
            "desc": desc,
            "unit": unit,
            "file": sys.stderr,
            "disable": not enabled,
            "dynamic_ncols": True,
            "leave": True,
        }
        if counting is not None:
            options["bar_format"] = "{desc}: {n}/{total} " + counting + " |{bar}| {elapsed}{postfix}"
        if position is not None:
            options["position"] = position
        self._bar = tqdm(**options)
        self.enabled = enabled
        self.count = initial
        """What the bar counts so far."""

    @property
    def total(self) -> int:
        """The count the bar fills up to."""
        return int(self._bar.total or 0)

    def set_total(self, total: int) -> None:
        """Change the total (redrawn at once)."""
        if total != self._bar.total:
            self._bar.total = total
            self._bar.refresh()

    def set_postfix(self, text: str) -> None:
        """The text after the bar (shown at the next redraw)."""
        self._bar.set_postfix_str(text, refresh=False)

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more."""
        self._bar.update(n)
        self.count += n

    def set_count(self, count: int) -> None:
        """Count ``count`` in all (redrawn even when unchanged, to show a new postfix)."""
        if count != self.count:
            self.advance(count - self.count)
        else:
            self._bar.refresh()

    def close(self) -> None:
        """Leave the bar as it is on the screen (idempotent)."""
        self._bar.close()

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


class ScalarLog:
    """TensorBoard scalars in ``log_dir`` (ours; needs :data:`TENSORBOARD_HINT`).

    :meth:`record` logs a trainer record (:class:`TrainerProgress`): every key with a ``/``
    (``losses/...``, ``charts/...``, CleanRL's names: ``charts/episodic_return``,
    ``charts/episodic_length``) plus ``charts/samples_per_second`` and ``charts/updates``, at
    step ``samples``, under ``prefix`` (``"defence/gb/"``: one series per defence);
    :meth:`scalars` logs any values at a given step.
    """

    def __init__(self, log_dir: str, prefix: str = "") -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=log_dir)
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
    """``message`` as one line on stderr: above the bars while ``bars_shown``, else plainly; its
    control characters (a file name's ESC, say) as visible escapes (:func:`gradband.escape.terminal`)."""
    from gradband.escape import terminal

    message = terminal(message)
    if bars_shown:
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)
    else:
        print(message, file=sys.stderr, flush=True)
