#!/usr/bin/env python3
"""Learn a repeated task's feedforward from its passes: `update` one pass's table from a
machine's telemetry, or `bench` passes on revnm-hil (see revnm_tools.pass_learning)."""

import sys

from revnm_tools.pass_learning import main

if __name__ == "__main__":
    sys.exit(main())
