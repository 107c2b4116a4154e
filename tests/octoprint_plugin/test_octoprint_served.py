"""The plugin in a real OctoPrint server, as a user meets it (needs ``gcode-fbs[octoprint]``).

One ``octoprint serve`` on 127.0.0.1 with a private base folder under tmp, the
bundled virtual printer and a watched folder, driven through its REST API with a
user's API key: first start without a machine, bad settings, uploads (bytes equal
to the command line's), the watched folder, a bad file, a print in progress, and a
shutdown in the middle of a conversion.  Every wait is bounded; the server is
stopped at the end.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("octoprint", reason="OctoPrint is not installed (pip install 'gcode-fbs[octoprint]')")
requests = pytest.importorskip("requests")

REPO = pathlib.Path(__file__).resolve().parents[2]
API_KEY = "GCODEFBSTESTKEY0123456789ABCDEF0"
SALT, PASSWORD = "0123456789abcdef0123456789abcdef", "test-password"
PROFILE, MODE = "cartesian_generic", "fbs"
START_TIMEOUT_S = 120.0
CONVERT_TIMEOUT_S = 180.0


def part_gcode(layers: int, size_mm: float = 100.0) -> bytes:
    """A square-spiral part: ``layers`` x 10 perimeters (about 67 s of motion a layer)."""
    lines = ["; test part", "G21", "G90", "M83", "G28", "G1 Z0.3 F600"]
    for layer in range(layers):
        lines.append(f"G1 Z{0.3 + 0.2 * layer:.2f} F600")
        for i in range(10):
            a, b = 20 + 2 * i, 20 + size_mm - 2 * i
            lines += [f"G1 X{a} Y{a} F6000", f"G1 X{b} Y{a} E2.0 F3000", f"G1 X{b} Y{b} E2.0", f"G1 X{a} Y{b} E2.0",
                      f"G1 X{a} Y{a} E2.0"]
    lines.append("M84")
    return ("\n".join(lines) + "\n").encode()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``octoprint serve`` in a child process on a private base folder."""

    def __init__(self, root: pathlib.Path):
        self.root = root
        self.base = root / "base"
        self.watched = root / "watched"
        self.uploads = self.base / "uploads"
        self.data = self.base / "data" / "gcode_fbs"
        self.log = self.base / "logs" / "octoprint.log"
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.base.mkdir(parents=True)
        self.watched.mkdir()
        disabled = ["tracking", "announcements", "achievements", "backup", "discovery", "errortracking",
                    "gcodeviewer", "pluginmanager", "classicwebcam", "health_check", "softwareupdate", "pi_support"]
        config = {
            "server": {"firstRun": False, "onlineCheck": {"enabled": False}, "pluginBlacklist": {"enabled": False},
                       "seenWizards": {"corewizard": 4}},
            "accessControl": {"salt": SALT},
            "folder": {"watched": str(self.watched)},
            "feature": {"pollWatched": True},
            "plugins": {"_disabled": disabled, "virtual_printer": {"enabled": True}},
        }
        # JSON is YAML: no yaml writer needed.
        (self.base / "config.yaml").write_text(json.dumps(config))
        # OctoPrint's legacy password hash (sha512 of password + salt) is still accepted at login.
        password = hashlib.sha512((PASSWORD + SALT).encode()).hexdigest()
        users = {"admin": {"active": True, "apikey": API_KEY, "groups": ["admins", "users"], "password": password,
                           "permissions": [], "roles": ["user", "admin"], "settings": {}}}
        (self.base / "users.yaml").write_text(json.dumps(users))

    # ---------------------------------------------------------------- process
    def start(self) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
        # OctoPrint started with a multithreaded BLAS (this suite sets one thread for
        # itself): the plugin's conversions must still use one, as the CLI does.
        env["OPENBLAS_NUM_THREADS"] = env["MKL_NUM_THREADS"] = "4"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "octoprint", "serve", "--iknowwhatimdoing", "--basedir", str(self.base),
             "--host", "127.0.0.1", "--port", str(self.port)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"octoprint exited with {self.proc.returncode}"
            try:
                if requests.get(self.url + "/api/plugin/gcode_fbs", headers=self.headers, timeout=2).ok:
                    return
            except requests.RequestException:
                pass
            time.sleep(0.5)
        raise AssertionError("octoprint did not start in time")

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)  # OctoPrint's own shutdown (plugins' on_shutdown)
        try:
            self.proc.wait(60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)

    # ---------------------------------------------------------------- REST
    @property
    def headers(self) -> dict:
        return {"X-Api-Key": API_KEY}

    def get(self, path: str, **kw):
        r = requests.get(self.url + path, headers=self.headers, timeout=30, **kw)
        r.raise_for_status()
        return r.json()

    def post(self, path: str, body: dict, ok=(200, 201, 204)):
        r = requests.post(self.url + path, headers=self.headers, json=body, timeout=30)
        assert r.status_code in ok, (r.status_code, r.text)
        return r.json() if r.content else None

    def status(self) -> dict:
        return self.get("/api/plugin/gcode_fbs")

    def set_plugin(self, **values) -> dict:
        return self.post("/api/settings", {"plugins": {"gcode_fbs": values}})["plugins"]["gcode_fbs"]

    def upload(self, name: str, data: bytes) -> str:
        r = requests.post(self.url + "/api/files/local", headers=self.headers, files={"file": (name, data)}, timeout=60)
        assert r.status_code in (200, 201), (r.status_code, r.text)
        return r.json()["files"]["local"]["path"]

    def wait_result(self, path: str, statuses=("done", "failed"), after: float = 0.0, timeout_s=CONVERT_TIMEOUT_S):
        """The newest result for ``path`` with one of ``statuses`` recorded after ``after``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = [r for r in self.status()["results"] if r["path"] == path and r["status"] in statuses
                     and r["at"] > after]
            if found:
                return found[-1]
            time.sleep(0.5)
        raise AssertionError(f"no {statuses} result for {path} in {timeout_s} s: {self.status()}")

    def wait_for(self, predicate, what: str, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.3)
        raise AssertionError(f"timed out waiting for {what}")

    def log_lines(self) -> list[str]:
        return [ln for ln in self.log.read_text(errors="replace").splitlines() if "octoprint.plugins.gcode_fbs" in ln]

    def file_bytes(self, path: str) -> bytes:
        return (self.uploads / path).read_bytes()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("octoprint-served"))
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def cli_bytes(tmp_path: pathlib.Path, data: bytes, profile: str, mode: str) -> bytes:
    """The same file through ``gcode-fbs process`` (a separate process, as a user runs it)."""
    src, dst = tmp_path / "cli_in.gcode", tmp_path / "cli_out.gcode"
    src.write_bytes(data)
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    subprocess.run([sys.executable, "-c", "from gcode_fbs.cli import main; main()", "process", str(src), "-o", str(dst),
                    "--profile", profile, "--compensation", mode, "-q"], check=True, env=env, timeout=300)
    return dst.read_bytes()


# ---------------------------------------------------------------------- the tests, in the order a user meets them


def test_the_page_renders_the_settings_and_start_logs_no_warnings(server):
    with requests.Session() as web:
        web.get(server.url + "/", timeout=120)  # the login page sets the CSRF cookie
        csrf = next(v for k, v in web.cookies.items() if k.startswith("csrf_token"))
        login = web.post(server.url + "/api/login", json={"user": "admin", "pass": PASSWORD, "remember": False},
                         headers={"X-CSRF-Token": csrf}, timeout=30)
        assert login.ok, login.text
        page = web.get(server.url + "/", timeout=120)
    assert page.ok and 'id="settings_plugin_gcode_fbs"' in page.text and "Which machine is this?" in page.text
    assert "plugin/gcode_fbs/static/js/gcode_fbs.js" in page.text or "packed_plugins" in page.text
    text = server.log.read_text(errors="replace")
    plugin_lines = [ln for ln in text.splitlines() if "gcode_fbs" in ln or "gcode-fbs" in ln]
    assert not [ln for ln in plugin_lines if "autoescape" in ln or "is_api_protected" in ln], plugin_lines


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed (JavaScript syntax check)")
def test_page_script_parses():
    js = REPO / "gcode_fbs" / "octoprint_plugin" / "static" / "js" / "gcode_fbs.js"
    subprocess.run(["node", "--check", str(js)], check=True, timeout=60)


def test_first_start_asks_for_the_machine_and_refuses_bad_settings(server):
    st = server.status()
    assert st["profile"] == "" and "no machine profile chosen" in st["problem"]
    assert any("not converting yet: no machine profile chosen" in ln for ln in server.log_lines())
    # a file added now waits, with a logged reason, instead of being converted for the wrong machine
    t0 = time.time()
    path = server.upload("early.gcode", part_gcode(1))
    held = server.wait_result(path, ("refused",), after=t0 - 1, timeout_s=30)
    assert "no machine profile chosen" in held["message"]
    assert [h["path"] for h in server.status()["held"]] == ["early.gcode"]
    assert not (server.uploads / "early_fbs.gcode").exists()
    # a misspelt profile and a mode the machine does not have: refused, not stored
    assert server.set_plugin(profile="hframe_ender6")["profile"] == ""
    assert "unknown profile 'hframe_ender6'" in server.status()["settings_error"]
    assert server.set_plugin(profile="hframe_ender5", compensation="lpv")["profile"] == ""
    st = server.status()
    assert "'lpv' does not apply to a hframe machine" in st["settings_error"] and st["compensation"] == "auto"
    log = server.log_lines()
    assert any("settings not saved" in ln and "hframe_ender6" in ln for ln in log)
    assert any("settings not saved" in ln and "'lpv'" in ln for ln in log)
    # the choices the page offers: shipped profiles with their kinds, modes per kind
    choices = server.post("/api/plugin/gcode_fbs", {"command": "choices"})
    kinds = {p["value"]: p["kind"] for p in choices["profiles"]}
    assert kinds["hframe_ender5"] == "hframe" and kinds[PROFILE] == "cartesian"
    assert "lpv" not in [m["value"] for m in choices["modes"]["hframe"]]
    assert "fbs-racking" in [m["value"] for m in choices["modes"]["hframe"]]
    # a valid choice is stored and applies at once: the held file is converted
    t1 = time.time()
    assert server.set_plugin(profile=PROFILE, compensation=MODE)["profile"] == PROFILE
    done = server.wait_result(path, after=t1 - 1)
    assert done["status"] == "done" and done["output"] == "early_fbs.gcode", done
    assert server.status()["held"] == [] and server.status()["settings_error"] is None


def test_upload_gives_the_cli_bytes_and_is_reported(server, tmp_path):
    data = part_gcode(2)
    t0 = time.time()
    path = server.upload("cube.gcode", data)
    done = server.wait_result(path, after=t0 - 1)
    assert done["status"] == "done", done
    out = server.file_bytes("cube_fbs.gcode")
    assert server.file_bytes(path) == data  # the original is untouched
    assert out == cli_bytes(tmp_path, data, PROFILE, MODE)  # one BLAS thread, the same pipeline call
    assert done["output_bytes"] == len(out) and done["size_ratio"] == round(len(out) / len(data), 1)
    meta = server.get("/api/files/local/cube_fbs.gcode")["gcode_fbs"]
    assert meta["source"] == "cube.gcode" and meta["profile"] == PROFILE and meta["compensation"] == MODE
    log = server.log_lines()
    assert any("queued cube.gcode" in ln for ln in log)
    assert any(f"done cube.gcode: converted to cube_fbs.gcode; compensation {MODE}" in ln for ln in log)
    assert any("skipped cube_fbs.gcode: already converted" in ln for ln in log)  # never converted twice
    assert not (server.uploads / "cube_fbs_fbs.gcode").exists()
    # a re-upload removes the out-of-date result at once, then converts again
    t1 = time.time()
    server.upload("cube.gcode", part_gcode(3))
    server.wait_for(lambda: any("removed cube_fbs.gcode: its source cube.gcode was replaced" in ln
                                for ln in server.log_lines()), "the old result to go", 30)
    assert server.wait_result("cube.gcode", after=t1)["status"] == "done"
    assert server.file_bytes("cube_fbs.gcode") != out
    assert list((server.data / "tmp").iterdir()) == []


def test_watched_folder_files_are_converted(server):
    t0 = time.time()
    (server.watched / "dropped.gcode").write_bytes(part_gcode(1))
    done = server.wait_result("dropped.gcode", after=t0 - 1)
    assert done["status"] == "done" and (server.uploads / "dropped_fbs.gcode").is_file()
    assert any("queued dropped.gcode" in ln for ln in server.log_lines())


def test_bad_file_fails_cleanly_in_log_and_api(server):
    bad = part_gcode(1).replace(b"M84\n", b"G1 X900 Y20 F6000\nM84\n")  # far outside the travel
    t0 = time.time()
    path = server.upload("bad.gcode", bad)
    failed = server.wait_result(path, after=t0 - 1)
    assert failed["status"] == "failed"
    assert failed["message"].startswith("bad.gcode:") and "outside the machine's travel" in failed["message"]
    assert str(server.root) not in failed["message"]  # no server paths
    assert failed in server.status()["failed"]
    assert any(" - ERROR - failed bad.gcode: bad.gcode:" in ln for ln in server.log_lines())
    assert not (server.uploads / "bad_fbs.gcode").exists() and server.file_bytes(path) == bad


def test_a_print_in_progress_is_never_touched_and_retried_after(server):
    server.post("/api/connection", {"command": "connect", "port": "VIRTUAL", "baudrate": 115200})
    server.wait_for(lambda: server.get("/api/connection")["current"]["state"] == "Operational", "the virtual printer")
    # print the result of cube.gcode (thousands of G1 lines: about a minute on the virtual printer)
    server.post("/api/files/local/cube_fbs.gcode", {"command": "select", "print": True})
    server.wait_for(lambda: server.get("/api/job")["state"].startswith("Printing"), "the print to start")
    printed = server.file_bytes("cube_fbs.gcode")
    # no waiting for the print (applies without a restart): the job is refused, held, logged
    assert server.set_plugin(defer_while_printing=False)["defer_while_printing"] is False
    t0 = time.time()
    server.upload("cube.gcode", part_gcode(1))
    refused = server.wait_result("cube.gcode", ("refused",), after=t0 - 1, timeout_s=60)
    assert "printing cube_fbs.gcode; not overwriting it" in refused["message"]
    assert server.file_bytes("cube_fbs.gcode") == printed  # neither removed nor replaced
    assert [h["path"] for h in server.status()["held"]] == ["cube.gcode"]
    assert any(" - WARNING - refused cube.gcode: the printer is printing cube_fbs.gcode" in ln for ln in server.log_lines())
    # the print ends: the held file is converted
    t1 = time.time()
    server.post("/api/job", {"command": "cancel"})
    done = server.wait_result("cube.gcode", after=t1 - 1)
    assert done["status"] == "done" and server.file_bytes("cube_fbs.gcode") != printed
    server.set_plugin(defer_while_printing=True)
    server.post("/api/connection", {"command": "disconnect"})


def test_shutdown_mid_conversion_resumes_at_the_next_start(server):
    data = part_gcode(8)
    t0 = time.time()
    path = server.upload("big.gcode", data)
    server.wait_for(lambda: (server.status()["running"] or {}).get("phase") == "converting", "the conversion to start")
    assert list((server.data / "tmp").iterdir())  # its temporary folder exists now
    server.stop()
    assert list((server.data / "tmp").iterdir()) == []  # and is gone with the job
    assert sorted(p.name for p in server.uploads.iterdir()) == sorted(
        [".metadata.json", "big.gcode", "bad.gcode", "cube.gcode", "cube_fbs.gcode", "dropped.gcode",
         "dropped_fbs.gcode", "early.gcode", "early_fbs.gcode"])
    state = json.loads((server.data / "queue.json").read_text())
    assert state["queued"] == state["interrupted"] == [["local", "big.gcode"]]  # stopped by the plugin's on_shutdown
    # (OctoPrint 1.11 logs nothing once its shutdown has begun, so the next start says it)
    server.start()
    done = server.wait_result(path, after=t0)
    assert done["status"] == "done" and (server.uploads / "big_fbs.gcode").is_file()
    log = server.log_lines()
    assert any("interrupted by the last shutdown: big.gcode" in ln for ln in log)
    assert any("queued again after a restart: big.gcode" in ln for ln in log)
    assert "interrupted" not in json.loads((server.data / "queue.json").read_text())
    assert server.file_bytes(path) == data
