#!/usr/bin/env python3
"""Collect closed-loop PD telemetry on random cubic splines (bench rig; issue 5, "Data").

Usage: .venv/bin/python tools/collect_closed_loop.py --out data/closed-loop --hours 4.2
       --seed 0 --session-minutes 10 --jobs 1
Real machine: add --write-configs --base-config daemon.yaml (writes daemon configs only).
Distribution, folder layout, resuming, faults: :mod:`revnm_tools.collect`.
"""

from __future__ import annotations

import sys

from revnm_tools.collect import main

if __name__ == "__main__":
    sys.exit(main())
