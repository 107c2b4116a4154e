"""Delta LPV FBS in joint space (Ch. IV; see :mod:`gcode_fbs.fbs`)."""
