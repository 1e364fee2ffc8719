#!/usr/bin/env python3
"""Step responses, dead-zone/hysteresis loop and start phase of the emulated machine (PNG)."""

from revnm_tools.plant_plots import main

if __name__ == "__main__":
    main()
