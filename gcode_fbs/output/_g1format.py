"""Fast fixed-point formatting of many G1 lines (pure numpy, no I/O).

Formatting floats one by one (``"%.4f" % x``) costs about 0.3 µs a number, and a
compensated print writes a few hundred G1 lines per second of printing, four or five
numbers each: it was the largest cost of ``process``.  Here each number is rounded to
its fixed number of decimals as an integer count and split into an integer and a
fractional part; both parts are looked up in tables of ready-made byte strings
(``b" X-12"``, ``b".3400"``), copied into one fixed-width record per line, and the
records' padding (NUL bytes, which G-code text never contains) is squeezed out.
Every step is a numpy loop: about 0.2 µs a line.  Where every integer part is under
2**16 (always, but for an absolute E past 65 m) the strings are at most 8 bytes and the
tables are read as ``uint64``: each field is then one integer gather into an (n, 11)
``uint64`` record, and the fractional and integer parts come from float arithmetic on
the rounded counts (exact below 2**53) rather than from integer division.

The text is what ``"%.{d}f"`` writes, except that a value that rounds to zero is
written without a minus sign.  A block holding a value the tables cannot cover
(non-finite, or an integer part of 2**17 or more, e.g. an absolute E past 131 m) is
%-formatted line by line instead, so the result is always correct.
"""

from __future__ import annotations

import numpy as np

#: integer parts covered by the look-up tables (larger ones use %-formatting)
_INT_TABLE_MAX = 1 << 17

#: integer parts covered by the 8-byte tables of the fast path (" X-65535" is 8 bytes)
_PACKED_MAX = 1 << 16

#: label -> table: label + str(i) for i < size, then label + '-' + str(i - size), then b''
_head_tables: dict[str, np.ndarray] = {}
_frac_tables: dict[tuple[int, bytes], np.ndarray] = {}  # b'.000' .. b'.999' + suffix, then b''

_AXES = ("X", "Y", "Z", "E")


def _heads(label: str, n: int) -> np.ndarray:
    """Label-sign-integer strings for integer parts below ``n`` (2 * size + 1 entries)."""
    tbl = _head_tables.get(label)
    if tbl is None or (tbl.shape[0] - 1) // 2 < n:
        size = min(1 << max(8, int(n - 1).bit_length()), _INT_TABLE_MAX)
        digits = np.arange(size).astype(f"S{len(str(size - 1))}")  # str(i), as bytes (numpy, not a Python loop)
        tbl = np.concatenate([np.char.add(label.encode(), digits), np.char.add((label + "-").encode(), digits),
                              np.array([b""])]).astype(f"S{len(label) + 1 + len(str(size - 1))}")
        _head_tables[label] = tbl
    return tbl


def _fracs(decimals: int, suffix: bytes) -> np.ndarray:
    """b'.000' .. b'.999' (``decimals`` digits) each followed by ``suffix``, then b''."""
    key = (decimals, suffix)
    tbl = _frac_tables.get(key)
    if tbl is None and decimals < 1:
        tbl = np.array([b"." + str(i).zfill(decimals).encode() + suffix for i in range(10**decimals)] + [b""])
    elif tbl is None:  # the same strings built as a byte matrix: 10**decimals of them, a Python loop was slow
        i = np.arange(10**decimals)
        width = 1 + decimals + len(suffix)
        buf = np.zeros((i.size + 1, width), np.uint8)  # the last row: b'' (all padding)
        buf[:-1, 0] = ord(".")
        for j in range(decimals):
            buf[:-1, 1 + j] = (i // 10 ** (decimals - 1 - j)) % 10 + ord("0")
        if suffix:
            buf[:-1, 1 + decimals:] = np.frombuffer(suffix, np.uint8)
        tbl = buf.view(f"S{width}").ravel()
        _frac_tables[key] = tbl
    return tbl


_packed_heads: dict[str, np.ndarray] = {}
_packed_fracs: dict[tuple[int, bytes], np.ndarray] = {}
_G1_WORD = np.frombuffer(b"G1".ljust(8, b"\0"), np.uint64)[0]


def _heads_u64(label: str, n: int) -> np.ndarray:
    """:func:`_heads` for integer parts below ``n <= 2**16``, each entry NUL-padded to 8 bytes, as uint64."""
    tbl = _packed_heads.get(label)
    if tbl is None or (tbl.shape[0] - 1) // 2 < n:
        size = min(1 << max(8, int(n - 1).bit_length()), _PACKED_MAX)
        digits = np.arange(size).astype(f"S{len(str(size - 1))}")
        tbl = np.concatenate([np.char.add(label.encode(), digits), np.char.add((label + "-").encode(), digits),
                              np.array([b""])]).astype("S8").view(np.uint64)
        _packed_heads[label] = tbl
    return tbl


def _fracs_u64(decimals: int, suffix: bytes) -> np.ndarray:
    """:func:`_fracs` with each entry NUL-padded to 8 bytes, as uint64 (``1 + decimals + len(suffix) <= 8``)."""
    key = (decimals, suffix)
    tbl = _packed_fracs.get(key)
    if tbl is None:
        tbl = _fracs(decimals, suffix).astype("S8").view(np.uint64)
        _packed_fracs[key] = tbl
    return tbl


def _packed(vals: np.ndarray, changed: np.ndarray, decimals: tuple, live: np.ndarray) -> np.ndarray | None:
    """The (n, 11) uint64 records of the lines (NUL-padded fields: G1, then head and fraction of
    X, Y, Z, E, F), or None when an integer part is 2**16 or more (or a field would not fit)."""
    n = vals.shape[0]
    counts = []
    for c in range(5):
        scale = 10.0 ** decimals[c]
        k = np.rint(vals[:, c] * scale)  # the count of the last decimal, as :func:`_indices` rounds it
        a = np.abs(k)
        top = float(a.max(initial=0.0))
        if not top < _PACKED_MAX * scale or 1 + decimals[c] + (c == 4) > 8:
            return None
        counts.append((k, a, scale, top))
    rec = np.empty((n, 11), np.uint64)
    rec[:, 0] = _G1_WORD
    for c, (k, a, scale, top) in enumerate(counts):
        ip = np.floor(a / scale)  # exact: a < 2**16 * scale, so a / scale is far from the next integer
        fp = a - ip * scale
        last = c == 4
        heads = _heads_u64(" " + _AXES[c] if not last else " F", int(np.floor(top / scale)) + 1)  # = ip.max() + 1
        fracs = _fracs_u64(decimals[c], b"\n" if last else b"")
        hi = ip.astype(np.intp)
        neg = k < 0
        if neg.any():
            hi[neg] += (heads.shape[0] - 1) // 2
        fi = fp.astype(np.intp)
        if not last:
            skip = ~changed[:, c]
            hi[skip] = heads.shape[0] - 1
            fi[skip] = fracs.shape[0] - 1
        np.take(heads, hi, out=rec[:, 1 + 2 * c], mode="clip")
        np.take(fracs, fi, out=rec[:, 2 + 2 * c], mode="clip")
    if not live.all():
        rec[~live] = 0
    return rec


def _indices(values: np.ndarray, decimals: int, skip: np.ndarray | None, label: str, suffix: bytes):
    """Table rows (head, fraction) of each value; b'' rows where ``skip``."""
    k = np.rint(values * 10.0**decimals).astype(np.int64)
    ip, fp = np.divmod(np.abs(k), 10**decimals)
    heads = _heads(label, int(ip.max(initial=0)) + 1)
    fracs = _fracs(decimals, suffix)
    ip[k < 0] += (heads.shape[0] - 1) // 2
    if skip is not None:
        ip[skip] = heads.shape[0] - 1
        fp[skip] = fracs.shape[0] - 1
    return heads, ip, fracs, fp


class G1Block:
    """The G1 lines for the rows of ``vals``; ``text(a, b)`` is the bytes of lines a .. b-1.

    ``vals`` columns are X, Y, Z, E, F (file units, ``decimals`` digits each);
    ``changed[:, c]`` says whether axis c (X, Y, Z, E) is written on that row; a row with
    no axis written has no line (its text is b'').  Each line is
    ``G1 [X..] [Y..] [Z..] [E..] F..`` and a newline.  ``live``, when the caller has it,
    is ``changed.any(axis=1)`` (the rows with a line).
    """

    __slots__ = ("_rec", "_lines")

    def __init__(self, vals: np.ndarray, changed: np.ndarray, decimals: tuple[int, int, int, int, int],
                 live: np.ndarray | None = None) -> None:
        n = vals.shape[0]
        self._rec = None
        self._lines = None
        if n == 0:
            self._lines = []
            return
        if live is None:
            live = changed[:, 0] | changed[:, 1] | changed[:, 2] | changed[:, 3]  # columns: a row reduction is slower
        if not (np.isfinite(vals).all() and np.abs(vals).max() < _INT_TABLE_MAX - 1):
            self._lines = [_slow_line(r, ch, decimals) if any(ch) else b"" for r, ch in zip(vals.tolist(), changed.tolist())]
            return
        packed = _packed(vals, changed, decimals, live)
        if packed is not None:
            self._rec = packed
            return
        parts = []
        for c, ax in enumerate(_AXES):
            parts.append(_indices(vals[:, c], decimals[c], ~changed[:, c], " " + ax, b""))
        parts.append(_indices(vals[:, 4], decimals[4], None, " F", b"\n"))
        fields = [("g", "S2")]
        for c, (heads, _, fracs, _) in enumerate(parts):
            fields += [(f"h{c}", heads.dtype), (f"f{c}", fracs.dtype)]
        rec = np.empty(n, dtype=fields)
        rec["g"] = b"G1"
        for c, (heads, ip, fracs, fp) in enumerate(parts):
            rec[f"h{c}"] = heads[ip]
            rec[f"f{c}"] = fracs[fp]
        if not live.all():
            rec[~live] = np.zeros(1, dtype=fields)
        self._rec = rec

    def __len__(self) -> int:
        return self._rec.shape[0] if self._rec is not None else len(self._lines)

    def text(self, a: int = 0, b: int | None = None) -> bytes:
        if self._rec is None:
            return b"".join(self._lines[a:b])
        return self._rec[a:b].tobytes().translate(None, b"\0")  # the padding out (C, ~7x a numpy mask)


def _slow_line(row: list, changed: list, decimals: tuple) -> bytes:
    parts = ["G1"]
    for c, ax in enumerate(_AXES):
        if changed[c]:
            text = f"%.{decimals[c]}f" % row[c]
            if text.startswith("-") and float(text) == 0.0:
                text = text[1:]
            parts.append(ax + text)
    parts.append("F" + f"%.{decimals[4]}f" % row[4])
    return (" ".join(parts) + "\n").encode()
