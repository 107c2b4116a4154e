"""DiscreteLTI: discretisation against scipy, conventions, stability checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.dynamics.lti import DiscreteLTI, modes_to_continuous
from gcode_fbs.errors import ProfileError

DT = 0.001


def _c2d(num, den, dt=DT):
    b, a, _ = signal.cont2discrete((num, den), dt, method="zoh")
    b = np.ravel(b)
    return b / a[0], a / a[0]


@pytest.mark.parametrize("seed", range(8))
def test_from_continuous_matches_cont2discrete(seed):
    rng = np.random.default_rng(seed)
    # random stable 2nd..4th-order systems with random (proper) numerators
    n_modes = int(rng.integers(1, 3))
    den = np.array([1.0])
    for _ in range(n_modes):
        w = 2 * math.pi * rng.uniform(5, 300)
        z = rng.uniform(0.01, 1.5)
        den = np.polymul(den, [1, 2 * z * w, w * w])
    num = rng.normal(size=int(rng.integers(1, den.size + 1))) * den[-1]
    g = DiscreteLTI.from_continuous(num, den, DT)
    b_ref, a_ref = _c2d(num, den)
    b_ref = np.concatenate([np.zeros(a_ref.size - b_ref.size), b_ref])
    np.testing.assert_allclose(g.a, a_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.b, b_ref, rtol=1e-10, atol=1e-14)
    assert g.a[0] == 1.0 and g.b.size == g.a.size


def test_from_modes_is_the_sum_of_modes():
    modes = [(52.8, 0.1, 0.7), (130.0, 0.05, 0.3)]
    g = DiscreteLTI.from_modes([{"freq_hz": f, "damping": z, "gain": k} for f, z, k in modes], DT)
    # independent: discretise each mode separately, ZOH is linear so the responses add
    u = np.random.default_rng(1).normal(size=500)
    y_ref = np.zeros_like(u)
    for f, z, k in modes:
        w = 2 * math.pi * f
        b, a = _c2d([k * w * w], [1, 2 * z * w, w * w])
        y_ref += signal.lfilter(b, a, u)
    y, _ = g.filter(u)
    np.testing.assert_allclose(y, y_ref, atol=1e-10)
    assert g.dc_gain() == pytest.approx(1.0, rel=1e-9)


def test_single_mode_poles_match_continuous_mode():
    f, z = 52.8, 0.1
    g = DiscreteLTI.from_modes([(f, z, 1.0)], DT)
    (fn, zeta), = g.modal_summary()
    assert fn == pytest.approx(f, rel=1e-9)
    assert zeta == pytest.approx(z, rel=1e-9)
    w = 2 * math.pi * f
    expected = np.exp(DT * complex(-z * w, w * math.sqrt(1 - z * z)))
    assert np.min(np.abs(g.poles() - expected)) < 1e-12


def test_freqresp_matches_freqz_and_continuous_near_dc():
    g = DiscreteLTI.from_modes([(46.0, 0.1, 1.0)], DT)
    f = np.array([0.0, 1.0, 10.0, 46.0, 100.0, 400.0])
    _, h = signal.freqz(g.b, g.a, worN=f, fs=1 / DT)
    np.testing.assert_allclose(g.freqresp(f), h, rtol=1e-12, atol=1e-14)
    # near DC the ZOH model is the continuous one plus half a sample of delay
    fl = np.array([0.1, 0.5, 1.0])
    hc = g.continuous_freqresp(fl) * np.exp(-1j * math.pi * fl * DT)
    np.testing.assert_allclose(g.freqresp(fl), hc, rtol=1e-5)


def test_from_discrete_pads_in_descending_powers_of_z():
    # G(z) = 0.5 / (z - 0.5): one sample of delay; lfilter needs b = [0, 0.5]
    g = DiscreteLTI.from_discrete([0.5], [1.0, -0.5], DT)
    np.testing.assert_array_equal(g.b, [0.0, 0.5])
    np.testing.assert_array_equal(g.impulse(4), [0.0, 0.5, 0.25, 0.125])
    # normalisation by a[0]
    g2 = DiscreteLTI.from_discrete([1.0, 1.0], [2.0, -1.0], DT)
    np.testing.assert_allclose(g2.a, [1.0, -0.5])
    np.testing.assert_allclose(g2.b, [0.5, 0.5])
    assert g2.dc_gain() == pytest.approx(2.0)


def test_delay_is_whole_samples():
    g = DiscreteLTI.from_modes([(50.0, 0.2, 1.0)], DT)
    gd = DiscreteLTI.from_modes([(50.0, 0.2, 1.0)], DT, delay_s=0.0031)  # rounds to 3 samples
    assert gd.delay_samples == 3
    h, hd = g.impulse(60), gd.impulse(60)
    np.testing.assert_allclose(hd[3:], h[:-3], atol=1e-15)
    np.testing.assert_array_equal(hd[:3], 0.0)
    f = np.array([5.0, 50.0])
    np.testing.assert_allclose(gd.freqresp(f), g.freqresp(f) * np.exp(-2j * math.pi * f * 3 * DT), rtol=1e-12)


def test_impulse_and_step_agree_with_dimpulse_dstep():
    g = DiscreteLTI.from_modes([(78.9, 0.1, 1.0)], DT)
    sys = (np.trim_zeros(g.b, "f"), g.a, DT)  # dlti: descending powers of z
    _, (yi,) = signal.dimpulse(sys, n=50)
    _, (ys,) = signal.dstep(sys, n=50)
    np.testing.assert_allclose(g.impulse(50), yi.ravel(), atol=1e-14)
    np.testing.assert_allclose(g.step(50), ys.ravel(), atol=1e-14)
    np.testing.assert_allclose(np.cumsum(g.impulse(50)), g.step(50), atol=1e-13)


def test_filter_carries_state_across_chunks():
    g = DiscreteLTI.from_modes([(52.8, 0.1, 1.0), (113.8, 0.25, -0.2)], DT)
    u = np.random.default_rng(3).normal(size=300)
    y_all, _ = g.filter(u)
    y1, z1 = g.filter(u[:117])
    y2, _ = g.filter(u[117:], zi=z1)
    np.testing.assert_allclose(np.concatenate([y1, y2]), y_all, atol=1e-13)


def test_rest_state_is_steady():
    g = DiscreteLTI.from_modes([(52.8, 0.1, 1.0)], DT)
    y, _ = g.filter(np.full(100, 7.0), zi=g.rest_state(7.0))
    np.testing.assert_allclose(y, 7.0, atol=1e-12)
    np.testing.assert_allclose(g.simulate_from_rest(np.full(20, 7.0)), 7.0, atol=1e-12)


def test_unstable_discrete_names_the_pole():
    with pytest.raises(ProfileError, match=r"unstable model: pole at z = 1\.27\+0j \(\|z\| = 1\.27\)"):
        DiscreteLTI.from_discrete([1.0], [1.0, -1.27], DT)
    with pytest.raises(ProfileError, match=r"unstable model: pole at z = 1\+0j"):
        DiscreteLTI.from_discrete([1.0], [1.0, -1.0], DT)  # integrator: on the circle


def test_unstable_continuous_names_the_pole():
    with pytest.raises(ProfileError, match=r"unstable continuous model: pole at s = 5\+0j rad/s"):
        DiscreteLTI.from_continuous([1.0], [1.0, -5.0], DT)


def test_improper_models_rejected():
    with pytest.raises(ProfileError, match="improper"):
        DiscreteLTI.from_continuous([1.0, 0.0, 0.0], [1.0, 1.0], DT)
    with pytest.raises(ProfileError, match="improper"):
        DiscreteLTI.from_discrete([1.0, 0.0, 0.0], [1.0, -0.5], DT)


def test_arrays_are_read_only():
    g = DiscreteLTI.from_modes([(52.8, 0.1, 1.0)], DT)
    with pytest.raises(ValueError):
        g.b[0] = 1.0


def test_modes_to_continuous_static_gain_and_poles():
    num, den = modes_to_continuous([(10.0, 0.3, 2.0), (40.0, 0.1, -1.0)])
    assert num[-1] / den[-1] == pytest.approx(1.0)
    w1, w2 = 2 * math.pi * 10, 2 * math.pi * 40
    expected = np.sort_complex(np.concatenate([np.roots([1, 0.6 * w1, w1 * w1]), np.roots([1, 0.2 * w2, w2 * w2])]))
    np.testing.assert_allclose(np.sort_complex(np.roots(den)), expected, rtol=1e-10)


def test_thesis_table_2_1_2_2_gxx_taken_literally_is_rejected():
    # Eq. 2.8 with Tables 2.1/2.2 (G_xx): b4..b0 over z^5 + a4 z^4 + ... + a0
    b = [0.08, -0.23, 0.24, -0.08, -2.19e-13]
    a = [1.0, -3.58, 4.77, -2.82, 0.62, 1.93e-33]
    with pytest.raises(ProfileError, match=r"unstable model: pole at z = 1\.26777\+0j \(\|z\| = 1\.26777\)"):
        DiscreteLTI.from_discrete(b, a, DT)
    # its stable complex pair is the 52.8 Hz mode REFERENCE §1.1 uses for the x axis
    p = [r for r in np.roots(a) if r.imag > 1e-6][0]
    s = np.log(p) / DT
    assert abs(s) / (2 * math.pi) == pytest.approx(52.8, abs=0.05)


def test_the_zoh_discretisation_is_scipys_bit_for_bit():
    """from_continuous discretises without importing scipy.signal (_zoh_tf): its coefficients equal
    scipy.signal.cont2discrete's exactly on seeded random models (sums of modes, real poles with
    numerators of every length and scale, static gains) at three sample periods."""
    import warnings

    from scipy import signal

    from gcode_fbs.dynamics.lti import _zoh_tf, modes_to_continuous

    rng = np.random.default_rng(20261218)
    for t in range(600):
        k = int(rng.integers(1, 5))
        if t % 3 == 0:
            num, den = modes_to_continuous([(rng.uniform(5, 300), rng.uniform(0.01, 0.9), rng.uniform(0.1, 2))
                                            for _ in range(k)])
        elif t % 11 == 0:
            num, den = np.array([rng.normal()]), np.array([rng.uniform(0.5, 3)])
        else:
            den = np.poly(-rng.uniform(1, 2000, k)) * rng.uniform(0.1, 10)
            m = int(rng.integers(1, k + 2))
            num = rng.normal(size=m) * 10 ** rng.uniform(-16, 6, size=m)  # leading ~0 terms: trimmed
        dt = float(rng.choice([1e-3, 5e-4, 2e-3]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b0, a0, _ = signal.cont2discrete((num, den), dt, method="zoh")
            b1, a1 = _zoh_tf(np.asarray(num, float), np.asarray(den, float), dt)
        assert np.shape(b1) == np.shape(b0) and np.shape(a1) == np.shape(a0)
        assert np.array_equal(b1, b0) and np.array_equal(a1, a0)


def test_impulse_response_is_lfilters_bit_for_bit():
    """The pulse response without scipy.signal equals lfilter's to the last bit: seeded random stable
    filters (real and complex poles, a[0] != 1, b shorter and longer than a) and the shipped models."""
    from gcode_fbs.dynamics.lti import impulse_response
    from gcode_fbs.profiles import load_profile

    rng = np.random.default_rng(0)
    for trial in range(400):
        na, nb = int(rng.integers(2, 8)), int(rng.integers(1, 9))
        r, th = rng.uniform(0.2, 0.999, na - 1), rng.uniform(0.0, math.pi, na - 1)
        a = np.real(np.poly(r * np.exp(1j * th) if trial % 2 else r)) * (rng.uniform(0.5, 2.0) if trial % 3 == 0 else 1.0)
        b = rng.normal(size=nb) * 10.0 ** rng.uniform(-6, 2)
        n = int(rng.integers(1, 400))
        u = np.zeros(n)
        u[0] = 1.0
        assert impulse_response(b, a, n).tobytes() == signal.lfilter(b, a, u).tobytes(), trial
    models = 0
    for name in ("cartesian_generic", "hframe_ender5", "delta_mp_pro"):
        dyn = load_profile(name).dynamics
        for m in (getattr(dyn, k) for k in dir(dyn) if not k.startswith("_")):
            if isinstance(m, DiscreteLTI):
                u = np.zeros(3000)
                u[0] = 1.0
                assert impulse_response(m.b, m.a, 3000).tobytes() == signal.lfilter(m.b, m.a, u).tobytes(), name
                models += 1
    assert models >= 4
    assert impulse_response([0.5, 0.25], [1.0, -0.5], 3).tolist() == [0.5, 0.5, 0.25]  # by hand: y = x/2 + x'/4 + y'/2


def test_partial_fractions_are_scipys_bit_for_bit():
    """residue / invres without scipy.signal (partial_fractions, from_partial_fractions) equal scipy's to the
    last bit on seeded random continuous models (sums of modes, real poles, proper and improper numerators,
    den[0] != 1), on the shipped profiles' continuous models, and through the scaled poles of the robust set;
    a repeated pole goes to scipy and still agrees; and a hand case: 1 / (s (s + 1)) = 1/s - 1/(s + 1)."""
    from gcode_fbs.dynamics.lti import from_partial_fractions, partial_fractions
    from gcode_fbs.profiles import load_profile

    def same(x, y):
        return np.shape(x) == np.shape(y) and np.asarray(x).tobytes() == np.asarray(y).tobytes()

    rng = np.random.default_rng(20261218)
    cases = []
    for t in range(300):
        k = int(rng.integers(1, 5))
        if t % 2:
            num, den = modes_to_continuous([(rng.uniform(5, 300), rng.uniform(0.01, 0.9), rng.uniform(0.1, 2))
                                            for _ in range(k)])
        else:
            den = np.poly(-rng.uniform(1, 2000, k)) * rng.uniform(0.1, 10)
            num = rng.normal(size=int(rng.integers(1, k + 3)))
        cases.append((np.asarray(num, float), np.asarray(den, float)))
    for name in ("cartesian_generic", "hframe_ender5", "delta_mp_pro"):
        dyn = load_profile(name).dynamics
        for m in (getattr(dyn, key) for key in dir(dyn) if not key.startswith("_")):
            if isinstance(m, DiscreteLTI) and m.continuous is not None:
                cases.append(tuple(np.asarray(v, float) for v in m.continuous))
    cases.append((np.array([1.0]), np.poly([-3.0, -3.0, -7.0])))  # a double pole: scipy's path
    for num, den in cases:
        ours, theirs = partial_fractions(num, den), signal.residue(num, den)
        assert all(same(x, y) for x, y in zip(ours, theirs)), (num, den)
        r, p, k = theirs
        p = p * rng.uniform(0.8, 1.2)  # moved poles, as the robust set scales them
        assert all(same(x, y) for x, y in zip(from_partial_fractions(r, p, k), signal.invres(r, p, k))), (num, den)
    r, p, k = partial_fractions([1.0], [1.0, 1.0, 0.0])
    assert np.allclose(sorted(zip(p.real, r.real)), [(-1.0, -1.0), (0.0, 1.0)]) and k.size == 0


def test_kernels_lfilter_is_scipys_bit_for_bit():
    """lfilter without scipy.signal (dynamics.kernels) equals scipy.signal.lfilter to the last bit: seeded
    random stable filters, with and without a state, 1-D and along either axis of a 2-D input, a[0] != 1;
    an FIR filter (len(a) == 1) takes scipy's own path and agrees too."""
    from gcode_fbs.dynamics import kernels

    rng = np.random.default_rng(7)
    for trial in range(200):
        na, nb = int(rng.integers(2, 7)), int(rng.integers(1, 8))
        r, th = rng.uniform(0.2, 0.999, na - 1), rng.uniform(0.0, math.pi, na - 1)
        a = np.real(np.poly(r * np.exp(1j * th))) * (rng.uniform(0.5, 2.0) if trial % 3 == 0 else 1.0)
        b = rng.normal(size=nb)
        order = max(na, nb) - 1
        if trial % 2:
            x, axis, zi = rng.normal(size=int(rng.integers(1, 500))), -1, rng.normal(size=order)
        else:
            axis = int(rng.integers(0, 2))
            x = rng.normal(size=(int(rng.integers(1, 60)), int(rng.integers(1, 5))))
            zi = rng.normal(size=(order, x.shape[1]) if axis == 0 else (x.shape[0], order))
        ours, theirs = kernels.lfilter(b, a, x, axis=axis, zi=zi), signal.lfilter(b, a, x, axis=axis, zi=zi)
        assert all(o.tobytes() == t.tobytes() and o.shape == t.shape for o, t in zip(ours, theirs)), trial
        assert kernels.lfilter(b, a, x, axis=axis).tobytes() == signal.lfilter(b, a, x, axis=axis).tobytes()
    assert kernels._kernel is not None  # the compiled loop was found and passed its check
    x = rng.normal(size=50)
    assert kernels.lfilter([0.5, 0.5], [2.0], x).tobytes() == signal.lfilter([0.5, 0.5], [2.0], x).tobytes()


def test_building_and_running_auto_does_not_import_scipy_signal(tmp_path):
    """Processing a file with each machine's auto mode never imports scipy.signal (~3 s of CPU of import on
    this VM, with scipy.stats): a fresh interpreter runs the CLI on a shipped sample and lists the modules."""
    import pathlib
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parents[2]
    code = ("import sys\nfrom gcode_fbs.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print(sorted(m for m in ('scipy.signal', 'scipy.stats', 'scipy.optimize') if m in sys.modules))")
    for profile, sample in (("hframe_ender5", "hframe_rectangle_baseline.gcode"),
                            ("cartesian_generic", "hframe_rectangle_baseline.gcode"),
                            ("delta_mp_pro", "delta_square_A.gcode")):
        out = tmp_path / f"{profile}.gcode"
        res = subprocess.run([sys.executable, "-c", code, "process", "-q", str(root / "sample_gcode" / sample),
                              "--profile", profile, "-o", str(out)], capture_output=True, text=True, check=True)
        assert out.stat().st_size > 0
        assert res.stdout.strip().splitlines()[-1] == "[]", (profile, res.stdout, res.stderr)
