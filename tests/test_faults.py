"""Faults (issue 8): a killed run, a full disk, a read-only destination never lose the input or leave a partial output.

The writer (gcode_fbs/output/writer.py, ``AtomicFile``) writes ``.<name>.<random>.tmp``
beside the destination and renames it onto the destination only when complete;
a SIGKILL can leave that temporary file (nothing can remove it then), never a
partial file under the destination's name.

Full disk and read-only folder use small tmpfs mounts when the test may mount
(root); otherwise they are emulated in-process (ENOSPC from the output file's
writes, EROFS from creating the temporary file).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import pathlib
import random
import re
import shutil
import signal
import subprocess
import sys
import time

from _reliability import run_cli
from conftest import SLICER_GCODE

CUBE = SLICER_GCODE / "prusaslicer_cube20_marlin2_m83.gcode"


def sha(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def temp_pattern(dst: pathlib.Path) -> re.Pattern:
    return re.compile(re.escape(f".{dst.name}.") + r".+\.tmp")


def leftovers(folder: pathlib.Path, dst: pathlib.Path, src: pathlib.Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p not in (dst, src))


@contextlib.contextmanager
def tmpfs(path: pathlib.Path, options: str):
    """Mount a tmpfs at ``path`` (yields True), or yield False when mounting is not permitted."""
    path.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None or os.geteuid() != 0:
        yield False
        return
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


_REFERENCE: list[bytes] = []


def reference() -> bytes:
    """The complete output of the cube run (computed once, when a test needs it)."""
    if not _REFERENCE:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            dst = pathlib.Path(d) / "cube_out.gcode"
            code, _, err = run_cli(["process", str(CUBE), "-o", str(dst), "--profile", "cartesian_generic",
                                    "--compensation", "none", "-q"])
            assert code == 0, err
            _REFERENCE.append(dst.read_bytes())
    return _REFERENCE[0]


# --------------------------------------------------------------------------- SIGKILL


KILLS = int(os.environ.get("GCODE_FBS_FAULT_KILLS", "3"))


def _kill_run(d: pathlib.Path, k: int, delay: float) -> tuple:
    """One killed run in folder ``d``: k == 0 kills during start-up, else while the output is written."""
    src = d / "cube.gcode"
    shutil.copyfile(CUBE, src)
    digest = sha(src)
    dst = d / "cube_out.gcode"
    proc = subprocess.Popen(
        [sys.executable, "-c", "from gcode_fbs.cli import main; main()", "process", str(src), "-o", str(dst),
         "--profile", "cartesian_generic", "--compensation", "none", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    if k > 0:
        t0 = time.monotonic()
        while proc.poll() is None and not any(temp_pattern(dst).fullmatch(p.name) for p in d.iterdir()):
            if time.monotonic() - t0 > 60:
                break
            time.sleep(0.005)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    return src, digest, dst, err, proc.returncode


def test_sigkill_at_random_moments_leaves_input_intact_and_no_partial_output(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    rng = random.Random(8)
    delays = [rng.uniform(0.0, 0.5)] + [rng.uniform(0.0, 1.0) for _ in range(KILLS - 1)]
    dirs = []
    for k in range(KILLS):
        (tmp_path / f"run{k}").mkdir()
        dirs.append(tmp_path / f"run{k}")
    with ThreadPoolExecutor(KILLS) as pool:
        results = list(pool.map(_kill_run, dirs, range(KILLS), delays))
    outcomes = []
    for d, delay, (src, digest, dst, err, rc) in zip(dirs, delays, results):
        assert sha(src) == digest
        assert b"Traceback" not in err
        left = leftovers(d, dst, src)
        assert all(temp_pattern(dst).fullmatch(n) for n in left), left  # only the writer's temporary file
        if dst.exists():  # finished before the kill: then it is the whole output
            assert dst.read_bytes() == reference()
        outcomes.append((round(delay, 2), rc, dst.exists(), len(left)))
    print(f"\nSIGKILL runs (delay s, return code, output complete, temporary files left): {outcomes}")
    assert any(not done and n_left for _, _, done, n_left in outcomes), "no kill landed while writing"


# --------------------------------------------------------------------------- full disk


class _FullDisk:
    """A file object whose writes fail with ENOSPC once ``room`` bytes have been written."""

    def __init__(self, fh, room: int):
        self._fh, self._room = fh, room

    def write(self, b):
        if len(b) > self._room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(b)
        return self._fh.write(b)

    def __getattr__(self, name):
        return getattr(self._fh, name)


def _check_clear_error(code, err, dst, src, digest, words):
    assert "Traceback" not in err, err
    assert code == 1, err
    lines = [s for s in err.splitlines() if s.strip()]
    assert len(lines) == 1 and lines[0].startswith("gcode-fbs: error: "), err
    assert any(w in lines[0] for w in words), err
    assert not dst.exists()
    assert sha(src) == digest


def test_full_disk_gives_a_clear_error_and_leaves_no_file(tmp_path, monkeypatch):
    src = tmp_path / "cube.gcode"
    shutil.copyfile(CUBE, src)
    digest = sha(src)
    mnt = tmp_path / "small"
    with tmpfs(mnt, "size=64k") as mounted:
        if not mounted:
            from gcode_fbs.output import writer as W

            orig = W.AtomicFile.__init__

            def init(self, dst):
                orig(self, dst)
                self.fh = _FullDisk(self.fh, 64 * 1024)

            monkeypatch.setattr(W.AtomicFile, "__init__", init)
        dst = mnt / "cube_out.gcode"
        code, _, err = run_cli(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic",
                                "--compensation", "none", "-q"])
        _check_clear_error(code, err, dst, src, digest, ("No space left", "ENOSPC"))
        assert list(mnt.iterdir()) == []  # the temporary file was removed too


def test_full_disk_error_names_the_output(tmp_path, monkeypatch):
    from gcode_fbs.output import writer as W

    orig = W.AtomicFile.__init__

    def init(self, dst):
        orig(self, dst)
        self.fh = _FullDisk(self.fh, 4096)

    monkeypatch.setattr(W.AtomicFile, "__init__", init)
    src = tmp_path / "in.gcode"
    src.write_text("G28\n" + "".join(f"G1 X{i % 50} Y{i % 7} F6000\n" for i in range(400)))
    dst = tmp_path / "out.gcode"
    code, _, err = run_cli(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic",
                            "--compensation", "none", "-q"])
    assert code == 1 and f"{dst}" in err and "No space left" in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["in.gcode"]


def test_read_only_destination_gives_a_clear_error(tmp_path, monkeypatch):
    src = tmp_path / "cube.gcode"
    shutil.copyfile(CUBE, src)
    digest = sha(src)
    mnt = tmp_path / "ro"
    with tmpfs(mnt, "ro,size=64k") as mounted:
        if not mounted:
            if os.geteuid() != 0:
                mnt.chmod(0o555)
            else:
                import tempfile

                def mkstemp(*a, **k):
                    raise OSError(errno.EROFS, os.strerror(errno.EROFS))

                monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
        dst = mnt / "cube_out.gcode"
        code, _, err = run_cli(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic",
                                "--compensation", "none", "-q"])
        _check_clear_error(code, err, dst, src, digest, ("Read-only", "Permission denied", "cannot write"))
        assert f"{mnt}" in err


def test_missing_destination_folder_gives_a_clear_error(tmp_path):
    src = tmp_path / "cube.gcode"
    src.write_text("G28\nG1 X10 F600\n")
    digest = sha(src)
    dst = tmp_path / "no" / "such" / "dir" / "out.gcode"
    code, _, err = run_cli(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic",
                            "--compensation", "none", "-q"])
    _check_clear_error(code, err, dst, src, digest, ("cannot write", "No such file"))


# --------------------------------------------------------------------------- the output's mode, --in-place


def test_output_gets_the_usual_file_mode(tmp_path):
    src = tmp_path / "in.gcode"
    src.write_text("G28\nG1 X10 F600\n")
    dst = tmp_path / "out.gcode"
    old = os.umask(0o022)
    try:
        code, _, err = run_cli(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic",
                                "--compensation", "none", "-q"])
    finally:
        os.umask(old)
    assert code == 0, err
    assert dst.stat().st_mode & 0o777 == 0o644


def test_in_place_replaces_the_input_atomically(tmp_path):
    src = tmp_path / "cube.gcode"
    shutil.copyfile(CUBE, src)
    inode = src.stat().st_ino
    code, _, err = run_cli(["process", str(src), "--in-place", "--profile", "cartesian_generic",
                            "--compensation", "none", "-q"])
    assert code == 0, err
    assert src.read_bytes() == reference()
    assert src.stat().st_ino != inode  # renamed onto it, not rewritten in place
    assert [p.name for p in tmp_path.iterdir()] == ["cube.gcode"]
