"""OctoPrint plugin: convert uploaded G-code with gcode-fbs in the background.

Installed by ``pip install "gcode-fbs[octoprint]"`` and registered through the
``octoprint.plugin`` entry point (``gcode_fbs = "gcode_fbs.octoprint_plugin"``).

On every ``Upload`` event of a local G-code file the plugin queues it; a background
thread converts it with :func:`gcode_fbs.pipeline.process_file` (the profile and
compensation chosen in the plugin's settings), sends progress to the page through
the plugin message channel, and adds the result beside the original as
``<name>_fbs.gcode`` tagged with the ``gcode_fbs`` metadata key.  Results are
never converted again, and a file being printed is never touched (see
:mod:`gcode_fbs.octoprint_plugin.worker`, which holds the queue logic).

Importing this package without OctoPrint installed defines only the plugin's
name, so ``gcode_fbs.octoprint_plugin.worker`` stays importable for tests.
"""

from __future__ import annotations

from .worker import METADATA_KEY, ConversionWorker, metadata_for  # noqa: F401

__plugin_name__ = "gcode-fbs"
__plugin_pythoncompat__ = ">=3.11,<4"

DEFAULT_SETTINGS = {
    "enabled": True,
    "profile": "cartesian_generic",
    "compensation": "auto",
    "defer_while_printing": True,
}

try:  # OctoPrint is an optional extra
    import octoprint.plugin as _op_plugin
    from octoprint.events import Events as _Events
except ImportError:  # pragma: no cover - exercised where OctoPrint is absent
    _op_plugin = None


def _convert_with_settings(settings_getter):
    """The worker's convert function: process_file with the current settings.

    The settings it used go back in the summary (``requested_profile``,
    ``requested_compensation``) so the result's metadata names them even if the user
    changes the settings while the file converts.
    """

    def convert(src: str, dst: str, progress) -> dict:
        from gcode_fbs.pipeline import process_file  # noqa: PLC0415 - heavy import on first use

        profile, compensation = settings_getter()
        summary = process_file(src, dst, profile=profile, compensation=compensation, progress=progress)
        return {**summary, "requested_profile": profile, "requested_compensation": compensation}

    return convert


if _op_plugin is not None:

    class GcodeFbsPlugin(
        _op_plugin.StartupPlugin,
        _op_plugin.ShutdownPlugin,
        _op_plugin.EventHandlerPlugin,
        _op_plugin.SettingsPlugin,
        _op_plugin.TemplatePlugin,
        _op_plugin.AssetPlugin,
    ):
        """Queue uploads, convert them in a thread, add the results as new files."""

        def __init__(self):
            super().__init__()
            self.worker: ConversionWorker | None = None

        # -- settings / UI
        def get_settings_defaults(self):
            return dict(DEFAULT_SETTINGS)

        def get_template_configs(self):
            return [{"type": "settings", "custom_bindings": False}]

        def get_assets(self):
            return {"js": ["js/gcode_fbs.js"]}

        # -- lifecycle
        def _current(self):
            return (self._settings.get(["profile"]), self._settings.get(["compensation"]))

        def _notify(self, message: dict) -> None:
            self._plugin_manager.send_plugin_message(self._identifier, message)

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
            return stored

        def build_worker(self) -> ConversionWorker:
            return ConversionWorker(
                convert=_convert_with_settings(self._current),
                path_on_disk=self._file_manager.path_on_disk,
                publish=self._publish,
                in_use=self._in_use,
                printer_busy=self._printer_busy,
                notify=self._notify,
                defer_while_printing=bool(self._settings.get_boolean(["defer_while_printing"])),
            )

        def on_after_startup(self):
            self.worker = self.build_worker()
            self.worker.start()

        def on_shutdown(self):
            if self.worker is not None:
                self.worker.stop(timeout_s=5.0)

        # -- events
        def on_event(self, event, payload):
            if event != _Events.UPLOAD or not self._settings.get_boolean(["enabled"]):
                return
            payload = payload or {}
            location = payload.get("storage") or payload.get("target") or "local"
            path = payload.get("path") or payload.get("name")
            if not path or location != "local":
                return
            if self.worker is None:
                self.on_after_startup()
            self.worker.submit(location, path)

    __plugin_implementation__ = GcodeFbsPlugin()
