"""The sampled trajectory as CSV (``t_s,x_mm,y_mm,z_mm,e_mm``) or ``.npz`` with those arrays, streaming.

Written to a temporary file in the destination folder and renamed into place on
:meth:`SamplesWriter.close` (:class:`gcode_fbs.output.atomic.AtomicFile`); :meth:`abort` removes it.
"""

from __future__ import annotations

import pathlib
import tempfile
import zipfile

import numpy as np

from ..errors import OutputError
from ..planning import Chunk
from .atomic import AtomicFile
from .chunk_writer import RunTotals, WriterStats, WrittenRates

__all__ = ["SamplesWriter"]


class SamplesWriter:
    """The sampled trajectory as CSV (``t_s,x_mm,y_mm,z_mm,e_mm``) or ``.npz``, streaming."""

    COLUMNS = ("t_s", "x_mm", "y_mm", "z_mm", "e_mm")

    def __init__(self, dst):
        self.dst = pathlib.Path(dst)
        self.npz = self.dst.suffix.lower() == ".npz"
        self.out = AtomicFile(dst)
        self.n = 0
        if self.npz:
            folder = self.dst.parent if str(self.dst.parent) else pathlib.Path(".")
            self._cols = [tempfile.TemporaryFile(dir=folder) for _ in self.COLUMNS]
        else:
            self.out.fh.write((",".join(self.COLUMNS) + "\n").encode())

    def write_chunk(self, chunk: Chunk) -> None:
        n = len(chunk)
        if n == 0:
            return
        data = np.empty((n, 5))
        data[:, 0] = chunk.t_s
        data[:, 1:4] = chunk.xyz_mm
        data[:, 4] = chunk.e_mm
        if self.npz:
            for j, f in enumerate(self._cols):
                f.write(np.ascontiguousarray(data[:, j], dtype="<f8").tobytes())
        else:
            np.savetxt(self.out.fh, data, fmt=["%.3f", "%.5f", "%.5f", "%.5f", "%.5f"], delimiter=",")
        self.n += n

    def close(self, trailer: list[str] = ()) -> None:
        if self.npz:
            try:
                with zipfile.ZipFile(self.out.fh, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
                    for name, f in zip(self.COLUMNS, self._cols):
                        f.seek(0)
                        with zf.open(name + ".npy", "w", force_zip64=True) as member:
                            np.lib.format.write_array_header_1_0(
                                member, {"descr": "<f8", "fortran_order": False, "shape": (self.n,)}
                            )
                            while True:
                                buf = f.read(1 << 22)
                                if not buf:
                                    break
                                member.write(buf)
                        f.close()
            except OSError as exc:
                self.out.abort()
                raise OutputError(f"cannot write the output: {exc}", path=str(self.dst)) from None
        self.out.commit()

    def abort(self) -> None:
        if self.npz:
            for f in self._cols:
                f.close()
        self.out.abort()

    # -- the ChunkWriter protocol (gcode_fbs.output.chunk_writer)
    def finish(self, totals: RunTotals) -> pathlib.Path:
        """Commit the file (no trailer: the columns are the whole content) and return its path."""
        self.close()
        return self.dst

    def stats(self) -> WriterStats:
        return WriterStats()

    def written_rates(self) -> WrittenRates | None:
        return None
