#!/usr/bin/env python3
"""Train the RevNM of the default machine on excitation data (checkpoint, loss PNG, JSON)."""

from revnm_tools.train import main

if __name__ == "__main__":
    main()
