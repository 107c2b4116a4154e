"""G-code in: the lossless reader, the event model, arcs, object labels; the writers are in :mod:`gcode_fbs.output`."""
