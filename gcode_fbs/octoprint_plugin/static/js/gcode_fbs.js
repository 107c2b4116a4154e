/* gcode-fbs: progress notifications, and the settings page (machine, mode, last results). */
$(function () {
    function GcodeFbsViewModel(parameters) {
        var self = this;
        self.settingsViewModel = parameters[0];
        self.notices = {};
        self.profiles = ko.observableArray([]);
        self.modesByKind = ko.observable({});
        self.status = ko.observable(null);
        self.userProfileDir = ko.observable("");
        self.settingsError = ko.observable(null);

        self.pluginSettings = function () {
            return self.settingsViewModel.settings.plugins.gcode_fbs;
        };
        self.selectedKind = ko.pureComputed(function () {
            var s = self.settingsViewModel.settings;
            if (!s || !s.plugins || !s.plugins.gcode_fbs) {
                return null;
            }
            var value = s.plugins.gcode_fbs.profile();
            var found = _.find(self.profiles(), function (p) { return p.value === value; });
            return found ? found.kind : null;
        });
        self.modes = ko.pureComputed(function () {
            var kind = self.selectedKind();
            return kind ? (self.modesByKind()[kind] || []) : [];
        });
        self.usableProfiles = ko.pureComputed(function () {
            return _.filter(self.profiles(), function (p) { return p.kind; });
        });
        self.brokenProfiles = ko.pureComputed(function () {
            return _.filter(self.profiles(), function (p) { return !p.kind; });
        });
        self.lastResults = ko.pureComputed(function () {
            var st = self.status();
            return st ? st.results.slice(-10).reverse() : [];
        });

        self.refresh = function () {
            OctoPrint.simpleApiCommand("gcode_fbs", "choices", {}).done(function (data) {
                self.profiles(data.profiles);
                self.modesByKind(data.modes);
                self.userProfileDir(data.user_profile_dir);
            });
            OctoPrint.simpleApiGet("gcode_fbs").done(function (data) {
                self.status(data);
                self.settingsError(data.settings_error);
            });
        };
        self.onSettingsShown = self.refresh;

        /* Another machine kind: keep the mode only if that machine has it, else auto. */
        self.onBeforeBinding = function () {
            self.selectedKind.subscribe(function (kind) {
                var mode = self.pluginSettings().compensation;
                var offered = kind ? (self.modesByKind()[kind] || []) : [];
                if (kind && !_.find(offered, function (m) { return m.value === mode(); })) {
                    mode("auto");
                }
            });
        };

        self.onDataUpdaterPluginMessage = function (plugin, data) {
            if (plugin !== "gcode_fbs" || !data) {
                return;
            }
            if (data.type === "settings_refused") {
                self.settingsError(data.message);
                new PNotify({title: "gcode-fbs: settings not saved", text: _.escape(data.message), type: "error"});
                return;
            }
            if (!data.path) {
                return;
            }
            var text, type = "info", hide = false;
            if (data.type === "queued") {
                text = "Queued for conversion";
            } else if (data.type === "started") {
                text = "Converting: 0 %";
            } else if (data.type === "progress") {
                text = "Converting: " + Math.round(100 * data.fraction) + " %";
            } else if (data.type === "done") {
                text = data.message;
                type = "success";
                hide = true;
            } else if (data.type === "skipped" && /_fbs|already queued/.test(data.message)) {
                return; /* the plugin's own results: nothing to tell */
            } else {
                text = (data.type === "failed" ? "Conversion failed: " : "Not converted: ") + data.message;
                type = data.type === "failed" ? "error" : "notice";
                hide = data.type !== "failed";
            }
            var options = {title: "gcode-fbs: " + data.path, text: _.escape(text), type: type, hide: hide};
            var notice = self.notices[data.path];
            if (notice && notice.state !== "closed") {
                notice.update(options);
            } else {
                self.notices[data.path] = new PNotify(options);
            }
            if (hide || data.type === "failed") {
                delete self.notices[data.path];
            }
        };
    }

    OCTOPRINT_VIEWMODELS.push({
        construct: GcodeFbsViewModel,
        dependencies: ["settingsViewModel"],
        elements: ["#settings_plugin_gcode_fbs"]
    });
});
