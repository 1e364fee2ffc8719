"""Telemetry: one CSV row per control tick, append-only, written by a background thread.

Why CSV: numpy (``np.genfromtxt(path, delimiter=",", names=True)``), pandas (``read_csv``) and
a spreadsheet read it without our code. Why a thread: the control path only puts a tuple on
a queue (no disk access on the real-time path); the writer thread writes each row with one
``write()`` on an unbuffered file, so the rows already handed to the kernel survive a
``kill -9`` of the daemon: at most the rows still queued (normally none or one) are lost.
Text cells are never quoted (commas in them become ";"), so numpy's plain reader works.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Sequence
from pathlib import Path

_STOP = object()


class TelemetryWriter:
    """Append-only CSV writer fed from the control loop.

    ``columns`` fixes the header; :meth:`write` takes one value per column (numbers, strings
    or None). The queue is bounded (``capacity`` rows): if the disk stalls for that long the
    newest rows are dropped and counted in ``dropped`` rather than stalling the control loop.
    """

    def __init__(self, path: str | Path, columns: Sequence[str], capacity: int = 20_000) -> None:
        self.path = Path(path)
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
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self.written = 0
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def write(self, values: Sequence[object]) -> None:
        """Queue one row. Real-time path: no I/O, no formatting."""
        if len(values) != len(self.columns):
            raise ValueError(
                f"telemetry row has {len(values)} values for {len(self.columns)} columns"
            )
        try:
            self._queue.put_nowait(tuple(values))
        except queue.Full:
            self.dropped += 1

    def close(self, timeout: float = 5.0) -> None:
        """Write every queued row, then close the file."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout)

    def _run(self) -> None:
        try:
            while (row := self._queue.get()) is not _STOP:
                try:
                    self._file.write((",".join(map(_cell, row)) + "\n").encode())
                    self.written += 1
                except OSError as exc:  # disk full, removed: keep controlling, count it
                    self.error = exc
                    self.dropped += 1
        finally:
            self._file.close()


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    # no quoting, so numpy's plain CSV reader works: text cells never carry the delimiter
    return str(value).replace(",", ";").replace("\n", " ")
