"""Identification of a machine's dynamics from accelerometer recordings (``gcode-fbs identify``).

Modules: :mod:`.excitation` (Klipper's TEST_RESONANCES command regenerated),
:mod:`.recordings` (reading files; the only I/O), :mod:`.frf` (H1, coherence,
alignment), :mod:`.fit` (stable modal fit, Eq. 3.80 accuracy), :mod:`.racking`
(H-frame racking, Eq. 2.7), :mod:`.core` (the pipeline), :mod:`.toml_out`
(profile tables), :mod:`.synthetic` (simulated recordings), :mod:`.plot`,
:mod:`.delta` (the delta printer's Sec. 3.4 parameter least squares), :mod:`.delta_fit`
(a delta's ``[dynamics.delta]`` from nozzle FRFs at several points, Eq. 3.38),
:mod:`.sweep_end` (where a Klipper test ended, from the recording),
:mod:`.uncertainty` (a mode's ``freq_tolerance`` / ``damping_scale``), :mod:`.payload`
(a bed-slinger's payload law).
"""

from .fit import ModalFit, Mode, fit_modes, mean_absolute_percentage_accuracy, modal_response
from .frf import Frf, h1_estimate
from .recordings import RecordingError

__all__ = ["Frf", "ModalFit", "Mode", "RecordingError", "fit_modes", "h1_estimate",
           "mean_absolute_percentage_accuracy", "modal_response"]
