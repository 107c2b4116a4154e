"""The table-driven G1 formatter against Python's own %-formatting, value by value."""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs.output._g1format import G1Block

DECIMALS = (4, 4, 4, 5, 3)


def reference(vals: np.ndarray, changed: np.ndarray) -> bytes:
    out = []
    for row, ch in zip(vals.tolist(), changed.tolist()):
        if not any(ch):
            continue
        parts = ["G1"]
        for c, ax in enumerate("XYZE"):
            if ch[c]:
                text = f"%.{DECIMALS[c]}f" % row[c]
                if text.startswith("-") and float(text) == 0.0:
                    text = text[1:]  # the formatter writes no sign on a value that rounds to zero
                parts.append(ax + text)
        parts.append("F" + f"%.{DECIMALS[4]}f" % row[4])
        out.append(" ".join(parts) + "\n")
    return "".join(out).encode()


def random_block(seed: int, n: int = 3000, big: bool = False):
    rng = np.random.default_rng(seed)
    scale = rng.choice([1e-6, 1e-3, 1.0, 300.0, 5e4], size=(n, 5))
    vals = rng.standard_normal((n, 5)) * scale
    for c in range(4):
        vals[:, c] = np.round(vals[:, c], DECIMALS[c])  # the writer formats values it rounded
    vals[:, 4] = np.abs(vals[:, 4])
    if big:
        vals[rng.random(n) < 0.01, 3] = 2.5e5  # absolute E past the look-up table
    changed = rng.random((n, 4)) < 0.7
    return vals, changed


@pytest.mark.parametrize("seed", range(5))
def test_matches_percent_formatting(seed):
    vals, changed = random_block(seed)
    assert G1Block(vals, changed, DECIMALS).text() == reference(vals, changed)


def test_values_past_the_tables_fall_back_to_percent_formatting():
    vals, changed = random_block(7, big=True)
    assert G1Block(vals, changed, DECIMALS).text() == reference(vals, changed)


@pytest.mark.parametrize("big", [False, True])
def test_any_range_of_lines(big):
    vals, changed = random_block(9, n=200, big=big)
    block = G1Block(vals, changed, DECIMALS)
    whole = block.text()
    assert len(block) == 200
    for a, b in ((0, 1), (0, 57), (57, 199), (199, 200), (200, 200)):
        assert block.text(a, b) == reference(vals[a:b], changed[a:b])
        assert block.text(0, a) + block.text(a) == whole
    assert whole.count(b"\n") == int(changed.any(axis=1).sum())


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("top", [3e4, 1.2e5])
def test_both_table_paths_match_percent_formatting(seed, top):
    """Values under 2**16 take the 8-byte (uint64) tables, an absolute E up to 2**17 the wide ones:
    both write what %-formatting writes, every range of lines too."""
    from gcode_fbs.output import _g1format  # noqa: PLC0415

    rng = np.random.default_rng(20 + seed)
    n = 2000
    vals = rng.uniform(-1.0, 1.0, (n, 5)) * rng.choice([1e-5, 0.01, 1.0, 300.0, 3e4], size=(n, 5))
    vals[:, 3] = np.sort(rng.uniform(0.0, top, n))  # absolute E
    vals[rng.random(n) < 0.1, :4] = -0.0
    for c in range(4):
        vals[:, c] = np.round(vals[:, c], DECIMALS[c])
    vals[:, 4] = np.abs(vals[:, 4])
    changed = rng.random((n, 4)) < 0.7
    live = changed.any(axis=1)
    assert (_g1format._packed(vals, changed, DECIMALS, live) is None) == (top > 65536)
    block = G1Block(vals, changed, DECIMALS)
    assert block.text() == reference(vals, changed)
    for a, b in ((0, 1), (3, 1000), (1999, 2000)):
        assert block.text(a, b) == reference(vals[a:b], changed[a:b])


def test_non_finite_values_are_written_as_python_writes_them():
    vals = np.array([[np.nan, 1.0, 2.0, np.inf, 100.0], [1.0, -np.inf, 0.0, 0.0, np.nan]])
    changed = np.array([[True, True, False, True], [True, True, False, False]])
    assert G1Block(vals, changed, DECIMALS).text() == b"G1 Xnan Y1.0000 Einf F100.000\nG1 X1.0000 Y-inf Fnan\n"


@pytest.mark.parametrize("decimals", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("suffix", [b"", b"\n"])
def test_fraction_table_is_each_number_zero_padded(decimals, suffix):
    """The numpy-built table holds exactly the strings str(i).zfill(d) would give, then b''."""
    from gcode_fbs.output import _g1format  # noqa: PLC0415

    tbl = _g1format._fracs(decimals, suffix)
    assert tbl.shape == (10**decimals + 1,)
    assert tbl.dtype.itemsize == 1 + decimals + len(suffix)
    assert tbl[-1] == b""
    for i in np.random.default_rng(decimals).integers(0, 10**decimals, 400).tolist() + [0, 10**decimals - 1]:
        assert tbl[i] == b"." + str(i).zfill(decimals).encode() + suffix


@pytest.mark.parametrize("n", [1, 256, 257, 5000, 1 << 17])
def test_head_table_is_label_sign_integer(n):
    from gcode_fbs.output import _g1format  # noqa: PLC0415

    _g1format._head_tables.pop(" Q", None)
    tbl = _g1format._heads(" Q", n)
    size = (tbl.shape[0] - 1) // 2
    assert size >= min(n, 1 << 17) and size in (256, 512, 8192, 1 << 17)
    assert tbl[-1] == b""
    for i in np.random.default_rng(n).integers(0, size, 300).tolist() + [0, size - 1]:
        assert tbl[i] == f" Q{i}".encode() and tbl[size + i] == f" Q-{i}".encode()
    _g1format._head_tables.pop(" Q", None)
