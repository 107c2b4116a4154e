"""``gcode-fbs process``: plan, compensate and rewrite G-code files.

Three ways to say where the result goes:

- ``process INPUT -o OUTPUT``: one file;
- ``process --in-place FILE``: the slicer post-processing hook (PrusaSlicer,
  OrcaSlicer and SuperSlicer run ``<script> <path>``): the result is written beside
  FILE and renamed over it only when complete; on any failure FILE is left
  byte-identical and one line on stderr says why (exit 1);
- ``process A.gcode B.gcode ... --out-dir DIR [--jobs N]``: a batch in worker
  processes (:mod:`gcode_fbs.batch`), one progress line per file, a summary table,
  exit 1 when any file failed.

Without ``--profile`` the environment variable ``GCODE_FBS_PROFILE`` names the
profile (handy in a slicer's post-processing line).  PrusaSlicer's
``SLIC3R_PP_OUTPUT_NAME`` (the final file name) is noted in the header.
"""

from __future__ import annotations

import functools
import os
import sys
import time

import click

from .. import compensation as comp_table
from ..errors import GcodeFbsError
from ..pipeline import FORMATS
from ..planning import LIMITS_MODES, POLICIES
from ._options import parse_options

PROFILE_ENV = "GCODE_FBS_PROFILE"


#: PrusaSlicer / SuperSlicer / OrcaSlicer ``gcode_flavor`` -> the profile's ``writer.firmware``.
_FLAVOR_FIRMWARE = {"marlin": "marlin", "marlin2": "marlin", "marlinlegacy": "marlin", "klipper": "klipper",
                    "reprap": "reprapfirmware", "reprapfirmware": "reprapfirmware"}


def _slicer_notes(firmware: str) -> list[str]:
    """Header lines from the slicer's environment (PrusaSlicer / SuperSlicer / OrcaSlicer).

    ``SLIC3R_PP_OUTPUT_NAME`` is the file's final name (the script works on a temporary
    copy); ``SLIC3R_GCODE_FLAVOR`` the slicer's firmware flavour, which should match
    the profile's ``writer.firmware`` (the inserted firmware lines are that firmware's):
    a mismatch is warned about on stderr.
    """
    notes = []
    name = os.environ.get("SLIC3R_PP_OUTPUT_NAME")
    if name:
        notes.append(f"slicer output name: {os.path.basename(name)}")
    flavor = os.environ.get("SLIC3R_GCODE_FLAVOR", "").strip().lower()
    if flavor:
        notes.append(f"slicer G-code flavor: {flavor}")
        expected = _FLAVOR_FIRMWARE.get(flavor)
        if expected is not None and expected != firmware:
            click.echo(f"gcode-fbs: warning: the slicer writes {flavor} G-code but the profile's writer.firmware is "
                       f"{firmware}; the inserted firmware lines are {firmware}'s", err=True)
    return notes


@click.command("process")
@click.argument("input_paths", metavar="INPUT...", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "output_path", type=click.Path(dir_okay=False), help="Output file (never the input); one INPUT.")
@click.option("--in-place", is_flag=True,
              help="Replace INPUT with the result (slicer post-processing hook); INPUT is untouched on failure.")
@click.option("--out-dir", type=click.Path(file_okay=False), help="Write each INPUT's result into this folder (batch).")
@click.option("-j", "--jobs", type=click.IntRange(1, 256), default=1, show_default=True,
              help="Worker processes for --out-dir.")
@click.option("--profile", "profile_name", default=None,
              help=f"Machine profile: a shipped name or a .toml path (default: ${PROFILE_ENV}).")
@click.option(
    "--compensation",
    type=click.Choice(["auto", *comp_table.names()]),
    default="auto",
    show_default=True,
    help="Compensation mode; auto picks the best one for the machine kind.",
)
@click.option("--format", "fmt", type=click.Choice(list(FORMATS)), default="gcode", show_default=True,
              help="Timed G-code; the 1 kHz samples t_s,x_mm,y_mm,z_mm,e_mm (CSV; NPZ when OUTPUT ends in .npz); "
                   "or the motors' step table (NPZ + JSON header).")
@click.option("--limits", "limits_mode", type=click.Choice(list(LIMITS_MODES)), default="min", show_default=True,
              help="Motion limits: the profile's, the file's own (M201/M203/M204/M205, SET_VELOCITY_LIMIT), or the stricter of both.")
@click.option("--junction", type=click.Choice(list(POLICIES)), default=None,
              help="Junction speed policy (default: the profile's).")
@click.option("--shaper-freq", default=None, metavar="X[,Y]",
              help="Input-shaper frequencies in Hz for --compensation zv|mzv|ei|... (0 turns an axis off).")
@click.option("--shaper-damping", type=float, default=None, help="Input-shaper design damping ratio.")
@click.option("--no-firmware-lines", is_flag=True,
              help="Do not insert the firmware limit / input-shaping lines after the header.")
@click.option("--force", is_flag=True, help="Process a file gcode-fbs already wrote (never compensate twice by accident).")
@click.option("--option", "option_pairs", multiple=True, metavar="KEY=VALUE",
              help="Extra setting for the compensator or the pipeline (pad_s, tolerance_mm, max_segments_per_s); repeatable.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar or summary.")
def command(input_paths, output_path, in_place, out_dir, jobs, profile_name, compensation, fmt, limits_mode, junction,
            shaper_freq, shaper_damping, no_firmware_lines, force, option_pairs, quiet):
    """Plan each INPUT's motion at the profile's sample rate and write the result.

    With --format gcode the result is timed G-code: G1 segments whose feed rates
    reproduce the planned (and compensated) trajectory, every other line kept
    verbatim at its instant, and the firmware lines that make the printer follow
    that timing inserted after the header.
    """
    targets = sum(x is not None and x is not False for x in (output_path, in_place or None, out_dir))
    if targets != 1:
        raise click.UsageError("give exactly one of -o OUTPUT, --in-place or --out-dir DIR")
    if (output_path or in_place) and len(input_paths) != 1:
        raise click.UsageError("-o and --in-place take one INPUT; use --out-dir DIR for several")
    if jobs != 1 and not out_dir:
        raise click.UsageError("--jobs needs --out-dir")
    profile_name = profile_name or os.environ.get(PROFILE_ENV) or None
    if not profile_name:
        raise click.UsageError(f"no profile: pass --profile NAME or set {PROFILE_ENV}")

    from ..shapers import shaper_options_from_cli  # noqa: PLC0415

    options = parse_options(option_pairs)
    options.update(shaper_options_from_cli(shaper_freq, shaper_damping))
    if no_firmware_lines:
        options["firmware_lines"] = 0
    if out_dir:
        _batch(input_paths, out_dir, jobs, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet)
        return
    src = input_paths[0]
    if in_place:
        _in_place(src, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet)
        return
    _one(src, output_path, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet, in_place=False)


def _one(src, dst, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet, *, in_place):
    from ..pipeline import process_file  # noqa: PLC0415
    from ..profiles import load_profile  # noqa: PLC0415

    if not in_place and not os.path.isfile(src):
        raise click.BadParameter(f"{src!r} is not a file", param_hint="INPUT")
    try:
        profile = load_profile(profile_name)
    except GcodeFbsError as exc:
        raise exc.located(path=None) from None
    show = not quiet and sys.stderr.isatty()
    bar = None
    state = {"last": 0}

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = click.progressbar(length=max(total, 1), label="planning", file=sys.stderr)
            bar.__enter__()
        bar.update(done - state["last"])
        state["last"] = done

    try:
        summary = process_file(
            src, dst, profile=profile, compensation=compensation, fmt=fmt, limits_mode=limits_mode, junction=junction,
            progress=progress if show else None, options=options, in_place=in_place, force=force,
            notes=_slicer_notes(profile.writer.firmware) if in_place else None,
        )
    except GcodeFbsError as exc:
        raise exc.located(path=src) from None
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    if not quiet:
        msg = (
            f"{summary['output']}: {summary['duration_s']:.1f} s of motion planned "
            f"({summary['samples']} samples, {summary['moves']} moves"
        )
        if fmt == "gcode":
            msg += f", {summary['segments']} G1 segments, max deviation {summary['max_deviation_mm']:.4f} mm"
        msg += f"), compensation {summary['compensation']}, {summary['wall_s']:.1f} s"
        click.echo(msg, err=True)
        if summary["warnings"]:
            click.echo(f"{summary['warnings']} warning(s); first: {summary['warning_messages'][0]}", err=True)
        if summary.get("effort_failures"):
            click.echo(f"{summary['effort_failures']} window(s) over the actuator bounds; first: "
                       f"{summary['effort_messages'][0]}", err=True)
    return summary


def _in_place(src, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet):
    """The slicer hook: any failure is one line on stderr and exit 1, the file untouched."""
    try:
        _one(src, None, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet, in_place=True)
    except (GcodeFbsError, click.ClickException):
        raise
    except MemoryError:
        raise GcodeFbsError("out of memory", path=src) from None
    except Exception as exc:  # noqa: BLE001 - a slicer shows stderr; a traceback helps nobody there
        reason = str(exc).splitlines()[0] if str(exc) else ""
        click.echo(f"gcode-fbs: error: {src}: internal error: {type(exc).__name__}: {reason}", err=True)
        sys.exit(1)


def _batch(inputs, out_dir, jobs, profile_name, compensation, fmt, limits_mode, junction, options, force, quiet):
    from ..batch import DEFAULT_PROCESSOR, exit_code, format_summary, progress_line, run_batch  # noqa: PLC0415
    from ..pipeline import process_file  # noqa: PLC0415
    from ..profiles import load_profile  # noqa: PLC0415

    load_profile(profile_name)  # a bad profile fails once, before any worker starts
    t0 = time.perf_counter()
    on_progress = None if quiet else (lambda r, d, n: click.echo(progress_line(r, d, n), err=True))
    res = run_batch(
        list(inputs), out_dir, jobs=jobs, profile=profile_name, compensation=compensation, fmt=fmt,
        limits_mode=limits_mode, junction=junction, options=options, on_progress=on_progress,
        # a partial of a module-level function pickles by reference for the worker processes
        processor=functools.partial(process_file, force=True) if force else DEFAULT_PROCESSOR,
    )
    click.echo(format_summary(res, time.perf_counter() - t0))
    sys.exit(exit_code(res))
