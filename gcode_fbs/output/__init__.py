"""Output: everything that turns a (compensated) trajectory into a file.

* :mod:`.writer` -- the timed G-code writer (``TimedGcodeWriter``) and the samples writer
* :mod:`._g1format` -- G1 text from byte-string tables
* :mod:`.decimate` -- which 1 kHz samples become G1 end points (deviation and rate bounds)
* :mod:`.step_rules` -- the firmware's per-move rules every written segment obeys (issue 15)
* :mod:`.firmware_lines` -- the raised / normal limit lines and where they go
* :mod:`.steps` -- the motors' step tables (``--format steps``)
* :mod:`.atomic` -- write to a temporary file, rename into place only when complete

It may import reading (the event model), planning (chunk types) and the base; nothing
that compensates, and nothing above it.
"""
