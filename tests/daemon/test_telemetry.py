"""Telemetry rows: readable without our code, complete on close, and surviving kill -9."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from revnm_daemon.telemetry import TelemetryWriter


def test_rows_read_back_with_numpy(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    writer = TelemetryWriter(path, ["t", "q_boom", "mode", "note"])
    for k in range(500):
        writer.write([k * 0.05, 0.1 * k, "drive" if k % 2 else "hold", None if k else "a,b\nc"])
    writer.write([1.0, float("nan"), "hold", "x"])
    writer.close()
    assert writer.written == 501 and writer.dropped == 0
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert data.dtype.names == ("t", "q_boom", "mode", "note")
    np.testing.assert_allclose(data["q_boom"][:500], 0.1 * np.arange(500))
    assert np.isnan(data["q_boom"][500])
    assert data["note"][0] == "a;b c" and data["note"][1] == ""
    with pytest.raises(ValueError, match="3 values for 4 columns"):
        TelemetryWriter(tmp_path / "u.csv", ["a", "b", "c", "d"]).write([1, 2, 3])


def test_appending_keeps_one_header(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    for _ in range(2):
        w = TelemetryWriter(path, ["a", "b"])
        w.write([1, 2])
        w.close()
    assert path.read_text().splitlines() == ["a,b", "1,2", "1,2"]
    with pytest.raises(ValueError, match="other columns"):
        TelemetryWriter(path, ["a", "b", "c"])


def test_kill_9_loses_at_most_the_last_row(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    script = textwrap.dedent(
        f"""
        import sys, time
        from revnm_daemon.telemetry import TelemetryWriter
        w = TelemetryWriter({str(path)!r}, ["k", "x"])
        k = 0
        while True:
            w.write([k, k * 0.5])
            if k == 200:
                print("ready", flush=True)
            k += 1
            time.sleep(0.001)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    lines = path.read_text().splitlines()
    assert lines[0] == "k,x"
    rows = [line.split(",") for line in lines[1:]]
    assert len(rows) > 200
    # every row but possibly the last is whole, and none is missing in between
    whole = rows[:-1] if len(rows[-1]) != 2 else rows
    assert [int(r[0]) for r in whole] == list(range(len(whole)))


def test_submitted_items_become_rows_in_the_writer_thread_and_overflow_is_counted(
    tmp_path: Path,
) -> None:
    """The tick hands over its result (submit); the writer thread builds the row. A full
    queue drops and counts; close writes every queued row."""
    entered, release = threading.Event(), threading.Event()
    threads: set[str] = set()

    def row(item: int) -> list[object]:
        threads.add(threading.current_thread().name)
        if item == 0:
            entered.set()
            release.wait(30)
        return [item, item * 0.5]

    path = tmp_path / "s.csv"
    writer = TelemetryWriter(path, ["k", "x"], capacity=5, row=row)
    writer.submit(0)
    assert entered.wait(30)  # the writer holds item 0: the queue is empty
    for k in range(1, 20):
        writer.submit(k)
    assert writer.dropped == 14  # 5 queued, the rest counted
    release.set()
    writer.close()
    assert writer.written == 6 and writer.error is None
    data = np.genfromtxt(path, delimiter=",", names=True)
    np.testing.assert_array_equal(data["k"], np.arange(6))
    assert threads == {"telemetry"}  # never on the caller's (the tick's) thread
