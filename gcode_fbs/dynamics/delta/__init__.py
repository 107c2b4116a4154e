"""The delta printer's receptance-coupling model (Ch. III) and its parameterised form (Sec. 4.2.2).

One-way inside: :mod:`.parts` (Table 3.1 parameters and the position-independent
pieces) <- :mod:`.param` (those pieces computed once, batched over positions)
<- :mod:`.model` (:class:`DeltaModel`, the direct evaluation, and the workspace
stability check).  The profile's ``[dynamics.delta]`` table is parsed in
:mod:`gcode_fbs.profiles.delta`.
"""

from .model import DeltaModel, check_stability
from .param import ModalForm, ParameterisedDeltaModel, settling_samples, workspace_grid_xy, worst_settling_samples
from .parts import (
    DeltaParameters,
    StateSpace,
    effector_impedance,
    force_distribution,
    gfq_continuous,
    gqd_continuous,
    zoh,
)

__all__ = [
    "DeltaParameters",
    "DeltaModel",
    "ParameterisedDeltaModel",
    "ModalForm",
    "StateSpace",
    "check_stability",
    "effector_impedance",
    "force_distribution",
    "gfq_continuous",
    "gqd_continuous",
    "settling_samples",
    "workspace_grid_xy",
    "worst_settling_samples",
    "zoh",
]
