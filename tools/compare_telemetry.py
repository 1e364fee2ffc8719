#!/usr/bin/env python3
"""Are two revnm-evaluate outputs the same, bit for bit, apart from timing? (issue 13)

For a change that must not move the commands (a faster tick), run the same lockstep
evaluation before and after it, e.g.::

    .venv/bin/revnm-evaluate --controllers hybrid hybrid_damped pd_compensated \\
        --paths simulation_circle grading fast_stroke --faults none --seed 0 --out BEFORE

and compare every ``runs/*/telemetry-0.csv`` cell as text. Ignored: the timing columns
(``t_recv``, ``tick_us``) and ``epoch`` (the emulated cab draws a random epoch per run).
A run ends when the session sees the task ``done`` and stops the daemon, so the number of
trailing ``done`` hold rows depends on the wall clock: every row both runs have must be
identical, the task must end at the same row, and the longer run's extra rows must all be
``done`` holds.

Usage: .venv/bin/python tools/compare_telemetry.py BEFORE AFTER
Exit: 0 identical, 1 a difference (printed per file), 2 bad arguments (no telemetry found).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

IGNORED = frozenset({"t_recv", "tick_us", "epoch"})


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def compare(a: Path, b: Path) -> tuple[str, bool]:
    """One file pair: (a line of report, identical)."""
    ra, rb = _rows(a), _rows(b)
    if not ra or not rb or ra[0] != rb[0]:
        return f"{a}: the headers differ", False
    head = ra[0]
    keep = [i for i, name in enumerate(head) if name not in IGNORED]
    state, mode = head.index("state"), head.index("mode")
    diffs: dict[str, int] = {}
    for x, y in zip(ra[1:], rb[1:], strict=False):
        for i in keep:
            if x[i] != y[i]:
                diffs[head[i]] = diffs.get(head[i], 0) + 1
    longer = ra if len(ra) > len(rb) else rb
    tail_ok = all(r[state] == "done" and r[mode] == "hold" for r in longer[min(len(ra), len(rb)) :])
    done = [next((k for k, r in enumerate(rows) if r[state] == "done"), None) for rows in (ra, rb)]
    same = not diffs and tail_ok and done[0] == done[1] and done[0] is not None
    line = (
        f"{min(len(ra), len(rb)) - 1} common rows x {len(keep)} columns "
        f"{'identical' if not diffs else f'DIFFER {diffs}'}; done at row {done[0]} / {done[1]}; "
        f"rows {len(ra) - 1} / {len(rb) - 1}, extra rows all done holds: {tail_ok}"
    )
    return line, same


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    files = sorted(p.relative_to(args.before) for p in args.before.glob("runs/*/telemetry-0.csv"))
    if not files:
        print(f"{args.before}: no runs/*/telemetry-0.csv", file=sys.stderr)
        return 2
    bad = 0
    for rel in files:
        if not (args.after / rel).exists():
            print(f"{rel}: missing in {args.after}")
            bad += 1
            continue
        line, same = compare(args.before / rel, args.after / rel)
        print(f"{rel}: {line}")
        bad += not same
    print("RESULT:", "identical" if not bad else f"{bad} of {len(files)} files differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
