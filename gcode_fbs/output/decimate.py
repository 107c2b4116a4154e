"""Decimation of a sampled trajectory into straight constant-speed segments (pure numpy).

The firmware executes a G1 segment at constant speed, so between two kept
samples ``a`` and ``b`` the executed trajectory is the linear interpolation in
*time* of ``p[a]`` and ``p[b]``.  Its error at a sample ``i`` in between obeys the
discrete bound (the discrete Green's function of the second difference sums to
``(i-a)(b-i)/2 <= B^2/8``, ``B = b - a``)::

    |p[i] - lerp(p[a], p[b])| <= B^2 / 8 * max_{a<k<b} |p[k+1] - 2 p[k] + p[k-1]|

so a block whose bound is within the tolerance is within it.  Blocks are tried
dyadically: ``base * 2^l`` samples aligned to the span's start, largest first
(a block that fails the bound, or has a forced break inside, is split in two);
``base`` is the shortest segment allowed (the cap on segments per second).  The
work is O(n): the maxima of every level come from the level below.
"""

from __future__ import annotations

import numpy as np

_BLOCK = 8192  #: rows per block of the elementwise passes (L2-sized: 8192 x 4 doubles = 256 kB)


def second_difference(pos: np.ndarray) -> np.ndarray:
    """``|p[k+1] - 2 p[k] + p[k-1]|`` per sample (0 at both ends): Euclidean over the first
    three columns, max-abs with any further column."""
    pos = np.asarray(pos, dtype=float)
    n = pos.shape[0]
    out = np.zeros(n)
    if n < 3:
        return out
    kx = min(pos.shape[1], 3)
    # in blocks of rows that stay in cache (a pass over a whole chunk per operation is memory-bound)
    buf = np.empty((min(_BLOCK, n - 2), pos.shape[1]))
    for lo in range(1, n - 1, _BLOCK):
        hi = min(lo + _BLOCK, n - 1)
        d2 = buf[:hi - lo]
        np.multiply(pos[lo:hi], 2.0, out=d2)  # pos[2:] - 2 pos[1:-1] + pos[:-2], in that order, in one buffer
        np.subtract(pos[lo + 1:hi + 1], d2, out=d2)
        d2 += pos[lo - 1:hi - 1]
        r = out[lo:hi]
        np.multiply(d2[:, 0], d2[:, 0], out=r)  # column by column: row reductions of an (n, 4) array are slower
        for k in range(1, kx):
            r += d2[:, k] * d2[:, k]
        np.sqrt(r, out=r)
        for k in range(kx, pos.shape[1]):
            np.maximum(r, np.abs(d2[:, k]), out=r)
    return out


def decimate(
    pos: np.ndarray,
    tolerance: float,
    *,
    base_samples: int = 1,
    forced: np.ndarray | None = None,
    max_level: int = 12,
    passes: int = 3,
    curvature: np.ndarray | None = None,
) -> np.ndarray:
    """Indices of the samples to keep as segment end points.

    Parameters
    ----------
    pos : ndarray, shape (n, k)
        Equally spaced samples (e.g. x, y, z, e in mm).
    tolerance : float
        Largest allowed deviation of the interpolation from any sample; the
        Euclidean norm over the first ``min(k, 3)`` columns and the absolute value of
        each further column are bounded separately.
    base_samples : int
        Shortest segment, in sample intervals (>= 1).  Base blocks are kept even
        when they exceed the tolerance (the segment-rate cap wins).
    forced : ndarray of bool, shape (n,), optional
        Samples that must be kept.
    max_level : int
        Longest dyadic block is ``base_samples * 2**max_level`` intervals.
    passes : int
        Rounds of merging neighbouring segments whose union passes the bound.
    curvature : ndarray, shape (n,), optional
        :func:`second_difference` of ``pos``, if already computed.

    Returns
    -------
    ndarray of int64
        Sorted kept indices, always including 0 and ``n - 1``.
    """
    pos = np.asarray(pos, dtype=float)
    n = pos.shape[0]
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    mark, c, f, _ = _tree(pos, tolerance, max(1, int(base_samples)), forced, max_level, curvature)
    m = n - 1
    return _merge(np.flatnonzero(mark[: m + 1]), c[: m + 1], f[: m + 1], tolerance, passes)


def _tree(pos: np.ndarray, tolerance: float, b: int, forced: np.ndarray | None, max_level: int,
          curvature: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """The dyadic descent of :func:`decimate` (``n >= 3``): the kept samples before the merge (a mask
    over the padded samples), the padded curvature and forced masks, and what :func:`_coarse_mark`
    needs: ``(levels, M, F, bottom)``, ``bottom`` the pair blocks (``b == 1``) the descent split."""
    n = pos.shape[0]
    m = n - 1
    # |second difference| per interior sample (xyz Euclidean, other columns max-abs, scaled alike).
    curv = second_difference(pos)[1:-1] if curvature is None else curvature[1:-1]
    levels = 0
    while levels < max_level and b * 2 ** (levels + 1) <= m:
        levels += 1
    top = b * 2**levels
    nblocks_top = -(-m // top)
    total = nblocks_top * top  # padded interval count
    # Per-sample arrays padded to `total + 1` samples; beyond the end: infinite curvature.
    c = np.full(total + 1, np.inf)
    c[1:m] = curv
    c[0] = 0.0
    f = np.zeros(total + 1, dtype=bool)
    if forced is not None:
        f[:n] = forced
    if b > 1:  # level 0: the interior of each base block, by strided columns (a row reduction over b - 1 is slow)
        m0 = c[1:total:b].copy()
        f0 = f[1:total:b].copy()
        for j in range(2, b):
            np.maximum(m0, c[j:total:b], out=m0)
            f0 |= f[j:total:b]
        M, F = [m0], [f0]
        done = 0
    else:
        # single intervals have no interior; a pair's is its middle sample (c >= 0, so max(0, c) is c)
        M = [np.zeros(0), c[1:total:2]]
        F = [np.zeros(0, dtype=bool), f[1:total:2]]
        done = 1
    for lev in range(done, levels):
        B = b * 2**lev
        mid = c[B : total : 2 * B]  # the shared sample between siblings
        M.append(np.maximum(np.maximum(M[-1][0::2], M[-1][1::2]), mid))
        F.append(F[-1][0::2] | F[-1][1::2] | f[B : total : 2 * B])
    kept = [np.array([0, m], dtype=np.int64)]
    cand = np.arange(nblocks_top, dtype=np.int64)  # block numbers at the current level
    bottom = np.zeros(0, dtype=np.int64)
    for lev in range(levels, -1, -1):
        B = b * 2**lev
        if lev == 0:
            starts = cand * B
            kept.append(starts[starts < m])
            break
        ok = (~F[lev][cand]) & (M[lev][cand] * (B * B / 8.0) <= tolerance)
        kept.append(cand[ok] * B)
        bad = cand[~ok]
        if B == 2:
            bottom = bad
        kids = np.empty(2 * bad.size, dtype=np.int64)
        kids[0::2] = 2 * bad
        kids[1::2] = 2 * bad + 1
        cand = kids[kids * (B // 2) < m]
    mark = np.zeros(total + 1, dtype=bool)  # sorted union of the kept indices
    for k in kept:
        mark[k] = True
    if forced is not None:
        mark[:n] |= forced[:n]
    return mark, c, f, (levels, M, F, bottom)


def _coarse_mark(fine_mark: np.ndarray, c: np.ndarray, f: np.ndarray, info: tuple, m: int, tolerance: float,
                 max_level: int) -> np.ndarray | None:
    """The kept mask of :func:`_tree` with ``b = 2`` from its run with ``b = 1`` (same ``pos``, ``forced``,
    ``max_level``), or None when the padding differs (then run it).

    Both descents walk one dyadic tree of blocks aligned to sample 0 (a block's interior maximum and
    forced flag do not depend on ``b``: the padding beyond the end is infinite either way), so they
    keep the same starts except at its two ends: at the bottom, a pair block that fails the bound
    is split into two single intervals with ``b = 1`` (its middle sample kept too), and kept whole
    with ``b = 2``; at the top, ``b = 2`` may start one level higher (blocks of ``2 * 2**max_level``),
    where a block that passes keeps only its start, while ``b = 1`` keeps its two halves' starts
    (they pass: a half's interior is inside the block's).  Forced samples stay in both.
    """
    levels, M, F, bottom = info
    levels2 = 0
    while levels2 < max_level and 2 * 2 ** (levels2 + 1) <= m:
        levels2 += 1
    top1, top2 = 2**levels, 2 * 2**levels2
    total1 = fine_mark.shape[0] - 1
    if top2 == top1:
        extra = None
    elif top2 == 2 * top1 and -(-m // top2) * top2 == total1:  # one level more, the same padded length
        B = top1
        mid = c[B : total1 : 2 * B]
        ok = ~(F[levels][0::2] | F[levels][1::2] | f[B : total1 : 2 * B])
        ok &= np.maximum(np.maximum(M[levels][0::2], M[levels][1::2]), mid) * (top2 * top2 / 8.0) <= tolerance
        extra = np.flatnonzero(ok) * top2 + B
    else:
        return None
    if top1 >= 2 and bottom.size:
        mids = 2 * bottom + 1
        mids = mids[mids < m]
    else:
        mids = np.zeros(0, dtype=np.int64)
    if extra is not None and extra.size:
        mids = np.concatenate([mids, extra])
    if mids.size == 0:
        return fine_mark
    drop = mids[~f[mids]]
    if drop.size == 0:
        return fine_mark
    out = fine_mark.copy()
    out[drop] = False
    return out


def _decimate_pair(pos: np.ndarray, tolerance: float, forced: np.ndarray | None, curvature: np.ndarray | None,
                   max_level: int = 12, passes: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """``decimate(pos, ..., base_samples=1)`` and ``decimate(pos, ..., base_samples=2)`` from one descent
    (:func:`_coarse_mark`); the second is the first (the same array) when their kept samples agree."""
    n = pos.shape[0]
    if n <= 2:
        out = np.arange(n, dtype=np.int64)
        return out, out
    m = n - 1
    mark1, c, f, info = _tree(pos, tolerance, 1, forced, max_level, curvature)
    fine = _merge(np.flatnonzero(mark1[: m + 1]), c[: m + 1], f[: m + 1], tolerance, passes)
    mark2 = _coarse_mark(mark1, c, f, info, m, tolerance, max_level)
    if mark2 is None:
        return fine, decimate(pos, tolerance, base_samples=2, forced=forced, curvature=curvature,
                              max_level=max_level, passes=passes)
    if mark2 is mark1:
        return fine, fine
    return fine, _merge(np.flatnonzero(mark2[: m + 1]), c[: m + 1], f[: m + 1], tolerance, passes)


def _merge(keep: np.ndarray, c: np.ndarray, f: np.ndarray, tolerance: float, passes: int) -> np.ndarray:
    """Merge neighbouring segments whose union still satisfies the bound (the dyadic grid
    cannot tile every length: 3 * 2^l blocks leave a staircase at the end of a straight).

    ``c[0]`` must be 0 (the caller's padded curvature, which it owns); each round pairs
    segment i with i + 1 for every i of one parity (strided views, no index arrays)."""
    if keep.size < 3:
        return keep
    a, b = keep[:-1], keep[1:]
    # Max |d2| strictly inside each segment (0 for one-interval segments), kept up to date
    # as segments merge: the union's is the max of both and of the shared sample's.
    inner = np.zeros(a.size)
    long = b - a > 1
    if np.any(long):
        inner[long] = _inner_max(c, a[long], b[long])
    for _ in range(passes):
        changed = False
        for parity in (0, 1):
            k = keep.size
            if k < 3:
                return keep
            # segment i (i = parity, parity + 2, ... < k - 2) and i + 1 share keep[i + 1]
            mid = keep[parity + 1 : k - 1 : 2]
            span = (keep[parity + 2 : k : 2] - keep[parity : k - 2 : 2]).astype(float)
            first = inner[parity : k - 2 : 2]
            mm = np.maximum(np.maximum(first, inner[parity + 1 : k - 1 : 2]), c[mid])
            ok = (~f[mid]) & (mm * span * span / 8.0 <= tolerance)
            if np.any(ok):
                first[ok] = mm[ok]  # a view: writes inner
                stay = np.ones(k, dtype=bool)
                stay[parity + 1 : k - 1 : 2] = ~ok
                keep = keep[stay]
                inner = inner[stay[:-1]]  # segment i + 1 went into segment i
                changed = True
        if not changed:
            break
    return keep


def _inner_max(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max(c[a+1 : b]) for each pair (b - a >= 2, b < len(c)), vectorised with reduceat."""
    idx = np.empty(2 * a.size, dtype=np.int64)
    idx[0::2] = a + 1
    idx[1::2] = b
    return np.maximum.reduceat(c, idx)[0::2]  # the odd entries (c[b:a'+1]) are not used


def interpolation_error(pos: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Deviation of the piecewise-linear interpolation through ``pos[keep]`` at every sample.

    ``keep`` must start at 0 and end at ``n - 1`` (as :func:`decimate` returns).

    Returns
    -------
    ndarray, shape (n, k)
        ``pos - interp`` per column.
    """
    pos = np.asarray(pos, dtype=float)
    keep = np.asarray(keep, dtype=np.int64)
    n = pos.shape[0]
    if keep.size < 2:
        return np.zeros_like(pos)
    lengths = np.diff(keep)
    a = np.repeat(keep[:-1], lengths)  # segment start of samples 0 .. n-2
    b = np.repeat(keep[1:], lengths)
    idx = np.arange(n - 1)
    w = ((idx - a) / (b - a))[:, None]
    out = np.empty_like(pos)
    out[:-1] = pos[:-1] - (pos[a] + (pos[b] - pos[a]) * w)
    out[-1] = 0.0
    return out


def max_deviation(pos: np.ndarray, keep: np.ndarray, tolerance: float, curvature: np.ndarray | None = None) -> float:
    """Largest deviation of the interpolation through ``pos[keep]`` from the samples (Euclidean).

    Exact on the segments whose bound (module docs) exceeds ``tolerance`` (those the
    segment-rate cap or a forced break left long); elsewhere the bound, which is
    within the tolerance.  Cheaper than :func:`interpolation_error` on long runs.
    ``pos`` is (n, k >= 3): the first three columns are measured (pass the whole contiguous
    array rather than a column view: its rows are gathered faster).  ``curvature`` may be
    :func:`second_difference` of the full samples (xyz and e): it bounds the xyz one.
    """
    pos = np.asarray(pos, dtype=float)
    keep = np.asarray(keep, dtype=np.int64)
    n = pos.shape[0]
    if n < 3 or keep.size < 2:
        return 0.0
    c = second_difference(pos[:, :3]) if curvature is None else curvature  # any upper bound of it will do
    a, b = keep[:-1], keep[1:]
    long = b - a > 1
    bound = np.zeros(a.size)
    if np.any(long):
        span = (b[long] - a[long]).astype(float)
        bound[long] = _inner_max(c, a[long], b[long]) * span * span / 8.0
    worst = float(bound[bound <= tolerance].max(initial=0.0))
    over = np.nonzero(bound > tolerance)[0]
    if over.size:
        # Exactly, at the samples inside the segments whose bound exceeds the tolerance.
        sa, sb = a[over], b[over]
        inner = sb - sa - 1
        seg = np.repeat(np.arange(over.size), inner)
        first = np.cumsum(inner) - inner
        idx = np.arange(seg.size) - first[seg] + sa[seg] + 1
        # row gathers by np.take (a fancy index is several times slower), then the xyz columns
        p0, p1 = np.take(pos, sa, axis=0)[:, :3], np.take(pos, sb, axis=0)[:, :3]
        w = ((idx - sa[seg]) / (sb - sa)[seg])[:, None]
        e = np.take(pos, idx, axis=0)[:, :3] - (p0[seg] + (p1 - p0)[seg] * w)
        worst = max(worst, float(np.sqrt(np.einsum("ij,ij->i", e, e)).max(initial=0.0)))
    return worst


def decimate_rate_capped(
    pos: np.ndarray,
    tolerance: float,
    *,
    min_mean_samples: float,
    window: int = 16,
    forced: np.ndarray | None = None,
    curvature: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`decimate` under a cap on the segment *rate* rather than on each segment.

    No ``window`` consecutive segments may take fewer than ``window * min_mean_samples``
    sample intervals (a firmware's look-ahead buffer absorbs bursts shorter than that;
    Marlin's holds 16 blocks).  Decimates at one-sample resolution; where a window
    breaks the cap, that stretch is decimated again with shortest blocks of
    ``ceil(min_mean_samples)`` samples; if the cap still does not hold, the whole run is.
    Forced points always stay (they may break the cap locally).
    """
    pos = np.asarray(pos, dtype=float)
    if curvature is None:
        curvature = second_difference(pos)
    need = window * min_mean_samples
    base = max(1, int(np.ceil(min_mean_samples - 1e-9)))
    if base == 2:  # both from one descent (the shortest blocks of 2 samples: e.g. 600 segments/s at 1 kHz)
        fine, coarse = _decimate_pair(pos, tolerance, forced, curvature)
    else:
        fine = decimate(pos, tolerance, base_samples=1, forced=forced, curvature=curvature)
        coarse = decimate(pos, tolerance, base_samples=base, forced=forced, curvature=curvature) if base > 1 else fine
    if fine.size <= window or np.all(fine[window:] - fine[:-window] >= need - 1e-9):
        # Both honour the cap; the dyadic grids differ, so take the shorter if it also
        # honours the tolerance everywhere.
        if coarse.size < fine.size and max_deviation(pos, coarse, tolerance, curvature) <= tolerance:
            return coarse
        return fine
    bad = np.nonzero(fine[window:] - fine[:-window] < need - 1e-9)[0]
    n = pos.shape[0]
    # Sample stretches covered by offending windows (widened by one window each side).
    mark = np.zeros(n + 1, dtype=np.int64)
    lo = fine[np.maximum(bad - window, 0)]
    hi = fine[np.minimum(bad + 2 * window, fine.size - 1)]
    np.add.at(mark, lo, 1)
    np.add.at(mark, hi + 1, -1)
    inside = np.cumsum(mark)[:n] > 0
    mark = np.zeros(n, dtype=bool)  # sorted union of the two
    mark[fine[~inside[fine]]] = True
    mark[coarse[inside[coarse]]] = True
    out = np.flatnonzero(mark)
    if out.size > window and np.any(out[window:] - out[:-window] < need - 1e-9):
        return coarse  # the joints of the two are still too dense: the coarse split everywhere
    return out
