"""OctoPrint plugin: convert G-code added to OctoPrint with gcode-fbs in the background.

Installed by ``pip install "gcode-fbs[octoprint]"`` and registered through the
``octoprint.plugin`` entry point (``gcode_fbs = "gcode_fbs.octoprint_plugin"``).

Every G-code file OctoPrint adds to its local storage (an upload, a file from the
watched folder, a copy or move, a file another plugin adds) is queued; a background
thread converts it in a child process (:mod:`.child`: the command line's numerical
settings, hence its bytes) with the profile and compensation chosen in the plugin's
settings, sends progress to the page, and adds the result beside the original as
``<name>_fbs.gcode`` tagged with the ``gcode_fbs`` metadata key.  Every outcome is
logged to ``octoprint.log`` and listed by ``GET /api/plugin/gcode_fbs``.  Results
are never converted again; a file being printed is never touched (it is retried
when the print ends); the queue survives a restart (see :mod:`.worker`).

Importing this package without OctoPrint installed defines only the plugin's
name, so ``gcode_fbs.octoprint_plugin.worker`` stays importable for tests.
"""

from __future__ import annotations

import os
import threading

from .jobs import METADATA_KEY, metadata_for, result_path  # noqa: F401
from .worker import ConversionWorker  # noqa: F401

__plugin_name__ = "gcode-fbs"
__plugin_pythoncompat__ = ">=3.11,<4"

DEFAULT_SETTINGS = {
    "enabled": True,
    # No default machine: converting an H-frame's files with a Cartesian profile
    # would be silently wrong.  Until one is chosen, files wait (held, logged).
    "profile": "",
    "compensation": "auto",
    "defer_while_printing": True,
}
#: Events after which a held job may go through.
_PRINT_END = ("PrintDone", "PrintFailed", "PrintCancelled")
#: FileAdded operations that make a new file to convert.
_ADD_OPERATIONS = ("add", "copy", "move", None)

#: Set in the environment of a conversion process (:mod:`.child`), which needs none of
#: OctoPrint (importing it costs more than a second).
CHILD_MARK = "GCODE_FBS_OCTOPRINT_CHILD"

_op_plugin = None
if not os.environ.get(CHILD_MARK):
    try:  # OctoPrint is an optional extra
        import octoprint.plugin as _op_plugin
        from octoprint.events import Events as _Events
    except ImportError:  # pragma: no cover - exercised where OctoPrint is absent
        _op_plugin = None


if _op_plugin is not None:

    class GcodeFbsPlugin(
        _op_plugin.StartupPlugin,
        _op_plugin.ShutdownPlugin,
        _op_plugin.EventHandlerPlugin,
        _op_plugin.SettingsPlugin,
        _op_plugin.TemplatePlugin,
        _op_plugin.AssetPlugin,
        _op_plugin.SimpleApiPlugin,
    ):
        """Queue added files, convert them in a child process, add the results as new files."""

        def __init__(self):
            super().__init__()
            self.worker: ConversionWorker | None = None
            self.settings_error: str | None = None
            self._worker_lock = threading.Lock()

        # ------------------------------------------------------------ folders
        def user_profile_dir(self) -> str:
            """Where a user puts their own profile ``.toml`` files (offered in the settings)."""
            path = os.path.join(self.get_plugin_data_folder(), "profiles")
            os.makedirs(path, exist_ok=True)
            return path

        # ------------------------------------------------------------ settings / UI
        def get_settings_defaults(self):
            return dict(DEFAULT_SETTINGS)

        def get_template_configs(self):
            return [{"type": "settings", "custom_bindings": True}]

        def is_template_autoescaped(self):
            return True

        def get_assets(self):
            return {"js": ["js/gcode_fbs.js"]}

        def _current(self) -> tuple[str, str]:
            return (self._settings.get(["profile"]) or "", self._settings.get(["compensation"]) or "auto")

        def not_ready(self) -> str | None:
            """None when files can be converted, else why not (the job is held)."""
            from .convert import validate  # noqa: PLC0415

            profile, mode = self._current()
            if not profile:
                return "no machine profile chosen yet: choose yours in OctoPrint's Settings > gcode-fbs"
            reason = validate(profile, mode, self.user_profile_dir())
            return f"the settings do not work: {reason}" if reason else None

        def on_settings_save(self, data):
            from .convert import validate  # noqa: PLC0415

            data = dict(data or {})
            old_profile, old_mode = self._current()
            profile = data.get("profile", old_profile)
            mode = data.get("compensation", old_mode)
            changed = (profile, mode) != (old_profile, old_mode)
            if changed:
                reason = validate(str(profile or ""), str(mode or ""), self.user_profile_dir())
                if reason is not None:
                    # Refused, not stored: the old pair stays (the response shows it).
                    data.pop("profile", None)
                    data.pop("compensation", None)
                    self.settings_error = f"not saved: profile {profile!r}, compensation {mode!r}: {reason}"
                    self._logger.warning("settings %s", self.settings_error)
                    self._notify({"type": "settings_refused", "message": self.settings_error})
                    changed = False
                else:
                    self.settings_error = None
            _op_plugin.SettingsPlugin.on_settings_save(self, data)
            if changed and self.worker is not None:
                n = self.worker.retry_held()
                self._logger.info("settings: profile %s, compensation %s%s", *self._current(),
                                  f"; {n} held file(s) queued again" if n else "")

        # ------------------------------------------------------------ API
        def is_api_protected(self):
            return True

        def get_api_commands(self):
            return {"convert": ["path"], "choices": []}

        def _api_allowed(self, permission) -> bool:
            try:
                return bool(permission.can())
            except Exception:  # noqa: BLE001 - no request context (tests call directly)
                return True

        def on_api_get(self, request):
            import flask  # noqa: PLC0415
            from octoprint.access.permissions import Permissions  # noqa: PLC0415

            if not self._api_allowed(Permissions.FILES_LIST):
                flask.abort(403)
            return flask.jsonify(self.api_status())

        def api_status(self) -> dict:
            profile, mode = self._current()
            status = self.worker.status() if self.worker is not None else {
                "queued": [], "running": None, "held": [], "done": [], "failed": [], "results": []}
            return {**status, "profile": profile, "compensation": mode, "problem": self.not_ready(),
                    "settings_error": self.settings_error}

        def on_api_command(self, command, data):
            import flask  # noqa: PLC0415
            from octoprint.access.permissions import Permissions  # noqa: PLC0415

            from .convert import mode_choices, profile_choices  # noqa: PLC0415

            if command == "choices":
                if not self._api_allowed(Permissions.SETTINGS_READ):
                    flask.abort(403)
                return flask.jsonify({
                    "profiles": profile_choices(self.user_profile_dir()),
                    "modes": {kind: mode_choices(kind) for kind in ("cartesian", "hframe", "delta")},
                    "user_profile_dir": self.user_profile_dir(),
                })
            if command == "convert":
                if not self._api_allowed(Permissions.FILES_UPLOAD):
                    flask.abort(403)
                path = str(data.get("path") or "")
                if not self._file_manager.file_exists("local", path):
                    return flask.make_response(flask.jsonify({"error": f"no such file: {path}"}), 404)
                result = self._ensure_worker().submit("local", path)
                return flask.jsonify({"queued": result is None, **({} if result is None else result.as_dict())})
            return None

        # ------------------------------------------------------------ talking to OctoPrint
        def _notify(self, message: dict) -> None:
            self._plugin_manager.send_plugin_message(self._identifier, message)

        def _log_result(self, result) -> None:
            level = {"done": "info", "failed": "error", "refused": "warning", "interrupted": "warning"}.get(
                result.status, "info")
            getattr(self._logger, level)("%s %s: %s", result.status, result.job.path, result.message)

        def _in_use(self, location: str, path: str) -> bool:
            if not self._printer_busy():
                return False
            printer = self._printer
            sd = location != "local"
            if printer.is_current_file(path, sd):
                return True
            job = (printer.get_current_job() or {}).get("file") or {}
            return job.get("path") == path and job.get("origin", "local") == location

        def _printer_busy(self) -> bool:
            printer = self._printer
            return bool(printer is not None and (printer.is_printing() or printer.is_paused()))

        def _publish(self, job, tmp_file: str, out_name: str, summary: dict) -> str:
            from octoprint.events import eventManager  # noqa: PLC0415
            from octoprint.filemanager.util import DiskFileWrapper  # noqa: PLC0415

            from gcode_fbs import __version__  # noqa: PLC0415

            fm = self._file_manager
            folder, _ = fm.split_path(job.location, job.path)
            name = fm.sanitize_name(job.location, out_name)
            dest = fm.join_path(job.location, folder, name) if folder else name
            stored = fm.add_file(job.location, dest, DiskFileWrapper(name, tmp_file, move=True), allow_overwrite=True)
            fm.set_additional_metadata(
                job.location, stored, METADATA_KEY,
                metadata_for(job, summary, profile=summary["requested_profile"],
                             compensation=summary["requested_compensation"], version=__version__),
                overwrite=True,
            )
            # The file list was refreshed by add_file before the metadata existed: again.
            eventManager().fire(_Events.UPDATED_FILES, {"type": "printables"})
            return stored

        def _convert(self, src: str, dst: str, progress, stop) -> dict:
            from .convert import convert_in_child, resolve_profile  # noqa: PLC0415

            profile, mode = self._current()  # the settings now, not at start-up
            summary = convert_in_child(src, dst, profile=resolve_profile(profile, self.user_profile_dir()),
                                       compensation=mode, progress=progress, stop=stop)
            return {**summary, "requested_profile": profile, "requested_compensation": mode}

        def build_worker(self) -> ConversionWorker:
            data = self.get_plugin_data_folder()
            return ConversionWorker(
                convert=self._convert,
                path_on_disk=self._file_manager.path_on_disk,
                publish=self._publish,
                in_use=self._in_use,
                printer_busy=self._printer_busy,
                notify=self._notify,
                on_result=self._log_result,
                ready=self.not_ready,
                defer_while_printing=lambda: bool(self._settings.get_boolean(["defer_while_printing"])),
                temp_dir=os.path.join(data, "tmp"),
                state_file=os.path.join(data, "queue.json"),
            )

        def _ensure_worker(self) -> ConversionWorker:
            with self._worker_lock:  # the event thread and the start-up thread may both get here
                return self._ensure_worker_locked()

        def _ensure_worker_locked(self) -> ConversionWorker:
            if self.worker is None:
                self.worker = self.build_worker()
                swept = self.worker.sweep_temp()
                if swept:
                    self._logger.info("removed %d temporary folder(s) left by an interrupted conversion", swept)
                self.worker.start()
                restored = self.worker.restore()
                if self.worker.last_interrupted:
                    self._logger.warning("interrupted by the last shutdown: %s",
                                         ", ".join(p for _, p in self.worker.last_interrupted))
                if restored:
                    self._logger.info("queued again after a restart: %s", ", ".join(p for _, p in restored))
            return self.worker

        # ------------------------------------------------------------ lifecycle
        def on_after_startup(self):
            problem = self.not_ready()
            if problem:
                self._logger.warning("not converting yet: %s", problem)
            else:
                self._logger.info("converting added G-code with profile %s, compensation %s", *self._current())
            self._ensure_worker()

        def on_shutdown(self):
            if self.worker is not None:
                self.worker.stop(timeout_s=10.0)

        # ------------------------------------------------------------ events
        def on_event(self, event, payload):
            payload = payload or {}
            if event in _PRINT_END:
                if self.worker is not None:
                    self.worker.retry_held()
                return
            if event == _Events.FILE_REMOVED:
                if self.worker is not None and payload.get("storage") and payload.get("path"):
                    self.worker.forget(payload["storage"], payload["path"])
                return
            if event != _Events.FILE_ADDED or payload.get("operation") not in _ADD_OPERATIONS:
                return
            location = payload.get("storage") or "local"
            path = payload.get("path") or payload.get("name")
            if not path or "gcode" not in (payload.get("type") or ["gcode"]):
                return
            if location != "local":
                self._logger.info("skipped %s: on the printer's SD card (%s); only OctoPrint's own files are "
                                  "converted", path, location)
                return
            if not self._settings.get_boolean(["enabled"]):
                self._logger.info("skipped %s: converting is turned off in the settings", path)
                return
            worker = self._ensure_worker()
            self._drop_stale_result(location, path)
            if worker.submit(location, path) is None:
                self._logger.info("queued %s (%s)", path, payload.get("operation") or "added")

        def _drop_stale_result(self, location: str, path: str) -> None:
            """A source was added again: its old result is out of date, so it goes at once."""
            from .jobs import is_tagged_name  # noqa: PLC0415

            out = result_path(path)
            fm = self._file_manager
            if is_tagged_name(path) or not fm.file_exists(location, out):
                return
            meta = (fm.get_metadata(location, out) or {}).get(METADATA_KEY) or {}
            if meta.get("source") != path or self._in_use(location, out):
                return
            try:
                fm.remove_file(location, out)
            except Exception as exc:  # noqa: BLE001
                self._logger.warning("could not remove the old result %s: %s", out, exc)
            else:
                self._logger.info("removed %s: its source %s was replaced", out, path)

        # ------------------------------------------------------------ software update
        def get_update_information(self, *args, **kwargs):
            from gcode_fbs import __version__  # noqa: PLC0415

            return {
                "gcode_fbs": {
                    "displayName": "gcode-fbs",
                    "displayVersion": __version__,
                    "current": __version__,
                    "type": "pypi_release",
                    "package": "gcode-fbs",
                    "pip": "gcode-fbs[octoprint]=={target_version}",
                }
            }

    __plugin_implementation__ = GcodeFbsPlugin()
    __plugin_hooks__ = {
        "octoprint.plugin.softwareupdate.check_config": __plugin_implementation__.get_update_information,
    }
