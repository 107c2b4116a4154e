"""Discrete-time LTI models of one machine axis: modes, continuous or discrete form.

A model is discretised once, when a profile is loaded (zero-order hold unless the
profile gives z-domain coefficients), and from then on is only a pair of
polynomials ``b``, ``a`` used by ``scipy.signal.lfilter``.

Coefficient convention
----------------------
``b`` and ``a`` always have the **same length** ``n + 1`` and ``a[0] == 1``::

    G(z) = (b[0] z^n + b[1] z^(n-1) + ... + b[n]) / (z^n + a[1] z^(n-1) + ... + a[n])
         = (b[0] + b[1] z^-1 + ... + b[n] z^-n) / (1 + a[1] z^-1 + ... + a[n] z^-n)

so descending powers of ``z`` and the ``z^-1`` convention of ``lfilter`` coincide.
A whole-sample delay of ``k`` samples is folded in as ``k`` leading zeros of ``b``
(and ``k`` trailing zeros of ``a``: poles at the origin).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ProfileError
from .kernels import impulse_response, lfilter

__all__ = ["DiscreteLTI", "CartesianDynamics", "modes_to_continuous", "impulse_response", "STABILITY_MARGIN"]

#: A pole counts as unstable when ``|z| >= 1 - STABILITY_MARGIN`` (this also
#: rejects integrators and undamped modes, whose poles sit on the unit circle).
STABILITY_MARGIN = 1e-9


def _frozen(x: np.ndarray) -> np.ndarray:
    x = np.array(x, dtype=float)
    x.setflags(write=False)
    return x


def _trim_leading_zeros(p: np.ndarray) -> np.ndarray:
    nz = np.flatnonzero(p)
    return p[nz[0]:] if nz.size else p[-1:]


def _zoh_tf(num: np.ndarray, den: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.cont2discrete((num, den), dt_s, method="zoh")[:2]``, the same operations in the same
    order (its ``normalize``, ``tf2ss``, the ZOH by ``scipy.linalg.expm`` of the augmented matrix,
    ``ss2tf``), so the coefficients are bit for bit scipy's; without importing ``scipy.signal``
    (~1 s, with ``scipy.stats``), which loading a profile would otherwise pay.  ``den`` has a
    non-zero leading coefficient and ``num`` is not longer (checked by the caller).
    """
    import scipy.linalg  # noqa: PLC0415

    # normalize: divide by den[0], trim numerator columns that are all |.| <= 1e-14 (keep one)
    num2 = np.atleast_2d(np.asarray(num, float))
    den = np.asarray(den, float)
    num2, den = num2 / den[0], den / den[0]
    lead = 0
    for j in range(num2.shape[-1]):
        if np.all(np.abs(num2[:, j]) <= 1e-14):
            lead += 1
        else:
            break
    if lead > 0:
        warnings.warn("Badly conditioned filter coefficients (numerator): the results may be meaningless",
                      RuntimeWarning, stacklevel=3)
        if lead == num2.shape[1]:
            lead -= 1
        num2 = num2[:, lead:]
    # tf2ss: controller canonical form
    M = num2.shape[1]
    K = den.shape[0]
    num2 = np.hstack((np.zeros((num2.shape[0], K - M)), num2))
    D = np.atleast_2d(num2[:, 0])
    if K == 1:
        D = D.reshape(num2.shape)
        A, B, C = np.zeros((1, 1)), np.zeros((1, D.shape[1])), np.zeros((D.shape[0], 1))
    else:
        A = np.r_[-np.array([den[1:]]), np.eye(K - 2, K - 1)]
        B = np.eye(K - 1, 1)
        C = num2[:, 1:] - np.outer(num2[:, 0], den[1:])
        D = D.reshape((C.shape[0], B.shape[1]))
    # zero-order hold: expm of [[A, B], [0, 0]] dt
    n = A.shape[0]
    em = np.vstack((np.hstack((A, B)), np.hstack((np.zeros((B.shape[1], n)), np.zeros((B.shape[1], B.shape[1]))))))
    ms = scipy.linalg.expm(dt_s * em)[:n, :]
    A, B = ms[:, 0:n], ms[:, n:]
    # ss2tf (one input, one output)
    B = B[:, 0:1]
    D = D[:, 0:1]
    den_z = np.poly(A)
    type_test = A[:, 0] + B[:, 0] + C[0, :] + D + 0.0
    num_z = np.empty((D.shape[0], n + 1), type_test.dtype)
    for k in range(D.shape[0]):
        num_z[k] = np.poly(A - np.dot(B, np.atleast_2d(C[k, :]))) + (D[k] - 1) * den_z
    return num_z, den_z


#: poles closer than this are one repeated pole to ``scipy.signal.residue`` / ``invres`` (their ``tol``)
_PF_TOL = 1e-3


def _factors(poles: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """``prod_{j != i} (s - p_j)`` for each simple pole ``p_i`` (each the product of the monomials before it and
    the ones after it, multiplied in scipy's order), and ``prod_j (s - p_j)``."""
    after = [np.array([1])]
    for pole in poles[-1:0:-1]:
        after.append(np.polymul(after[-1], np.array([1, -pole])))
    after.reverse()
    factors = []
    before = np.array([1])
    for pole, suffix in zip(poles, after):
        factors.append(np.polymul(before, suffix))
        before = np.polymul(before, np.array([1, -pole]))
    return factors, before


def partial_fractions(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``scipy.signal.residue(num, den)``: residues ``r``, poles ``p`` (by increasing ``|p|``) and direct term
    ``k`` of ``num(s) / den(s) = sum_i r_i / (s - p_i) + k(s)``, bit for bit.

    Simple poles take the same operations in the same order as scipy (``np.roots``, each residue
    ``num(p_i) / prod_{j != i}(p_i - p_j)`` by ``np.polyval``, divided by ``den[0]``) without importing
    ``scipy.signal`` (~3 s of CPU with ``scipy.stats``, which building the robust solve would otherwise
    pay); poles within twice scipy's grouping tolerance of one another (a repeated pole) go to scipy.
    """
    b = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
    a = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    poles = np.roots(a) if a.size else a
    gaps = np.abs(poles[:, None] - poles[None, :])
    np.fill_diagonal(gaps, np.inf)
    if a.size == 0 or b.size == 0 or (poles.size > 1 and gaps.min() <= 2 * _PF_TOL):
        import scipy.signal  # noqa: PLC0415

        return scipy.signal.residue(num, den)
    if b.size < a.size:
        k = np.empty(0)
    else:
        k, b = np.polydiv(b, a)
    order = np.argsort(abs(poles))
    unique = np.take(poles, order, 0)
    factors, _ = _factors(unique)
    numer = b.astype(unique.dtype)
    residues = np.asarray([np.polyval(numer, p) / np.polyval(f, p) for p, f in zip(unique, factors)])
    poles[:] = unique
    return residues / a[0], poles, k


def from_partial_fractions(r: np.ndarray, p: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.invres(r, p, k)``: ``num``, ``den`` of ``sum_i r_i / (s - p_i) + k(s)``, bit for bit.

    Simple poles (no two neighbours in ``p`` within twice scipy's tolerance) take scipy's operations in
    its order (``den = prod (s - p_i)``, ``num = k den + sum_i r_i prod_{j != i}(s - p_j)``); else scipy.
    """
    r = np.atleast_1d(r)
    p = np.atleast_1d(p)
    k = np.trim_zeros(np.atleast_1d(k), "f")
    if p.size == 0 or (p.size > 1 and np.abs(np.diff(p)).min() <= 2 * _PF_TOL):
        import scipy.signal  # noqa: PLC0415

        return scipy.signal.invres(r, p, k)
    unique = np.asarray([np.mean([pole]) for pole in p])
    factors, den = _factors(unique)
    numer = 0 if len(k) == 0 else np.polymul(k, den)
    for res, factor in zip(r, factors):
        numer = np.polyadd(numer, res * factor)
    return numer, den


def modes_to_continuous(modes: Sequence[tuple[float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """``G(s) = sum_i g_i w_i^2 / (s^2 + 2 z_i w_i s + w_i^2)`` as one ratio of polynomials.

    Parameters
    ----------
    modes : sequence of (freq_hz, damping, gain)
        Natural frequency (Hz), damping ratio and static gain of each mode.

    Returns
    -------
    num, den : ndarray
        s-domain coefficients, descending powers of s.
    """
    if not modes:
        raise ValueError("at least one mode is needed")
    dens = []
    for f_hz, zeta, _ in modes:
        w = 2.0 * math.pi * f_hz
        dens.append(np.array([1.0, 2.0 * zeta * w, w * w]))
    den = np.array([1.0])
    for d in dens:
        den = np.polymul(den, d)
    num = np.zeros(1)
    for i, (f_hz, _, gain) in enumerate(modes):
        w = 2.0 * math.pi * f_hz
        term = np.array([gain * w * w])
        for j, d in enumerate(dens):
            if j != i:
                term = np.polymul(term, d)
        num = np.polyadd(num, term)
    return num, den


def _pole_text(p: complex, dt_s: float) -> str:
    """A discrete pole in words, with its equivalent continuous frequency and damping."""
    z = complex(p)
    text = f"z = {z.real:.6g}{z.imag:+.6g}j (|z| = {abs(z):.6g})"
    if abs(z) > 0:
        s = np.log(z) / dt_s
        wn = abs(s)
        text += f", i.e. s = {s.real:.6g}{s.imag:+.6g}j rad/s ({wn / (2 * math.pi):.4g} Hz)"
    return text


@dataclass(frozen=True, eq=False)
class DiscreteLTI:
    """A stable single-input single-output discrete transfer function.

    Build it with :meth:`from_modes`, :meth:`from_continuous` or :meth:`from_discrete`
    (they check stability); the plain constructor only normalises the arrays.

    Attributes
    ----------
    b, a : ndarray, read-only
        Numerator and denominator, same length, ``a[0] == 1`` (see module doc).
    dt_s : float
        Sample period (s).
    continuous : (num, den) or None
        The s-domain model it was discretised from (without the delay), if any.
    delay_samples : int
        Whole-sample delay folded into ``b``/``a`` (informational).
    """

    b: np.ndarray
    a: np.ndarray
    dt_s: float
    continuous: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    delay_samples: int = 0

    def __post_init__(self) -> None:
        b = np.atleast_1d(np.asarray(self.b, dtype=float)).ravel()
        a = np.atleast_1d(np.asarray(self.a, dtype=float)).ravel()
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            raise ProfileError("transfer function coefficients must be finite numbers")
        a = _trim_leading_zeros(a)
        if a.size == 0 or a[0] == 0.0:
            raise ProfileError("denominator a must have a non-zero leading coefficient")
        b = _trim_leading_zeros(b) if np.any(b) else np.zeros(1)
        if b.size > a.size:
            raise ProfileError(
                f"improper (non-causal) transfer function: numerator degree {b.size - 1} > denominator degree {a.size - 1}"
            )
        # Equal lengths: descending powers of z == the lfilter convention.
        b = np.concatenate([np.zeros(a.size - b.size), b]) / a[0]
        a = a / a[0]
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise ProfileError(f"sample period dt_s = {self.dt_s!r} must be > 0 (s)")
        object.__setattr__(self, "b", _frozen(b))
        object.__setattr__(self, "a", _frozen(a))
        object.__setattr__(self, "dt_s", float(self.dt_s))
        if self.continuous is not None:
            num, den = self.continuous
            object.__setattr__(self, "continuous", (_frozen(num), _frozen(den)))

    # ---- constructors -------------------------------------------------------------
    @classmethod
    def from_discrete(cls, b: Iterable[float], a: Iterable[float], dt_s: float, *, delay_s: float = 0.0) -> DiscreteLTI:
        """A z-domain model given as coefficients in descending powers of ``z``.

        ``b`` shorter than ``a`` is padded on the left (the form of Eq. 2.8).

        Raises
        ------
        ProfileError
            If a pole lies on or outside the unit circle (named in the message).
        """
        base = cls(np.asarray(list(b), float), np.asarray(list(a), float), dt_s)
        return base._delayed(delay_s)._checked()

    @classmethod
    def from_continuous(cls, num: Iterable[float], den: Iterable[float], dt_s: float, *, delay_s: float = 0.0) -> DiscreteLTI:
        """Zero-order-hold discretisation of ``num(s)/den(s)`` (descending powers of s).

        Raises
        ------
        ProfileError
            If the continuous model is improper or has a pole with Re(s) >= 0, or
            the discrete model is unstable.
        """
        num = _trim_leading_zeros(np.asarray(list(num), float))
        den = _trim_leading_zeros(np.asarray(list(den), float))
        if den.size == 0 or den[0] == 0.0 or not np.all(np.isfinite(den)) or not np.all(np.isfinite(num)):
            raise ProfileError("continuous transfer function needs finite coefficients and a non-zero leading denominator")
        if num.size > den.size:
            raise ProfileError(
                f"improper continuous transfer function: numerator degree {num.size - 1} > denominator degree {den.size - 1}"
            )
        for p in np.roots(den):
            if p.real >= 0.0:
                raise ProfileError(
                    f"unstable continuous model: pole at s = {p.real:.6g}{p.imag:+.6g}j rad/s "
                    f"({abs(p) / (2 * math.pi):.4g} Hz) has Re(s) >= 0"
                )
        bd, ad = _zoh_tf(num, den, dt_s)
        base = cls(np.ravel(bd), np.ravel(ad), dt_s, continuous=(num, den))
        return base._delayed(delay_s)._checked()

    @classmethod
    def from_modes(cls, modes: Iterable[Mapping[str, float] | tuple[float, float, float]], dt_s: float,
                   *, delay_s: float = 0.0) -> DiscreteLTI:
        """The sum of second-order modes, discretised with zero-order hold.

        ``G(s) = sum_i gain_i w_i^2 / (s^2 + 2 zeta_i w_i s + w_i^2)``, ``w_i = 2 pi freq_hz_i``.

        Parameters
        ----------
        modes : iterable of mappings ``{"freq_hz", "damping", "gain"}`` or (freq_hz, damping, gain)
            ``gain`` defaults to 1 in a mapping.
        dt_s : float
            Sample period (s).
        delay_s : float
            Pure delay, rounded to whole samples.
        """
        triples = []
        for m in modes:
            if isinstance(m, Mapping):
                triples.append((float(m["freq_hz"]), float(m["damping"]), float(m.get("gain", 1.0))))
            else:
                f_hz, zeta, gain = m
                triples.append((float(f_hz), float(zeta), float(gain)))
        for f_hz, zeta, _ in triples:
            if not (f_hz > 0 and zeta > 0):
                raise ProfileError(f"mode {f_hz} Hz, damping {zeta}: frequency and damping must be > 0")
        num, den = modes_to_continuous(triples)
        return cls.from_continuous(num, den, dt_s, delay_s=delay_s)

    def _delayed(self, delay_s: float) -> DiscreteLTI:
        if not (delay_s >= 0 and math.isfinite(delay_s)):
            raise ProfileError(f"delay_s = {delay_s!r} must be >= 0 (s)")
        k = int(round(delay_s / self.dt_s))
        if k == 0:
            return self
        b = np.concatenate([np.zeros(k), self.b])
        a = np.concatenate([self.a, np.zeros(k)])
        return DiscreteLTI(b, a, self.dt_s, continuous=self.continuous, delay_samples=self.delay_samples + k)

    def _checked(self) -> DiscreteLTI:
        for p in self.poles():
            if abs(p) >= 1.0 - STABILITY_MARGIN:
                raise ProfileError(f"unstable model: pole at {_pole_text(p, self.dt_s)} is not inside the unit circle")
        return self

    # ---- evaluation ---------------------------------------------------------------
    @property
    def order(self) -> int:
        """Degree of the denominator."""
        return self.a.size - 1

    def poles(self) -> np.ndarray:
        """Roots of ``a`` (z-domain)."""
        return np.roots(self.a) if self.a.size > 1 else np.empty(0, complex)

    def zeros(self) -> np.ndarray:
        """Roots of ``b`` (z-domain; leading zeros of ``b`` are not zeros)."""
        b = _trim_leading_zeros(self.b)
        return np.roots(b) if b.size > 1 else np.empty(0, complex)

    def dc_gain(self) -> float:
        """``G(z = 1)``."""
        return float(np.sum(self.b) / np.sum(self.a))

    def freqresp(self, freq_hz: Iterable[float] | float) -> np.ndarray:
        """``G(exp(j 2 pi f dt_s))`` at each frequency (Hz), complex, same shape as ``freq_hz``."""
        f = np.asarray(freq_hz, dtype=float)
        zinv = np.exp(-2j * math.pi * f * self.dt_s)
        # Horner in z^-1: sum_k c_k zinv^k.
        num = np.zeros_like(zinv)
        den = np.zeros_like(zinv)
        for cb, ca in zip(self.b[::-1], self.a[::-1]):
            num = num * zinv + cb
            den = den * zinv + ca
        return num / den

    def filter(self, u: np.ndarray, zi: np.ndarray | None = None, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """Run ``lfilter`` on ``u``; always returns ``(y, zf)``.

        Parameters
        ----------
        u : ndarray
            Input samples (along ``axis``).
        zi : ndarray or None
            Initial state (``lfilter``'s, length ``order``); None: at rest at zero.
        """
        u = np.asarray(u, dtype=float)
        if self.order == 0:
            return self.b[0] * u, np.empty(0)
        if zi is None:
            shape = list(u.shape)
            shape[axis] = self.order
            zi = np.zeros(shape)
        y, zf = lfilter(self.b, self.a, u, axis=axis, zi=zi)
        return y, zf

    def rest_state(self, u0: float) -> np.ndarray:
        """The ``lfilter`` state of this model at rest with constant input ``u0``."""
        if self.order == 0:
            return np.empty(0)
        from scipy.signal import lfilter_zi  # noqa: PLC0415

        return lfilter_zi(self.b, self.a) * float(u0)

    def impulse(self, n: int) -> np.ndarray:
        """The first ``n`` samples of the unit-pulse response."""
        u = np.zeros(int(n))
        if n > 0:
            u[0] = 1.0
        return self.filter(u)[0]

    def step(self, n: int) -> np.ndarray:
        """The first ``n`` samples of the unit-step response."""
        return self.filter(np.ones(int(n)))[0]

    def simulate_from_rest(self, u: np.ndarray) -> np.ndarray:
        """Response to ``u`` of the model at rest at its first sample's value.

        Filters the deviation from ``u[0]`` and adds the static response
        ``dc_gain() * u[0]`` (equal, up to rounding, to starting from
        ``rest_state(u[0])``).
        """
        u = np.asarray(u, dtype=float)
        if u.size == 0:
            return u.copy()
        u0 = u[0]
        return self.filter(u - u0)[0] + self.dc_gain() * u0

    def cascade(self, other: DiscreteLTI) -> DiscreteLTI:
        """The series connection ``self * other`` (same sample period)."""
        if not math.isclose(self.dt_s, other.dt_s, rel_tol=1e-12):
            raise ValueError("cannot cascade models with different sample periods")
        return DiscreteLTI(np.polymul(self.b, other.b), np.polymul(self.a, other.a), self.dt_s,
                           delay_samples=self.delay_samples + other.delay_samples)

    def scaled(self, k: float) -> DiscreteLTI:
        """``k * G``."""
        cont = None if self.continuous is None else (self.continuous[0] * k, self.continuous[1])
        return DiscreteLTI(self.b * k, self.a, self.dt_s, continuous=cont, delay_samples=self.delay_samples)

    def continuous_freqresp(self, freq_hz: Iterable[float] | float) -> np.ndarray:
        """The s-domain model's response at ``s = j 2 pi f`` (delay included); needs ``continuous``."""
        if self.continuous is None:
            raise ValueError("this model was not built from a continuous transfer function")
        num, den = self.continuous
        s = 2j * math.pi * np.asarray(freq_hz, dtype=float)
        return np.polyval(num, s) / np.polyval(den, s) * np.exp(-s * self.delay_samples * self.dt_s)

    def modal_summary(self) -> list[tuple[float, float]]:
        """``(freq_hz, damping)`` of each complex pole pair / real pole (from ``log(z) / dt``).

        Poles at the origin (delays) are skipped.
        """
        out = []
        for p in self.poles():
            if abs(p) < 1e-12 or p.imag < -1e-12:
                continue
            s = np.log(complex(p)) / self.dt_s
            wn = abs(s)
            out.append((wn / (2 * math.pi), -s.real / wn if wn > 0 else 1.0))
        return sorted(out)


@dataclass(frozen=True, eq=False)
class CartesianDynamics:
    """Independent LTI axes of a Cartesian machine: ``axes["x"]``, ``["y"]`` (``["z"]`` if modelled).

    An axis without a model follows its command exactly.
    """

    axes: dict[str, DiscreteLTI]

    def __post_init__(self) -> None:
        unknown = set(self.axes) - {"x", "y", "z"}
        if unknown:
            raise ProfileError(f"unknown axis name(s) {sorted(unknown)}; use x, y, z")
