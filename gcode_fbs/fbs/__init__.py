"""Filtered B-splines (FBS): the thesis's controllers, one module per family.

Which class is which controller (the CLI name is the one name used in code and docs;
``--compensation NAME`` builds it through :mod:`gcode_fbs.compensation`):

=========================  ==========================  ===========================================  ==================
Thesis controller          CLI name                    Window stream (solve)                        Equations
=========================  ==========================  ===========================================  ==================
LTI FBS per axis           ``fbs``                     ``core.lti.LtiFbsStream``                    2.16, B.2-B.3
LTI FBS, mass-scheduled    ``fbs-payload``             ``payload.stream.ScheduledLtiStream``        B.2-B.3 per level,
(a bed-slinger's bed)                                  (the other axes ``core.lti.LtiFbsStream``)   Sec. 4.2.2 (c)
H-frame, decoupled         ``fbs-racking``             ``hframe.racking.DecoupledRackingStream``    2.23, C.4 (x: C.3
                                                       (x: ``hframe.xsolve.FixedLeverXStream``)     at a fixed lever)
H-frame, coupled           ``fbs-racking-coupled``     ``hframe.racking.CoupledRackingStream``      2.22, C.3
robust LTI FBS per axis    ``fbs-robust``              ``core.lti.LtiFbsStream`` (stacked models)   B.3 over the
                                                                                                    uncertainty set
bed-slinger, mass-         ``fbs-payload``             ``payload.stream.ScheduledLtiStream``        B.3 per mass level
scheduled LTI FBS
H-frame, robust            ``fbs-racking-robust``      ``hframe.racking.DecoupledRackingStream``    2.23, C.3-C.4 over
                                                       (stacked models)                             the uncertainty set
delta LTI baseline         ``fbs-baseline``            ``delta.lpv.DeltaLpvStream``                 4.2-4.6, App. B
delta (a) exact LPV        ``lpv-exact``               ``delta.lpv.DeltaLpvStream``                 3.37-3.38, 4.3-4.6
delta (b) parameterised    ``lpv-param``               ``delta.lpv.DeltaLpvStream``                 Sec. 4.2.2, 4.3-4.6
delta (c) single point     ``lpv-single``              ``delta.lpv.DeltaLpvStream``                 Sec. 4.2.2 (median)
delta (d) switching        ``lpv-switch``              ``delta.lpv.DeltaLpvStream``                 4.10, 4.14-4.19
delta (e) QR               ``lpv``                     ``delta.lpv.DeltaLpvStream``                 4.25-4.29
delta, robust and bounded  ``lpv-robust``              ``delta.lpv.DeltaLpvStream`` (stacked        4.25-4.29 over the
                                                       models, effort rows: ``delta.effort``)       uncertainty set
=========================  ==========================  ===========================================  ==================

Robust and bounded (issue 16): the ``*-robust`` modes solve every window over the
profile's model uncertainty (``freq_tolerance`` / ``damping_scale`` per mode): the nominal
model and points of each mode's band stacked into one least-squares problem, still one
fixed matrix per window (:mod:`.core.robust`); ``auto`` picks them.  The plain names are
the nominal solves.  The robust modes keep the emitted command within the profile's
``[actuators]`` limits by construction, a ladder of effort weights per window
(:mod:`.core.effort`); the nominal ``fbs`` / ``fbs-racking`` do with ``effort=on`` (off by
default: they stay the thesis's controllers, ``builders.NOMINAL_EFFORT``); options
``effort=on|off``, ``robust=on|off`` (override),
``robust_weight`` (each band model's weight against the nominal's 1), ``robust_tilt``
(the corners' weight times ``f ** -tilt``: toward the harder, lower band edge), ``robust_corners``
(H-frame: ``modes``, each mode's band points alone, or ``joint``, the four corners with every mode
off at once), ``y_reserve``
(H-frame: the share of a belt's margin x leaves to y), ``effort_axes=on`` (H-frame: bound
x and y per axis instead of per belt).

Layout:

* :mod:`.core` -- what every family shares: the uniform B-spline basis
  (:mod:`.core.bspline`), plant impulse responses and filtered kernels
  (:mod:`.core.filtered`), the window settings and their derivation
  (:mod:`.core.settings`), the window-stream base that owns the coefficient and
  input buffers, trimming and end padding (:mod:`.core.stream`) and the LTI
  window solve (:mod:`.core.lti`).
* :mod:`.payload` -- a bed-slinger's bed axis: the LTI window solve on a grid of the
  deposited mass, the level per window from the mass at its first row (issue 19).
* :mod:`.hframe` -- the racking solves of the H-frame (Ch. II, App. C).
* :mod:`.delta` -- the delta's joint-space LPV solves (Ch. IV): window geometry
  and kernels (:mod:`.delta.window`), least-squares / QR / switching solves
  (:mod:`.delta.solve`), the model where windows evaluate it (:mod:`.delta.models`),
  the stream (:mod:`.delta.lpv`) and its settings
  (:mod:`.delta.settings`).
* :mod:`.compensator` -- the one Cartesian wrapper of every kind (origin,
  planned buffer, counts, the end fade) with the joint map as its parameter
  (identity per axis, or the delta's IK/FK with its reach and correction checks);
  :mod:`.builders` -- the builders of the compensation table and their option checks.

Importing this package imports nothing numerical.
"""
