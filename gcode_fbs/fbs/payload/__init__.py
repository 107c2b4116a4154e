"""Mass-scheduled LTI FBS for a bed-slinger (``--compensation fbs-payload``).

The axis that carries the print (``[payload]`` in the profile) loses frequency as
the part grows on it.  Its LTI window solve (Eq. B.3, :mod:`..core.lti`) is a fixed
matrix per model, so the models are taken on a grid of the deposited mass with a
constant relative step in frequency (:mod:`.levels`), and each window uses the
level nearest to the mass deposited at its first row (:mod:`.stream`): the
parameter-scheduled form of the delta's per-window models (Sec. 4.2.2, controller
(c)), switched where the level changes.  The other axes are solved as by ``fbs``.
:mod:`.builder` is the compensation table's builder.
"""
