"""Fast fixed-point formatting of many G1 lines (pure numpy, no I/O).

Formatting floats one by one (``"%.4f" % x``) costs about 0.3 µs a number, and a
compensated print writes a few hundred G1 lines per second of printing, four or five
numbers each: it was the largest cost of ``process``.  Here each number is rounded to
its fixed number of decimals as an integer count, split into integer and fractional
parts, and both parts are looked up in tables of ready-made strings; a line is the
concatenation of its pieces.  The text is the same as ``"%.{d}f"`` would write
(except that a value that rounds to zero is written without a minus sign).

Values whose integer part lies beyond the tables (rare: over 2**17 mm, or an absolute
E past 131 m) and non-finite values fall back to ``%``-formatting, so the result is
always correct.
"""

from __future__ import annotations

import numpy as np

#: integer parts covered by the look-up table (larger ones use %-formatting)
_INT_TABLE_MAX = 1 << 17

_int_table: np.ndarray | None = None
_frac_tables: dict[tuple[int, str], np.ndarray] = {}


def _ints(n: int) -> np.ndarray:
    """Object array of str(0) .. str(n - 1), grown on demand up to ``_INT_TABLE_MAX``."""
    global _int_table
    if _int_table is None or _int_table.shape[0] < n:
        size = 1 << max(10, int(n - 1).bit_length())
        _int_table = np.array([str(i) for i in range(min(size, _INT_TABLE_MAX))], dtype=object)
    return _int_table


def _fracs(decimals: int, suffix: str) -> np.ndarray:
    """Object array of '.000' .. '.999' (``decimals`` digits) each followed by ``suffix``."""
    key = (decimals, suffix)
    tbl = _frac_tables.get(key)
    if tbl is None:
        tbl = np.array(["." + str(i).zfill(decimals) + suffix for i in range(10**decimals)], dtype=object)
        _frac_tables[key] = tbl
    return tbl


def _number_pieces(values: np.ndarray, decimals: int, label: str, suffix: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(label-and-sign, integer part, fraction-and-suffix) pieces of each value.

    Returns object arrays; rows the tables cannot cover come back as one %-formatted
    piece in the first array (the other two '' there).
    """
    n = values.shape[0]
    scale = 10.0**decimals
    ok = np.isfinite(values) & (np.abs(values) < _INT_TABLE_MAX - 1)
    safe = np.where(ok, values, 0.0)
    k = np.rint(safe * scale).astype(np.int64)
    neg = k < 0
    ip, fp = np.divmod(np.abs(k), 10**decimals)
    lab = np.full(n, label, dtype=object)
    lab[neg] = label + "-"
    ints = _ints(int(ip.max(initial=0)) + 1)[ip]
    fr = _fracs(decimals, suffix)[fp]
    if not ok.all():
        bad = np.flatnonzero(~ok)
        tpl = f"{label}%.{decimals}f{suffix}"
        lab[bad] = [tpl % v for v in values[bad].tolist()]
        ints[bad] = ""
        fr[bad] = ""
    return lab, ints, fr


def g1_pieces(vals: np.ndarray, changed: np.ndarray, decimals: tuple[int, int, int, int, int]) -> np.ndarray:
    """The G1 lines for rows of ``vals`` as an (n, 16) object array of string pieces.

    ``vals`` columns are X, Y, Z, E, F (file units); ``changed[:, c]`` says whether
    axis c (X, Y, Z, E) is written on that row; a row with no axis written is all ''.
    ``"".join(pieces[a:b].ravel().tolist())`` is the text of lines a .. b-1, each
    ``G1 [X..] [Y..] [Z..] [E..] F..\\n``.
    """
    n = vals.shape[0]
    out = np.empty((n, 16), dtype=object)
    live = changed.any(axis=1)
    out[:, 0] = "G1"
    for c, ax in enumerate("XYZE"):
        lab, ints, fr = _number_pieces(vals[:, c], decimals[c], " " + ax)
        skip = ~changed[:, c]
        lab[skip] = ""
        ints[skip] = ""
        fr[skip] = ""
        out[:, 1 + 3 * c] = lab
        out[:, 2 + 3 * c] = ints
        out[:, 3 + 3 * c] = fr
    lab, ints, fr = _number_pieces(vals[:, 4], decimals[4], " F", "\n")
    out[:, 13] = lab
    out[:, 14] = ints
    out[:, 15] = fr
    if not live.all():
        out[~live] = ""
    return out


def join_pieces(pieces: np.ndarray) -> str:
    """The text of a block of :func:`g1_pieces` rows."""
    return "".join(pieces.ravel().tolist())
