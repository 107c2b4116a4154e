"""The parts every FBS family shares (see :mod:`gcode_fbs.fbs`)."""
