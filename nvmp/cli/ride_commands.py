"""`nvmp analyze RIDE...`: the paper's Table 1 for ride files, on the command line.

The main parser (nvmp/cli/cli.py) calls `add_analyze_parser(subparsers, common_parent)`; the command
runs `cmd_analyze(args)`. The numbers come from `nvmp.analysis.analysis.analyze`, the files from
`nvmp.formats.ride.read_ride`; this module only reads, prints and plots.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from pathlib import Path
from typing import TextIO

from nvmp.analysis.analysis import DYNAMICS_ON, RideAnalysis, analyze, format_duration, paper_number
from nvmp.core.dofs import DOF_NAMES, DOF_UNITS
from nvmp.core.dynamics import STANDARD_GRAVITY
from nvmp.core.scaling import CYCLE_BUDGET, METHODS, MIN_MLIMIT, MLIMIT

# Rides longer than this get a progress bar (on a terminal).
PROGRESS_ABOVE = 50_000
_METHOD_CHOICES = {"both": METHODS, "heuristic": ("heuristic",), "exact": ("exact",)}

ANALYZE_DESCRIPTION = """\
Analyze ride files as the NVMP paper's Table 1 does: for each ride the frames, duration, frames
violated (a leg out of range after clamping to the software limits, so DOF scaling had to act),
excess frames (the heuristic needed more cycles than the frame's budget), and the maximum and
average dynamic move limit dml (average over the violated frames). Then the motion each scaling
method keeps (mean over the violated frames: "exact" keeps more than the paper's heuristic), the
frames per leg beyond its minimum (short) or maximum (long), and the frames where a DOF of the
input moves faster or accelerates harder than the platform's envelope allows (the hardware would
fault there; frame numbers count from 0, time = frame / rate). Last the dynamics (Newton-Euler on
the moving platform with massless legs, masses from the platform file's [dynamics] table): each
leg's largest and smallest axial force (+ pushes the platform away from the base), the frames
beyond the actuator force limits, and at the rider's head the specific force (what the rider
feels: 1 g up at rest) and the acceleration; on the scaled pose NVMP displays (--dynamics-on).
Scaling changes the pose in steps between frames, and those jumps, differentiated, can give far
larger forces and g than the ride itself: the report then also gives the figures of the clamped
input before scaling (the ride itself) and says which is which."""

ANALYZE_EPILOG = """\
A ride that cannot be read gets one line "nvmp: FILE: problem" on stderr; the other rides are
still analyzed and reported, and the exit status is then 2 (0 when every ride was read).

binary ride layout (see nvmp/formats/ride.py): 16-bit counts per DOF, --byte-order big|little,
--channel-order moog (roll, pitch, heave, surge, yaw, sway) or paper (roll, pitch, yaw, heave,
surge, sway), --header none or nvmp (NVMP's own header with rate and title), --rate for files
without a header (and CSV files without a time column). Files ending in .csv or .txt are read as
CSV, .ride, .bin, .moog and .dat as binary, any other as CSV if it is text, else binary. Rides at a
rate outside 0.001 Hz .. 1 MHz or with a DOF beyond +-1e6 are refused (docs/ride-files.md)."""


def add_analyze_parser(subparsers: argparse._SubParsersAction, common_parent: argparse.ArgumentParser) -> None:
    """Register `analyze` on the main parser's subparsers (common_parent: --platform, --json)."""
    p = subparsers.add_parser(
        "analyze",
        parents=[common_parent],
        help="the paper's Table 1 for ride files: violated frames, dml, leg hits, envelope",
        description=ANALYZE_DESCRIPTION,
        epilog=ANALYZE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rides", nargs="+", metavar="RIDE", help="ride files (binary, or CSV by the .csv extension)")
    if "--json" not in common_parent._option_string_actions:  # the common parent may already have it
        p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        help="also draw each ride (DOFs, leg lengths against the limits, dml) as a PNG; with several rides "
        "OUT-<ride stem>.png",
    )
    p.add_argument(
        "--method",
        choices=tuple(_METHOD_CHOICES),
        default="both",
        help="scaling methods to run (default both); the Table 1 columns are the heuristic's",
    )
    p.add_argument(
        "--mlimit",
        type=_mlimit,
        default=MLIMIT,
        help=f"heuristic move limit per cycle, from {MIN_MLIMIT:g} to 1 (default {MLIMIT})",
    )
    p.add_argument(
        "--cycle-budget",
        type=_non_negative_int,
        default=CYCLE_BUDGET,
        metavar="N",
        help=f"heuristic cycles per frame before it counts as excess (default {CYCLE_BUDGET})",
    )
    p.add_argument(
        "--dynamics-on",
        choices=DYNAMICS_ON,
        default="scaled",
        help="pose the leg forces and the rider's head are computed on: scaled (default; what NVMP displays, "
        "the heuristic's unless --method exact) or input (clamped, before scaling)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr for long rides")
    add_layout_options(p)
    p.set_defaults(func=cmd_analyze)


def add_layout_options(p: argparse.ArgumentParser, prefix: str = "", what: str = "binary ride layout") -> None:
    """--byte-order, --channel-order, --header, --rate (with an optional prefix such as "to-")."""
    layout = p.add_argument_group(what)
    layout.add_argument(
        f"--{prefix}byte-order", choices=("big", "little"), help="byte order of the 16-bit counts (big)"
    )
    layout.add_argument(f"--{prefix}channel-order", choices=("moog", "paper"), help="order of the six channels (moog)")
    layout.add_argument(f"--{prefix}header", choices=("none", "nvmp"), help="header before the frames (none)")
    layout.add_argument(
        f"--{prefix}rate", type=positive_float, metavar="HZ", help="frame rate of headerless files (60)"
    )


def layout_from_args(platform: object, args: argparse.Namespace, prefix: str = "", base: object = None) -> object:
    """The RideLayout the options ask for: options over `base` (default: the platform's [ride] table)."""
    from nvmp.formats.ride import RideLayout, platform_layout

    attr = prefix.replace("-", "_")
    options = {
        "byte_order": getattr(args, f"{attr}byte_order"),
        "channel_order": getattr(args, f"{attr}channel_order"),
        "header": getattr(args, f"{attr}header"),
        "rate_hz": getattr(args, f"{attr}rate"),
    }
    start = (base or platform_layout(platform)).to_dict()
    return RideLayout.from_dict({**start, **{k: v for k, v in options.items() if v is not None}}, source="options")


def add_convert_parser(subparsers: argparse._SubParsersAction, common_parent: argparse.ArgumentParser) -> None:
    p = subparsers.add_parser(
        "convert",
        parents=[common_parent],
        help="convert ride files between the Moog 16-bit binary format and CSV",
        description="Convert a ride file. Formats follow the extensions (.csv and .txt are CSV; .ride, .bin, "
        ".moog and .dat the 16-bit binary format; an input of another extension is read as CSV if it is text, "
        "else binary; an output of another extension is refused), overridable with --from/--to. Layout options "
        "describe the input's binary layout; --to-... options the output's (default: the same as the input). "
        "Exit status 2 on bad input.",
    )
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT")
    p.add_argument("--from", dest="from_format", choices=("csv", "binary"), help="input format (by extension)")
    p.add_argument("--to", dest="to_format", choices=("csv", "binary"), help="output format (by extension)")
    p.add_argument("--title", help="title to store (CSV comment, NVMP header)")
    add_layout_options(p)
    add_layout_options(p, "to-", "output binary layout")
    p.set_defaults(func=cmd_convert)


def cmd_convert(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nvmp.formats.platform_file import PlatformFileError, default_platform, load_platform
    from nvmp.formats.ride import Ride, RideError, detect_format, known_suffixes, read_ride, write_ride

    if args.to_format is None and detect_format(args.output) is None:  # refuse before reading anything
        suffix = Path(args.output).suffix or "(none)"
        _error(f"{args.output}: unknown output suffix {suffix!r}: use one of {known_suffixes()}, or --to csv|binary")
        return 2
    try:
        platform = load_platform(args.platform) if getattr(args, "platform", None) else default_platform()
        layout_in = layout_from_args(platform, args)
        layout_out = layout_from_args(platform, args, "to-", base=layout_in)
        ride = read_ride(args.input, platform, layout=layout_in, fmt=args.from_format)
        if args.title is not None:
            ride = Ride(ride.dofs, rate_hz=ride.rate_hz, title=args.title)
        if layout_out.header == "none" and abs(ride.rate_hz - layout_out.rate_hz) > 1e-6 * layout_out.rate_hz:
            layout_out = replace(layout_out, rate_hz=ride.rate_hz)  # a headerless file keeps the ride's rate
        write_ride(args.output, ride, platform, layout=layout_out, fmt=args.to_format)
    except (RideError, PlatformFileError, OSError) as exc:
        _error(str(exc))
        return 2
    if not getattr(args, "json", False):
        print(f"{args.output}: {ride.frames} frames, {ride.duration_s:.1f} s at {ride.rate_hz:g} Hz")
    else:
        import json

        print(json.dumps({"output": args.output, "frames": ride.frames, "rate_hz": ride.rate_hz}))
    return 0


def _mlimit(text: str) -> float:
    value = _number(text)
    if not MIN_MLIMIT <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be from {MIN_MLIMIT:g} to 1, got {text}")
    return value


def positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _error(message: str) -> None:
    print(f"nvmp: {message}", file=sys.stderr)


def cmd_analyze(args: argparse.Namespace) -> int:
    """Analyze every ride in args.rides; exit status 2 if any could not be read, else 0."""
    from nvmp.formats.platform_file import PlatformFileError, default_platform, load_platform

    ride_mod = importlib.import_module("nvmp.formats.ride")
    try:
        platform = load_platform(args.platform) if getattr(args, "platform", None) else default_platform()
    except PlatformFileError as exc:
        _error(str(exc))
        return 2
    try:
        layout = layout_from_args(platform, args)
    except ride_mod.RideError as exc:
        _error(str(exc))
        return 2
    methods = _METHOD_CHOICES[args.method]
    plots = _plot_paths(args.plot, args.rides) if args.plot else {}
    status = 0
    done: list[tuple[str, RideAnalysis, str | None]] = []
    for path in args.rides:
        try:
            ride = ride_mod.read_ride(path, platform, layout=layout, fmt=None)
        except ride_mod.RideError as exc:
            _error(str(exc))
            status = 2
            continue
        bar = _progress(args, ride.dofs.shape[0], path)
        try:
            result = analyze(
                platform, ride.dofs, ride.rate_hz, ride.title, mlimit=args.mlimit, cycle_budget=args.cycle_budget,
                progress=bar, methods=methods, dynamics_on=getattr(args, "dynamics_on", "scaled"),
            )  # fmt: skip
        finally:
            if bar is not None:
                bar.close()
        plot = plots.get(path)
        if plot is not None:
            try:
                from nvmp.analysis.analysis import plot_analysis

                plot_analysis(platform, ride.dofs, ride.rate_hz, plot, ride.title, analysis=result)
            except ImportError as exc:
                _error(f"--plot needs matplotlib ({exc})")
                status, plot = 2, None
            except OSError as exc:
                _error(f"{plot}: cannot write the plot: {exc.strerror or exc}")
                status, plot = 2, None
        done.append((path, result, plot))
    if args.json:
        out = []
        for path, result, plot in done:
            entry = {"file": path, **result.to_dict()}
            if plot is not None:
                entry["plot"] = plot
            out.append(entry)
        print(json.dumps(out, indent=2))
    elif done:
        print(format_report(platform, done))
    return status


def _plot_paths(out: str, rides: list[str]) -> dict[str, str]:
    """OUT for one ride; OUT-<stem>.png for several (a repeated stem gets -2, -3, ...)."""
    if len(rides) == 1:
        return {rides[0]: out}
    base = Path(out)
    suffix = base.suffix or ".png"
    paths: dict[str, str] = {}
    used: set[str] = set()
    for ride in rides:
        stem, k = Path(ride).stem, 1
        name = str(base.with_name(f"{base.stem if base.suffix else base.name}-{stem}{suffix}"))
        while name in used:
            k += 1
            name = str(base.with_name(f"{base.stem if base.suffix else base.name}-{stem}-{k}{suffix}"))
        used.add(name)
        paths.setdefault(ride, name)
    return paths


class ProgressBar:
    """A one-line progress bar redrawn in place on a terminal: 'analyzing FILE [#####.....] 45 %'."""

    def __init__(self, label: str, stream: TextIO, width: int = 30) -> None:
        self.label, self.stream, self.width = label, stream, width
        self._shown = -1

    def __call__(self, done: int, total: int) -> None:
        percent = 100 if total <= 0 else int(100 * done / total)
        if percent == self._shown:
            return
        self._shown = percent
        filled = self.width * percent // 100
        self.stream.write(f"\ranalyzing {self.label} [{'#' * filled}{'.' * (self.width - filled)}] {percent:3d} %")
        self.stream.flush()

    def close(self) -> None:
        if self._shown >= 0:
            self.stream.write("\r\033[K")
            self.stream.flush()


def _progress(args: argparse.Namespace, frames: int, label: str) -> ProgressBar | None:
    """A bar on stderr for long rides, unless --no-progress or stderr is not a terminal (then nothing)."""
    stream = sys.stderr
    if args.no_progress or frames <= PROGRESS_ABOVE or not getattr(stream, "isatty", lambda: False)():
        return None
    return ProgressBar(label, stream)


# ---- the human report --------------------------------------------------------------------------
_COLUMNS = ("Ride", "Frames", "Duration", "Violated", "Excess", "Max dml", "Avg dml", "Kept heur.", "Kept exact")


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def format_report(platform: object, rides: list[tuple[str, RideAnalysis, str | None]]) -> str:
    """The table (the paper's Table 1 columns first) and, per ride, its leg hits and envelope lines."""
    rows = []
    for path, a, _ in rides:
        rows.append(
            (
                path, f"{a.frames:,}", format_duration(a.duration_s), f"{a.violated:,}",
                "-" if a.excess is None else f"{a.excess:,}", paper_number(a.max_dml, 2), paper_number(a.avg_dml, 3),
                _percent(a.kept_heuristic), _percent(a.kept_exact),
            )
        )  # fmt: skip
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(_COLUMNS)]

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            v.ljust(w) if i == 0 else v.rjust(w) for i, (v, w) in enumerate(zip(cells, widths, strict=True))
        )

    lines = [line(_COLUMNS), *(line(r) for r in rows)]
    first = rides[0][1]
    lines.append(
        f"(dml = {first.mlimit:g} x heuristic cycles; excess = over {first.cycle_budget} cycles; "
        "Avg dml and Kept are means over the violated frames)"
    )
    for path, a, plot in rides:
        lines.append("")
        lines.extend(ride_details(platform, path, a, plot))
    return "\n".join(lines)


def ride_details(platform: object, path: str, a: RideAnalysis, plot: str | None = None) -> list[str]:
    """The lines under the table for one ride."""
    title = f' "{a.title}"' if a.title and a.title != Path(path).stem else ""
    out = [f"{path}{title}: {a.frames:,} frames at {a.rate_hz:g} Hz"]
    hits = []
    for k, letter in enumerate(a.leg_letters):
        if a.leg_short_frames[k]:
            hits.append(f"{letter} short {a.leg_short_frames[k]:,}")
        if a.leg_long_frames[k]:
            hits.append(f"{letter} long {a.leg_long_frames[k]:,}")
    out.extend(_wrap("  legs beyond their limits (frames): ", hits or ["none"]))
    out.append(f"  DOFs clamped to the software limits: {a.clamped_frames:,} frames")
    if a.cycles_max is not None and a.violated:
        out.append(f"  heuristic cycles over the violated frames: max {a.cycles_max}, mean {a.cycles_mean:.1f}")
    if a.exact_gain is not None and a.violated:
        out.append(
            f"  exact scaling keeps {100 * a.exact_gain:.1f} points more of the motion "
            f"({_percent(a.kept_exact)} vs {_percent(a.kept_heuristic)})"
        )
    for kind, counts, firsts, peaks, lo, hi, suffix in (
        ("velocity", a.velocity_exceed_frames, a.first_velocity_exceed, a.peak_velocity,
         platform.velocity_min, platform.velocity_max, "/s"),
        ("acceleration", a.acceleration_exceed_frames, a.first_acceleration_exceed, a.peak_acceleration,
         platform.acceleration_min, platform.acceleration_max, "/s^2"),
    ):  # fmt: skip
        beyond = [i for i in range(6) if counts[i]]
        if not beyond:
            out.append(f"  {kind}: within the limits")
            continue
        out.append(f"  {kind} beyond the limits:")
        for i in beyond:
            unit = DOF_UNITS[i] + suffix
            first = firsts[i]
            when = _when(first / a.rate_hz)
            out.append(
                f"    {DOF_NAMES[i]:5s} {counts[i]:,} frames, first frame {first} (t {when}), "
                f"peak {peaks[i]:+.3g} {unit} (limits {_limits(lo[i], hi[i])})"
            )
    out.extend(dynamics_details(a))
    if plot is not None:
        out.append(f"  plot: {plot}")
    return out


def dynamics_details(a: RideAnalysis) -> list[str]:
    """Leg forces, force-limit hits and the rider's head, for the lines under the table."""
    pose = (
        "the input pose (clamped, before scaling)"
        if a.dynamics_pose == "input"
        else f"the {a.dynamics_pose}-scaled pose"
    )
    lo, hi = a.force_limits
    out = [f"  leg forces on {pose} (N, + pushes the platform away from the base; limits {lo:+,.0f} .. {hi:+,.0f}):"]
    if all(v is None for v in a.leg_force_max):
        out.append("    none (no frames)" if not a.frames else "    none (every pose singular)")
        return out
    for k, letter in enumerate(a.leg_letters):
        parts = []
        for name, value, frame in (
            ("max", a.leg_force_max[k], a.leg_force_max_frame[k]),
            ("min", a.leg_force_min[k], a.leg_force_min_frame[k]),
        ):
            parts.append(f"{name} {value:+8,.0f} (frame {frame}, t {_when(frame / a.rate_hz)})")
        out.append(f"    {letter}  " + "   ".join(parts))
    if a.force_limit_frames:
        legs = ", ".join(f"{leg} {c:,}" for leg, c in zip(a.leg_letters, a.leg_force_limit_frames, strict=True) if c)
        first = a.force_limit_first_frame
        out.append(
            f"  beyond the leg force limits: {a.force_limit_frames:,} frames ({legs}), first frame {first} "
            f"(t {_when(first / a.rate_hz)})"
        )
    else:
        out.append("  leg forces: within the limits")
    if a.singular_frames:
        out.append(f"  singular poses (the legs cannot hold the platform; no forces): {a.singular_frames:,} frames")
    lo_g, hi_g = a.head_specific_force_axis_min_g, a.head_specific_force_axis_max_g
    axes = ", ".join(f"{axis} {lo_g[i]:+.2f} .. {hi_g[i]:+.2f}" for i, axis in enumerate("xyz"))
    out.append(
        f"  rider head: specific force (what the rider feels, 1 g up at rest) {a.head_specific_force_min_g:.2f} .. "
        f"{a.head_specific_force_max_g:.2f} g (max at frame {a.head_specific_force_max_frame}, "
        f"t {_when(a.head_specific_force_max_frame / a.rate_hz)})"
    )
    out.append(f"    per axis (x forward, y left, z up), g: {axes}")
    peak, frame = a.head_acceleration_max, a.head_acceleration_max_frame
    out.append(
        f"    acceleration max {peak:.2f} m/s^2 ({peak / STANDARD_GRAVITY:.2f} g) at frame {frame} "
        f"(t {_when(frame / a.rate_hz)})"
    )
    out.extend(scaling_note(a))
    return out


def scaling_note(a: RideAnalysis) -> list[str]:
    """Which of the scaled pose's dynamics figures come from the scaling's jumps, which from the ride itself."""
    if a.input_leg_force_range is None or a.head_specific_force_max_g is None:
        return []
    lo, hi = a.input_leg_force_range
    ride = [
        f"leg forces {lo:+,.0f} .. {hi:+,.0f} N, {a.input_force_limit_frames:,} frames beyond the limits,",
        f"rider head at most {a.input_head_specific_force_max_g:.2f} g, acceleration max "
        f"{a.input_head_acceleration_max:.2f} m/s^2",
    ]
    scaled = max(max(abs(v) for v in (*a.leg_force_min, *a.leg_force_max) if v is not None), 1.0)
    if scaled <= 1.1 * max(abs(lo), abs(hi), 1.0) and a.head_specific_force_max_g <= 1.1 * max(
        a.input_head_specific_force_max_g, 1.0
    ):
        return ["  the ride itself (clamped input, before scaling) gives much the same:", *(f"    {r}" for r in ride)]
    how = (
        f"the heuristic's cycle count changes in whole {100 * a.mlimit:g} % steps"
        if a.dynamics_pose == "heuristic"
        else "the exact method's factor changes"
    )
    return [
        f"  these forces and g come from the scaling's frame-to-frame jumps ({how}), not the ride;",
        f"    the ride itself (clamped input, before scaling, --dynamics-on input): {ride[0]}",
        f"    {ride[1]}",
    ]


def _when(seconds: float) -> str:
    """1.67 s under a minute, else m:ss.s (h:mm:ss past an hour)."""
    return f"{seconds:.2f} s" if seconds < 60 else format_duration(seconds)


def _wrap(head: str, items: list[str], width: int = 100) -> list[str]:
    """head + items joined by ', ', broken between items, continuation lines indented."""
    lines, line = [], head
    for k, item in enumerate(items):
        piece = item + ("," if k < len(items) - 1 else "")
        if line.strip() and len(line) + 1 + len(piece) > width and line != head:
            lines.append(line)
            line = "    " + piece
        else:
            line += ("" if line == head else " ") + piece
    lines.append(line)
    return lines


def _limits(lo: float, hi: float) -> str:
    if math.isclose(-lo, hi, rel_tol=1e-9):
        return f"+-{hi:.3g}"
    return f"{lo:+.3g} .. {hi:+.3g}"
