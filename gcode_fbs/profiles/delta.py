"""A delta profile's ``[kinematics]`` and ``[dynamics.delta]`` tables -> the delta's models.

:func:`parse_kinematics` builds :class:`~gcode_fbs.machines.delta.DeltaKinematics`,
:func:`parse_dynamics` the receptance-coupling :class:`~gcode_fbs.dynamics.delta.DeltaModel`
(Eq. 3.37-3.38) and checks it is stable over the workspace.  The loader calls both;
messages follow :mod:`.schema` (``section.key = value ...; allowed: ...``).
"""

from __future__ import annotations

import math

import numpy as np

from ..dynamics.delta import DeltaModel, DeltaParameters, check_stability
from ..errors import ProfileError
from ..machines.delta import DeltaKinematics
from .schema import check_keys, fail, get_float, get_float_list, get_interval

__all__ = ["KINEMATICS_KEYS", "DYNAMICS_KEYS", "parse_kinematics", "parse_dynamics"]


KINEMATICS_KEYS = {
    "arm_length_mm", "radius_mm", "tower_angles_deg", "effector_height_mm", "printable_radius_mm",
    "z_mm", "min_arm_height_mm", "steps_per_mm", "steps_per_mm_e",
}


def parse_kinematics(section: dict, where: str) -> DeltaKinematics:
    """Build :class:`DeltaKinematics` from a profile's ``[kinematics]`` table.

    Keys (all but ``arm_length_mm`` and ``radius_mm`` optional, defaults as the
    dataclass): ``arm_length_mm``, ``radius_mm``, ``tower_angles_deg`` (3 numbers),
    ``effector_height_mm``, ``printable_radius_mm``, ``z_mm`` ([low, high]),
    ``min_arm_height_mm``, ``steps_per_mm`` (3 numbers), ``steps_per_mm_e``.

    Raises
    ------
    ProfileError
        Unknown key, value out of range, or a printable cylinder the forearms
        cannot reach with the margin (named with the numbers involved).
    """
    check_keys(section, KINEMATICS_KEYS, where, required=("arm_length_mm", "radius_mm"))
    arm = get_float(section, "arm_length_mm", where, min=1.0, max=1e4, unit="mm")
    radius = get_float(section, "radius_mm", where, min=1.0, max=1e4, unit="mm")
    d = DeltaKinematics()
    angles = get_float_list(section, "tower_angles_deg", where, length=3, min=-360.0, max=360.0,
                            unit="deg", default=d.tower_angles_deg)
    height = get_float(section, "effector_height_mm", where, min=-1000.0, max=1000.0, unit="mm",
                       default=d.effector_height_mm)
    r_print = get_float(section, "printable_radius_mm", where, min=0.0, min_inclusive=False, unit="mm",
                        default=d.printable_radius_mm)
    z_range = get_interval(section, "z_mm", where, min=-1000.0, max=10000.0, unit="mm", default=d.z_range_mm)
    margin = get_float(section, "min_arm_height_mm", where, min=0.0, max=arm, min_inclusive=False, unit="mm",
                       default=0.1 * arm)
    steps = get_float_list(section, "steps_per_mm", where, length=3, min=0.0, min_inclusive=False,
                           unit="steps/mm", default=d.steps_per_mm)
    steps_e = get_float(section, "steps_per_mm_e", where, min=0.0, min_inclusive=False, unit="steps/mm",
                        default=d.steps_per_mm_e)
    # Distinct columns, so trilateration is defined.
    a = np.radians(np.asarray(angles))
    pts = np.stack([np.cos(a), np.sin(a)], axis=1)
    cross = (pts[1, 0] - pts[0, 0]) * (pts[2, 1] - pts[0, 1]) - (pts[1, 1] - pts[0, 1]) * (pts[2, 0] - pts[0, 0])
    if abs(cross) < 1e-3:
        raise fail(where, "tower_angles_deg", f"= {list(angles)!r} must place the three columns on a triangle "
                                              "(distinct, not collinear angles)")
    kin = DeltaKinematics(arm_length_mm=arm, radius_mm=radius, tower_angles_deg=tuple(angles),
                          effector_height_mm=height, printable_radius_mm=r_print, z_range_mm=z_range,
                          min_arm_height_mm=margin, steps_per_mm=tuple(steps), steps_per_mm_e=steps_e)
    worst = kin.worst_arm_height_mm()
    if not (worst >= margin):
        far = radius + r_print
        raise fail(where, "printable_radius_mm",
                   f"= {r_print:g} is out of reach: a point on the printable rim is {far:g} mm from a column, "
                   f"so its forearm (arm_length_mm = {arm:g}) would stand only "
                   f"{worst if worst == worst else 0.0:.3g} mm tall, below min_arm_height_mm = {margin:g}; "
                   f"allowed: printable_radius_mm <= {math.sqrt(max(arm * arm - margin * margin, 0.0)) - radius:.4g} (mm)")
    return kin


DYNAMICS_KEYS = {
    "m_c_kg", "m_f_kg", "m1_kg", "m2_kg", "c_n_s_m", "b_n_s_m", "k_n_m", "be_n_s_m", "ke_n_m",
    "d0_per_s2", "d1_per_s", "d2_per_s", "delta_mm", "de_mm",
}


def parse_dynamics(section: dict, where: str, sample_period_s: float,
                   kinematics: DeltaKinematics | None = None) -> DeltaModel:
    """Build a :class:`DeltaModel` from a profile's ``[dynamics.delta]`` table.

    Parameters
    ----------
    section : dict
        The ``[dynamics.delta]`` table (a ``[dynamics]`` table holding only
        ``delta`` is accepted too).  Keys, all required, Table 3.1 symbols with
        units: ``m_c_kg, m_f_kg, m1_kg, m2_kg, c_n_s_m, b_n_s_m, k_n_m``,
        ``be_n_s_m`` and ``ke_n_m`` ([x, y, z]), ``d0_per_s2, d1_per_s, d2_per_s``,
        ``delta_mm`` ([x, y, z]), ``de_mm``.
    where : str
        Dotted name of the table, for messages.
    sample_period_s : float
        The profile's sample period.
    kinematics : DeltaKinematics, optional
        The profile's geometry; **pass it** (the Jacobian and the force sharing
        depend on it).  When omitted the default geometry of
        :class:`DeltaKinematics` (the shipped ``delta_mp_pro``) is used.

    Raises
    ------
    ProfileError
        Unknown key, value out of range, or a model unstable somewhere in the
        workspace (the message names the position and the pole).
    """
    if set(section) == {"delta"} and isinstance(section.get("delta"), dict):
        section, where = section["delta"], f"{where}.delta" if where else "delta"
    check_keys(section, DYNAMICS_KEYS, where, required=sorted(DYNAMICS_KEYS))

    def mass(key: str, positive: bool = False) -> float:
        return get_float(section, key, where, min=0.0, min_inclusive=not positive, max=100.0, unit="kg")

    pos = dict(min=0.0, min_inclusive=False)
    params = DeltaParameters(
        m_c_kg=mass("m_c_kg"),
        m_f_kg=mass("m_f_kg"),
        m1_kg=mass("m1_kg"),
        m2_kg=mass("m2_kg"),
        c_n_s_m=get_float(section, "c_n_s_m", where, min=0.0, unit="N s/m"),
        b_n_s_m=get_float(section, "b_n_s_m", where, min=0.0, unit="N s/m"),
        k_n_m=get_float(section, "k_n_m", where, **pos, unit="N/m"),
        be_n_s_m=get_float_list(section, "be_n_s_m", where, length=3, min=0.0, unit="N s/m"),
        ke_n_m=get_float_list(section, "ke_n_m", where, length=3, **pos, unit="N/m"),
        d0_s2=get_float(section, "d0_per_s2", where, **pos, unit="1/s^2"),
        d1_s=get_float(section, "d1_per_s", where, min=-1e7, max=1e7, unit="1/s"),
        d2_s=get_float(section, "d2_per_s", where, **pos, unit="1/s"),
        delta_mm=get_float_list(section, "delta_mm", where, length=3, min=-1000.0, max=1000.0, unit="mm"),
        de_mm=get_float(section, "de_mm", where, **pos, max=1000.0, unit="mm"),
    )
    if params.carriage_mass_kg <= 0:
        raise ProfileError(f"{where}: the carriage mass m_c_kg + m_f_kg/2 = {params.carriage_mass_kg:g} kg "
                           "must be > 0 (kg)")
    model = DeltaModel(params, kinematics if kinematics is not None else DeltaKinematics(), sample_period_s)
    try:
        model.gqd  # noqa: B018  (validates Gqd's stability)
    except ProfileError as err:
        raise ProfileError(f"{where}: carriage model Gqd: {err.message}") from None
    check_stability(model, where)
    return model
