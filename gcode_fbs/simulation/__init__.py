"""Simulation of a file on a machine model: what ``gcode-fbs simulate`` computes, as a library.

``run``: plan, compensate per mode, simulate the plant, measure (contour / tracking
error); ``report``: the text tables; ``plot``: the optional matplotlib figure.
"""

from __future__ import annotations

from .run import (
                  SLOW_MODES,
                  build_mode,
                  compare_modes,
                  evaluate,
                  firmware_report,
                  options_for,
                  plan_file,
                  run_mode,
                  simulate,
                  simulate_file,
                  surviving_fraction,
)

__all__ = ["SLOW_MODES", "build_mode", "compare_modes", "evaluate", "firmware_report", "options_for", "plan_file",
           "run_mode", "simulate", "simulate_file", "surviving_fraction"]
