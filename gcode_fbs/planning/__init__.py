"""Jerk-limited look-ahead planning and 1 kHz sampling (pure numpy core).

``Planner`` (streaming, :mod:`.trajectory`) turns the reader's events into
:class:`Chunk` objects of samples; ``plan_trajectory`` plans a short path whole.
"""

from .lookahead import POLICIES
from .trajectory import (
    LIMITS_MODES,
    Chunk,
    ETurn,
    Marker,
    Planner,
    Reposition,
    Trajectory,
    plan_chunks,
    plan_trajectory,
)

__all__ = ["POLICIES", "LIMITS_MODES", "Chunk", "ETurn", "Marker", "Planner", "Reposition", "Trajectory", "plan_chunks", "plan_trajectory"]
