"""Telemetry: one CSV row per control tick, append-only, written by a background thread.

Why CSV: numpy (``np.genfromtxt(path, delimiter=",", names=True)``), pandas (``read_csv``) and
a spreadsheet read it without our code. Why a thread: the control path only puts an item on
a queue (no disk access, no formatting on the real-time path: :meth:`TelemetryWriter.submit`
hands over the tick's immutable result and the writer thread turns it into a row with the
``row`` function); the writer thread writes each row with one ``write()`` on an unbuffered
file, so the rows already handed to the kernel survive a ``kill -9`` of the daemon: at most
the rows still queued (normally none or one) are lost. The queue is bounded: rows beyond it
are dropped and counted (``dropped``), as are rows still queued when :meth:`close` gives up.
Text cells are never quoted (commas in them become ";"), so numpy's plain reader works.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

_STOP = object()


class TelemetryWriter:
    """Append-only CSV writer fed from the control loop.

    ``columns`` fixes the header; :meth:`write` takes one value per column (numbers, strings
    or None). The queue is bounded (``capacity`` rows): if the disk stalls for that long the
    newest rows are dropped and counted in ``dropped`` rather than stalling the control loop.
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        capacity: int = 20_000,
        row: Callable[[Any], Sequence[object]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.capacity = capacity
        self._row = row
        self.columns = tuple(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = ",".join(self.columns)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        if not fresh:
            with open(self.path, encoding="utf-8", errors="replace") as existing:
                if existing.readline().rstrip("\n") != header:
                    raise ValueError(
                        f"{self.path}: holds telemetry with other columns; "
                        "append only to a file of the same controller, or choose a new file"
                    )
        self._file = open(self.path, "ab", buffering=0)  # noqa: SIM115 (closed by the thread)
        if fresh:
            self._file.write((header + "\n").encode())
        # SimpleQueue: a put is one C call (no Condition); bounded by the qsize check
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.dropped = 0
        self.written = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def write(self, values: Sequence[object]) -> None:
        """Queue one row. Real-time path: no I/O, no formatting."""
        if len(values) != len(self.columns):
            raise ValueError(
                f"telemetry row has {len(values)} values for {len(self.columns)} columns"
            )
        if self._queue.qsize() >= self.capacity:
            self.dropped += 1
        else:
            self._queue.put((None, tuple(values)))

    def submit(self, item: object) -> None:
        """Queue ``item`` (it must not change afterwards); the writer thread writes the row
        ``row(item)``. Real-time path: one queue put."""
        if self._queue.qsize() >= self.capacity:
            self.dropped += 1
        else:
            self._queue.put((self._row, item))

    def close(self, timeout: float = 30.0) -> None:
        """Write every queued row, then close the file; rows still queued after ``timeout``
        s (a stalled disk) are counted as dropped."""
        if self._thread.is_alive():
            self._queue.put((None, _STOP))
            self._thread.join(timeout)
            if self._thread.is_alive():
                self.dropped += max(self._queue.qsize() - 1, 0)

    def _run(self) -> None:
        try:
            while (entry := self._queue.get())[1] is not _STOP:
                make, item = entry
                try:
                    row = item if make is None else make(item)
                    if len(row) != len(self.columns):
                        raise ValueError(f"{len(row)} values for {len(self.columns)} columns")
                    self._file.write(_line(row))
                    self.written += 1
                except Exception as exc:  # the writer must outlive any row
                    # disk full, removed, a row that does not fit: keep controlling, count it
                    self.error = exc
                    self.dropped += 1
        finally:
            self._file.close()


def _line(row: Sequence[object]) -> bytes:
    """One CSV line: the cells of :func:`_cell`, a finite float's repr without the call (most
    cells are finite floats)."""
    cells = [repr(v) if type(v) is float and v - v == 0.0 else _cell(v) for v in row]
    return (",".join(cells) + "\n").encode()


def _cell(value: object) -> str:
    if type(value) is float and value - value == 0.0:  # the fast path: a finite float
        return repr(value)
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    # no quoting, so numpy's plain CSV reader works: text cells never carry the delimiter
    return str(value).replace(",", ";").replace("\n", " ")
