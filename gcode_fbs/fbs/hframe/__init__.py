"""H-frame racking FBS (Ch. II, App. C; see :mod:`gcode_fbs.fbs`)."""
