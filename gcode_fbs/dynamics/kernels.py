"""``scipy.signal.lfilter`` without importing ``scipy.signal``: its compiled loop, and a pure-Python pulse response.

Importing ``scipy.signal`` runs its whole package (``scipy.stats`` and the docstring parsing
of its array-API decorators with it): about 3 s of CPU on a 2-core VM, longer than the
compensation of a short print.  The recursive filter itself is one compiled function,
``scipy.signal._sigtools._linear_filter``, which ``lfilter`` calls unchanged when ``len(a) > 1``.
:func:`lfilter` loads that extension module from its file (without its package's
``__init__``), checks it once against the pure-Python pulse response (which the tests hold
bit for bit to ``lfilter``'s), and calls it as ``lfilter`` does; any other case, or a
scipy whose kernel is missing or differs, takes ``scipy.signal.lfilter`` itself.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Callable

import numpy as np

_MODULE = "scipy.signal._sigtools"
_kernel: Callable | None = None
_checked = False


def impulse_response(b: np.ndarray, a: np.ndarray, n_samples: int) -> np.ndarray:
    """``scipy.signal.lfilter(b, a, u)`` for the unit pulse ``u`` of ``n_samples`` (``len(a) > 1``), bit for bit,
    without importing ``scipy.signal`` (which building an FBS compensator would otherwise pay).

    The same operations in the same order as ``lfilter``'s direct form II transposed (scipy's
    ``_linear_filter``: ``b`` and ``a`` zero-padded to one length and divided by ``a[0]``; each sample
    ``y = z[0] + b[0] x``, ``z[i] = z[i + 1] + x b[i + 1] - y a[i + 1]``, the last ``z = x b[-1] - y a[-1]``),
    in Python floats (IEEE doubles, no fused multiply-add, as the compiled loop).  A loop over the
    samples: meant for the few thousand samples of an impulse response, not for filtering a path.
    """
    b = np.atleast_1d(np.asarray(b, dtype=float))
    a = np.atleast_1d(np.asarray(a, dtype=float))
    if a.size < 2:
        raise ValueError("impulse_response needs a recursive filter (len(a) > 1)")
    order = max(b.size, a.size)
    bb = np.zeros(order)
    aa = np.zeros(order)
    bb[: b.size] = b
    aa[: a.size] = a
    a0 = aa[0]
    bl = (bb / a0).tolist()
    al = (aa / a0).tolist()
    n = int(n_samples)
    out = [0.0] * n
    z = [0.0] * (order - 1)
    b0 = bl[0]
    mid = range(order - 2)
    for k in range(n):
        x = 1.0 if k == 0 else 0.0
        y = z[0] + b0 * x
        for i in mid:
            z[i] = z[i + 1] + x * bl[i + 1] - y * al[i + 1]
        z[-1] = x * bl[-1] - y * al[-1]
        out[k] = y
    return np.array(out, dtype=float)


def _load_kernel() -> Callable | None:
    """``_linear_filter`` from scipy's compiled ``_sigtools``, or None where that is not possible."""
    if _MODULE in sys.modules:
        return getattr(sys.modules[_MODULE], "_linear_filter", None)
    import scipy  # noqa: PLC0415  (the package root only: ~0.1 s)

    folder = os.path.join(os.path.dirname(scipy.__file__), "signal")
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, "_sigtools" + suffix)
        if os.path.exists(path):
            loader = importlib.machinery.ExtensionFileLoader(_MODULE, path)
            spec = importlib.util.spec_from_file_location(_MODULE, path, loader=loader)
            if spec is None:
                return None
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            return getattr(module, "_linear_filter", None)
    return None


def _kernel_or_none() -> Callable | None:
    """The checked kernel (loaded and checked on first use), or None: use ``scipy.signal.lfilter``."""
    global _kernel, _checked
    if not _checked:
        _checked = True
        try:
            kernel = _load_kernel()
            if kernel is not None:
                b, a = np.array([0.0, 0.02, 0.013]), np.array([1.0, -1.71, 0.74])
                pulse = np.zeros(64)
                pulse[0] = 1.0
                y, zf = kernel(b, a, pulse, -1, np.zeros(2))
                if y.tobytes() == impulse_response(b, a, 64).tobytes() and zf.shape == (2,):
                    _kernel = kernel
        except Exception:  # noqa: BLE001  (any failure: the public function, never a wrong number)
            _kernel = None
    return _kernel


def lfilter(b, a, x, axis: int = -1, zi=None):
    """``scipy.signal.lfilter(b, a, x, axis, zi)``, bit for bit (the same compiled loop, the same arguments)."""
    b = np.atleast_1d(b)
    a = np.atleast_1d(a)
    kernel = _kernel_or_none() if (a.ndim == 1 and a.size > 1 and b.ndim == 1 and b.size > 0) else None
    if kernel is None:
        from scipy.signal import lfilter as public  # noqa: PLC0415

        return public(b, a, x, axis=axis, zi=zi)
    x = np.asarray(x)
    if zi is None:
        return kernel(b, a, x, axis)
    return kernel(b, a, x, axis, np.asarray(zi))
