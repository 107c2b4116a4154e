"""The OctoPrint plugin driven by OctoPrint's own objects (needs ``gcode-fbs[octoprint]``).

Builds OctoPrint's real settings, plugin manager and file manager on a temporary
folder, injects them into the plugin the way OctoPrint does, fires upload events
and checks the converted files OctoPrint ends up with.  Skipped where OctoPrint is
not installed.
"""

from __future__ import annotations

import pathlib

import pytest

SMALL_GCODE = (
    b"; a small test print\nG21\nG90\nM83\nG28\nG1 Z0.3 F600\nG1 X10 Y10 F6000\n"
    b"G1 X30 Y10 E1.0 F1800\nG1 X30 Y30 E1.0\nG1 X10 Y30 E1.0\nG1 X10 Y10 E1.0\nM84\n"
)


octoprint = pytest.importorskip(
    "octoprint", reason="OctoPrint is not installed (pip install 'gcode-fbs[octoprint]'); plugin tests with its real "
    "file manager skipped"
)


@pytest.fixture(scope="module")
def octo(tmp_path_factory):
    """OctoPrint's settings, plugin manager and file manager on a temporary base folder."""
    import octoprint.plugin
    import octoprint.settings
    from octoprint.filemanager import FileManager
    from octoprint.filemanager.analysis import AnalysisQueue
    from octoprint.filemanager.destinations import FileDestinations
    from octoprint.filemanager.storage import LocalFileStorage
    from octoprint.printer.profile import PrinterProfileManager

    base = tmp_path_factory.mktemp("octoprint")
    settings = octoprint.settings.settings(init=True, basedir=str(base))
    pm = octoprint.plugin.plugin_manager(init=True, plugin_folders=[], plugin_entry_points=[])
    storage = LocalFileStorage(str(base / "uploads"), create=True)
    fm = FileManager(AnalysisQueue({}), None, PrinterProfileManager(),
                     initial_storage_managers={FileDestinations.LOCAL: storage})
    fm.initialize()
    return {"base": base, "settings": settings, "pm": pm, "fm": fm}


import octoprint.printer  # noqa: E402, F811  (the submodule, once the skip above passed)


class StoppedPrinter(octoprint.printer.PrinterInterface):
    """OctoPrint's printer interface with a print state the test sets."""

    def __init__(self):
        self.current = None  # storage path of the file being printed

    def is_printing(self, *a, **k):
        return self.current is not None

    def is_paused(self, *a, **k):
        return False

    def is_current_file(self, path, sd, *a, **k):
        return not sd and path == self.current

    def get_current_job(self, *a, **k):
        return {"file": {"path": self.current, "origin": "local"}} if self.current else {"file": {}}


@pytest.fixture()
def plugin(octo, tmp_path):
    import logging

    import octoprint.plugin

    import gcode_fbs.octoprint_plugin as pkg

    impl = pkg.GcodeFbsPlugin()
    impl._identifier = "gcode_fbs"
    impl._plugin_name = "gcode-fbs"
    impl._plugin_version = "test"
    impl._data_folder = str(tmp_path / "data")
    impl._logger = logging.getLogger("octoprint.plugins.gcode_fbs")
    impl._plugin_manager = octo["pm"]
    impl._file_manager = octo["fm"]
    impl._printer = StoppedPrinter()
    impl._settings = octoprint.plugin.PluginSettings(octo["settings"], "gcode_fbs", defaults=impl.get_settings_defaults())
    impl._settings.set(["profile"], "")
    impl._settings.set(["compensation"], "auto")
    impl._settings.set(["defer_while_printing"], False)
    messages = []
    receiver = lambda plugin_id, data, permissions=None: messages.append((plugin_id, data))  # noqa: E731
    octo["pm"].register_message_receiver(receiver)
    impl.messages = messages
    yield impl
    octo["pm"].unregister_message_receiver(receiver)
    impl.on_shutdown()


def _upload(octo, name, data, tmp_path):
    from octoprint.filemanager.util import DiskFileWrapper

    src = tmp_path / ("up_" + pathlib.PurePosixPath(name).name)
    src.write_bytes(data)
    return octo["fm"].add_file("local", name, DiskFileWrapper(pathlib.PurePosixPath(name).name, str(src)),
                               allow_overwrite=True)


def _added(plugin, path, operation="add"):
    from octoprint.events import Events

    name = pathlib.PurePosixPath(path).name
    plugin.on_event(Events.FILE_ADDED, {"storage": "local", "path": path, "name": name,
                                        "type": ["machinecode", "gcode"], "operation": operation})


def test_plugin_declares_itself():
    import octoprint.plugin

    import gcode_fbs.octoprint_plugin as pkg

    assert pkg.__plugin_name__ == "gcode-fbs" and pkg.__plugin_pythoncompat__.startswith(">=3.11")
    impl = pkg.__plugin_implementation__
    for base in (octoprint.plugin.EventHandlerPlugin, octoprint.plugin.SettingsPlugin, octoprint.plugin.SimpleApiPlugin,
                 octoprint.plugin.TemplatePlugin, octoprint.plugin.AssetPlugin, octoprint.plugin.ShutdownPlugin):
        assert isinstance(impl, base)
    assert impl.is_template_autoescaped() is True and impl.is_api_protected() is True
    assert impl.get_settings_defaults()["profile"] == ""  # no machine assumed
    pkg_dir = pathlib.Path(pkg.__file__).parent
    for asset in impl.get_assets()["js"]:
        assert (pkg_dir / "static" / asset).is_file()
    assert (pkg_dir / "templates" / "gcode_fbs_settings.jinja2").is_file()
    update = pkg.__plugin_hooks__["octoprint.plugin.softwareupdate.check_config"]()
    from gcode_fbs import __version__

    assert update["gcode_fbs"]["type"] == "pypi_release" and update["gcode_fbs"]["current"] == __version__
    assert update["gcode_fbs"]["pip"].startswith("gcode-fbs[octoprint]==")


def test_settings_are_validated_on_save(plugin):
    assert "no machine profile chosen" in plugin.not_ready()
    plugin.on_settings_save({"profile": "hframe_ender6"})
    assert plugin._settings.get(["profile"]) == "" and "unknown profile 'hframe_ender6'" in plugin.settings_error
    plugin.on_settings_save({"profile": "hframe_ender5", "compensation": "lpv", "defer_while_printing": True})
    assert plugin._settings.get(["profile"]) == "" and plugin._settings.get(["compensation"]) == "auto"
    assert "'lpv' does not apply to a hframe machine" in plugin.settings_error
    assert plugin._settings.get_boolean(["defer_while_printing"]) is True  # the rest of the form is kept
    assert [d for p, d in plugin.messages if d["type"] == "settings_refused"]
    plugin.on_settings_save({"profile": "/etc/passwd"})
    assert plugin._settings.get(["profile"]) == ""
    plugin.on_settings_save({"profile": "hframe_ender5", "compensation": "fbs-racking"})
    assert plugin._settings.get(["profile"]) == "hframe_ender5" and plugin.settings_error is None
    assert plugin.not_ready() is None
    # a user's profile file in the plugin's folder is offered and accepted by its file name
    from gcode_fbs.octoprint_plugin.convert import mode_choices, profile_choices
    from gcode_fbs.profiles import profile_dir

    user = pathlib.Path(plugin.user_profile_dir())
    (user / "my_delta.toml").write_text((profile_dir() / "delta_mp_pro.toml").read_text())
    (user / "broken.toml").write_text("kind = 3\n")
    choices = {c["value"]: c for c in profile_choices(user)}
    assert choices["my_delta.toml"]["kind"] == "delta" and choices["broken.toml"]["kind"] is None
    assert choices["hframe_ender5"]["kind"] == "hframe" and choices["cartesian_generic"]["kind"] == "cartesian"
    assert [m["value"] for m in mode_choices("delta")][:2] == ["auto", "none"] and "lpv" in [
        m["value"] for m in mode_choices("delta")]
    plugin.on_settings_save({"profile": "my_delta.toml", "compensation": "lpv"})
    assert plugin._settings.get(["profile"]) == "my_delta.toml" and plugin.not_ready() is None
    plugin.on_settings_save({"profile": "broken.toml"})
    assert plugin._settings.get(["profile"]) == "my_delta.toml" and "broken.toml" in plugin.settings_error


def test_added_file_is_converted_with_real_file_manager(octo, plugin, tmp_path):
    fm = octo["fm"]
    stored = _upload(octo, "cube.gcode", SMALL_GCODE, tmp_path)
    _added(plugin, stored)  # no machine yet: held, not converted for a guessed one
    assert plugin.worker.wait_idle(60)
    assert plugin.worker.results[-1].status == "refused" and not fm.file_exists("local", "cube_fbs.gcode")
    assert plugin.api_status()["held"][0]["path"] == "cube.gcode"
    plugin.on_settings_save({"profile": "cartesian_generic", "compensation": "none"})  # applies now: retried
    assert plugin.worker.wait_idle(120)
    done = [r for r in plugin.worker.results if r.job.path == stored]
    assert done and done[-1].status == "done", [r.message for r in done]
    out = done[-1].output_path
    assert out == "cube_fbs.gcode" and fm.file_exists("local", out)
    on_disk = pathlib.Path(fm.path_on_disk("local", out))
    text = on_disk.read_text()
    assert text.startswith("; gcode-fbs ") and "compensation: none" in text
    assert pathlib.Path(fm.path_on_disk("local", stored)).read_bytes() == SMALL_GCODE
    meta = fm.get_metadata("local", out)["gcode_fbs"]
    assert meta["source"] == "cube.gcode" and meta["profile"] == "cartesian_generic" and meta["compensation"] == "none"
    assert meta["output_bytes"] == on_disk.stat().st_size and meta["input_bytes"] == len(SMALL_GCODE)
    kinds = [d["type"] for p, d in plugin.messages if p == "gcode_fbs"]
    assert "queued" in kinds and "progress" in kinds and kinds[-1] == "done"
    status = plugin.api_status()
    assert status["done"][-1]["output"] == out and status["held"] == [] and status["problem"] is None
    # the result, added by the plugin itself, is not converted again
    _added(plugin, out)
    assert plugin.worker.results[-1].status == "skipped"
    assert not fm.file_exists("local", "cube_fbs_fbs.gcode")
    # a new version of the source: the old result goes at once (not printable for the length of a conversion)
    _upload(octo, "cube.gcode", SMALL_GCODE + b"G1 X12 Y12\n", tmp_path)
    plugin._drop_stale_result("local", "cube.gcode")  # (what on_event does before it queues the file)
    assert not fm.file_exists("local", "cube_fbs.gcode")


def test_plugin_refuses_the_file_being_printed(octo, plugin, tmp_path):
    from octoprint.events import Events

    fm = octo["fm"]
    plugin.on_settings_save({"profile": "cartesian_generic", "compensation": "none"})
    stored = _upload(octo, "folder/job.gcode", SMALL_GCODE, tmp_path)
    plugin._printer.current = stored
    _added(plugin, stored)
    assert plugin.worker.wait_idle(10)
    assert plugin.worker.results[-1].status == "refused"
    assert not fm.file_exists("local", "folder/job_fbs.gcode")
    # printing the previous result: converting its source would overwrite it, so refused too
    stored2 = _upload(octo, "other.gcode", SMALL_GCODE, tmp_path)
    _upload(octo, "other_fbs.gcode", b"; being printed\n", tmp_path)
    fm.set_additional_metadata("local", "other_fbs.gcode", "gcode_fbs", {"source": "other.gcode"}, overwrite=True)
    plugin._printer.current = "other_fbs.gcode"
    _added(plugin, stored2)
    assert plugin.worker.wait_idle(60)
    assert plugin.worker.results[-1].status == "refused"
    assert pathlib.Path(fm.path_on_disk("local", "other_fbs.gcode")).read_bytes() == b"; being printed\n"
    assert sorted(h["path"] for h in plugin.api_status()["held"]) == ["folder/job.gcode", "other.gcode"]
    # SD-card files and non-G-code files are left alone; removed files are forgotten
    n = len(plugin.worker.results)
    plugin.on_event(Events.FILE_ADDED, {"name": "x.gcode", "path": "x.gcode", "storage": "sdcard", "operation": "add",
                                        "type": ["machinecode", "gcode"]})
    plugin.on_event(Events.FILE_ADDED, {"name": "x.stl", "path": "x.stl", "storage": "local", "operation": "add",
                                        "type": ["model", "stl"]})
    assert len(plugin.worker.results) == n
    plugin.on_event(Events.FILE_REMOVED, {"storage": "local", "path": "folder/job.gcode"})
    assert [h["path"] for h in plugin.api_status()["held"]] == ["other.gcode"]
