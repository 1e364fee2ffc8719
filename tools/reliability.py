"""Reliability campaign (issue 7): see `revnm_tools.reliability`.

Usage: tools/reliability.py [--quick] [--only ITEM ...] [--seed 0] [--out DIR]
"""

from revnm_tools.reliability import main

if __name__ == "__main__":
    main()
