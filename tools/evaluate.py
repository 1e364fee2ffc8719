#!/usr/bin/env python3
"""Reproduce the paper's Table 2 on the bench rig (see revnm_tools.evaluation)."""

import sys

from revnm_tools.evaluation import main

if __name__ == "__main__":
    sys.exit(main())
