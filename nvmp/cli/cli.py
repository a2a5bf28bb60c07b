"""The `nvmp` command line: a thin shell over the numerical core.

Exit status: 0 on success, 1 when some rows could not be solved (fk) or are out of range
(ik --strict), 2 on bad input (a clear one-line message on stderr). When stdout is closed early
(`nvmp analyze ... --json | head`) the command stops quietly with status 141, what a shell reports
for a program ended by SIGPIPE: a pipeline under `set -o pipefail` sees it was cut short.

`nvmp ik` prints CSV (row, the leg letters, out of range) that `nvmp fk` reads by its header, and
`nvmp fk` prints CSV (row, the six DOFs, iterations, note) that `nvmp ik` reads: `nvmp ik poses.csv
| nvmp fk -` gives the poses back (to about 1e-9: nine decimals).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

from nvmp.core import kinematics
from nvmp.core.dofs import DOF_NAMES, DOF_UNITS
from nvmp.core.platform import Platform
from nvmp.formats.csv_rows import RowsError, parse_rows
from nvmp.formats.platform_file import PlatformFileError, default_platform, load_platform
from nvmp.sim.moog_base import ENGAGE_DELAY, WATCHDOG_S

CONVENTIONS = """\
conventions:
  DOFs, in this order everywhere: roll, pitch, yaw (rad), heave, surge, sway (m).
  Frame: right-handed, X forward (surge), Y left (sway), Z up (heave). Heave is measured up
  from the settled (park) position, so the 6DOF2000E's neutral pose has heave 0.2286 m.
  Rotation Q = Rz(yaw) Ry(pitch) Rx(roll): +roll lowers the right side (-Y), +pitch lowers the
  front (+X), +yaw turns the front to the left (+Y), seen from above counter-clockwise.
  Leg lengths are joint centre to joint centre, in metres, legs A-F (see `nvmp platform`).
"""


class CliError(Exception):
    """Bad input: printed as one line, exit status 2."""


def _platform(args: argparse.Namespace) -> Platform:
    return load_platform(args.platform) if args.platform else default_platform()


def _read_text(source: str) -> tuple[str, str]:
    if source == "-":
        return sys.stdin.read(), "<stdin>"
    try:
        return Path(source).read_text(encoding="utf-8"), source
    except (OSError, UnicodeDecodeError) as exc:
        raise CliError(f"{source}: cannot read: {exc}") from exc


def cmd_platform(args: argparse.Namespace) -> int:
    platform = _platform(args)
    info = platform.to_dict()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{platform.name}\n{platform.description}\n")
    print(f"legs {platform.leg_min:.4f} .. {platform.leg_max:.4f} m; home height {platform.home_height:.4f} m")
    print(f"{'leg':4s} {'colour':8s} {'base joint (m)':>28s} {'platform joint (m)':>28s}")
    for i, letter in enumerate(platform.letters):
        a, b = platform.base_joints[i], platform.platform_joints[i]
        print(f"{letter:4s} {platform.colors[i]:8s} {_triple(a):>28s} {_triple(b):>28s}")
    print(
        f"\n{'dof':6s} {'unit':4s} {'range':>20s} {'velocity':>20s} {'acceleration':>22s} {'neutral':>8s} {'park':>8s}"
    )
    for i, name in enumerate(DOF_NAMES):
        print(
            f"{name:6s} {DOF_UNITS[i]:4s} {_pair(platform.dof_min[i], platform.dof_max[i]):>20s} "
            f"{_pair(platform.velocity_min[i], platform.velocity_max[i]):>20s} "
            f"{_pair(platform.acceleration_min[i], platform.acceleration_max[i]):>22s} "
            f"{platform.neutral[i]:8.4f} {platform.park[i]:8.4f}"
        )
    print(f"\nneutral leg lengths: {_row(platform.leg_lengths(platform.neutral))}")
    print(f"park leg lengths:    {_row(platform.leg_lengths(platform.park))}")
    return 0


def _triple(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.4f}" for x in v) + ")"


def _pair(lo: float, hi: float) -> str:
    return f"{lo:+.4f} .. {hi:+.4f}"


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.6f}" for v in values)


def _six_column_rows(args: argparse.Namespace, names: list[str] | tuple[str, ...]) -> tuple[np.ndarray, str]:
    """The CSV rows of six numbers `ik` and `fk` read (file or stdin), and where they came from.

    A header row naming all six `names` picks those columns (what the other command prints).
    """
    text, source = _read_text(args.file)
    try:
        return parse_rows(text, 6, source, names=names), source
    except RowsError as exc:
        raise CliError(str(exc)) from exc


def _csv_out() -> csv.writer:
    """CSV rows on stdout; names with commas, quotes or newlines are quoted."""
    return csv.writer(sys.stdout, lineterminator="\n")


def cmd_ik(args: argparse.Namespace) -> int:
    platform = _platform(args)
    poses, _ = _six_column_rows(args, DOF_NAMES)
    report = platform.check(poses)
    rows = []
    for i in range(len(poses)):
        rows.append(
            {
                "row": i + 1,
                "dofs": poses[i].tolist(),
                "lengths": report.lengths[i].tolist(),
                "legal": bool(report.legal[i]),
                "violations": _violations(platform, report, i),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        # Nine decimals (a nanometre): `nvmp fk` reads this back to the poses within about 1e-9.
        out = _csv_out()
        out.writerow(["row", *platform.letters, "out of range"])
        for r in rows:
            out.writerow([r["row"], *(f"{v:.9f}" for v in r["lengths"]), "; ".join(r["violations"])])
    return 1 if args.strict and not all(r["legal"] for r in rows) else 0


def _violations(platform: Platform, report: object, i: int) -> list[str]:
    out = []
    for k, letter in enumerate(platform.letters):
        if report.short[i, k]:
            out.append(f"{letter} short by {report.shortfall[i, k]:.6f} m")
        if report.long[i, k]:
            out.append(f"{letter} long by {report.overshoot[i, k]:.6f} m")
    return out


def cmd_fk(args: argparse.Namespace) -> int:
    platform = _platform(args)
    lengths, source = _six_column_rows(args, platform.letters)
    # Each row warm-starts from the previous solved pose: consecutive rows of a recording are
    # close together, so Newton needs 2-4 iterations instead of starting at neutral every time.
    guess = platform.neutral
    rows = []
    for i, row in enumerate(lengths):
        result = kinematics.forward(platform, row, guess=guess)
        if not bool(result.converged):
            result = kinematics.forward(platform, row)  # retry from neutral
        entry: dict = {"row": i + 1, "lengths": row.tolist()}
        if bool(result.converged):
            guess = result.dofs
            entry.update(dofs=result.dofs.tolist(), iterations=int(result.iterations))
            entry["legal"] = bool(platform.is_legal(result.dofs))
        else:
            entry["error"] = f"{result.reason}; residual {float(result.residual):.3g} m"
        rows.append(entry)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        out = _csv_out()
        out.writerow(["row", *DOF_NAMES, "iterations", "note"])
        for r in rows:
            if "error" in r:
                out.writerow([r["row"], *[""] * 6, "", f"error: {r['error']}"])
            else:
                note = "" if r["legal"] else "legs out of range"
                out.writerow([r["row"], *(f"{v:.9f}" for v in r["dofs"]), r["iterations"], note])
    failed = [r for r in rows if "error" in r]
    for r in failed:
        print(f"{source}: row {r['row']}: forward kinematics failed: {r['error']}", file=sys.stderr)
    return 1 if failed else 0


def _ride(args: argparse.Namespace, platform: Platform) -> object:
    from nvmp.formats.ride import RideError, read_ride
    from nvmp.web.server import DEMO_RIDE

    if args.no_ride:
        return None
    path = Path(args.ride) if args.ride else DEMO_RIDE
    if not (args.ride or path.exists()):
        return None
    try:
        return read_ride(path, platform)
    except RideError as exc:
        raise CliError(str(exc)) from exc


def _core_kwargs(args: argparse.Namespace, platform: Platform) -> dict:
    """The simulation's options, as `serve` and `core` take them."""
    from nvmp.io.joystick import pygame_backend

    ride = _ride(args, platform)
    return dict(
        demo=args.demo, stats_file=args.stats_file, ride=ride, play=args.play and ride is not None,
        joystick=None if args.no_joystick else pygame_backend,
        net_host=args.net_host, moog_port=args.moog_port, moog_revision=args.moog_revision,
        engage_delay=args.engage_delay, moog_watchdog=args.moog_watchdog, net_port=args.net_port,
        moog_output=args.moog_output, operator_token=args.operator_token,
        joystick_mappings=None if args.joystick_mappings == "" else Path(args.joystick_mappings),
    )  # fmt: skip


def _recordings(args: argparse.Namespace) -> Path | None:
    return None if args.recordings == "" else Path(args.recordings)


def cmd_serve(args: argparse.Namespace) -> int:
    from nvmp.web.server import ServeError, serve

    if args.workers:
        from nvmp.cli.supervisor import supervise

        return supervise(args)
    platform = _platform(args)
    try:
        return serve(
            platform, args.host, args.port, recordings=_recordings(args), charts=args.charts,
            **_core_kwargs(args, platform),
        )  # fmt: skip
    except ServeError as exc:
        raise CliError(str(exc)) from exc


def cmd_core(args: argparse.Namespace) -> int:
    from nvmp.io.rt_core import run_core

    platform = _platform(args)
    try:
        return run_core(platform, args.link, **_core_kwargs(args, platform))
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot start the core: {exc}") from exc


def cmd_web(args: argparse.Namespace) -> int:
    from nvmp.web.server import ServeError
    from nvmp.web.worker import run_web

    try:
        return run_web(
            args.core, args.worker_index, args.host, args.port, args.reuse_port, _recordings(args), args.charts
        )
    except (ServeError, ValueError) as exc:
        raise CliError(str(exc)) from exc


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 0 <= n <= 64:
        raise argparse.ArgumentTypeError(f"not a number of web workers (0..64): {text!r}")
    return n


def _link(text: str) -> str:
    from nvmp.io.core_link import endpoints

    try:
        endpoints(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return text


def _port(text: str) -> int:
    """A TCP/UDP port 1..65535 (argparse prints the error as one line, exit status 2)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"not a port number (1..65535): {text!r}")
    return port


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, _port(port)


def cmd_meshes(args: argparse.Namespace) -> int:
    from nvmp.io.meshes import MESH_ROOT, slug, write_meshes

    platform = _platform(args)
    out = Path(args.out) if args.out else MESH_ROOT / slug(platform.name)
    for path in write_meshes(platform, out):
        print(path)
    return 0


def _web_options(p: argparse.ArgumentParser) -> None:
    """What a web server (`serve`, `web`) is asked: where it listens, recordings, charts."""
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, loopback only)")
    p.add_argument("--port", type=_port, default=8080, help="port (default 8080); a busy port is an error")
    p.add_argument(
        "--recordings", default="recordings", metavar="DIR", help="folder for recordings (default ./recordings)"
    )
    p.add_argument(
        "--charts", choices=("corner", "large", "off"), default="corner",
        help="how every new tab shows its live charts: one in the corner (default), all large, or hidden",
    )  # fmt: skip


def _core_options(p: argparse.ArgumentParser) -> None:
    """What the simulation is asked (`serve`, `core`): demo, ride, statistics, network roles, joysticks."""
    from nvmp.cli.ride_commands import positive_float

    p.add_argument("--demo", action="store_true", help="start every new tab in the built-in demo motion")
    p.add_argument("--stats-file", type=Path, help="rewrite loop statistics (JSON) to this file every second")
    p.add_argument("--ride", metavar="FILE", help="ride offered to every tab (default: rides/daytona.ride)")
    p.add_argument("--no-ride", action="store_true", help="offer no ride")
    p.add_argument("--play", action="store_true", help="every new tab starts playing the ride, looped")
    p.add_argument(
        "--moog-port",
        type=_port,
        metavar="PORT",
        help="listen like a Moog 6DOF2000E on this UDP port (the hardware's is 991, which needs root)",
    )
    p.add_argument(
        "--moog-revision",
        choices=("E11", "E16"),
        default="E11",
        help="interface heave zero: E11 settled bottom (default), E16 neutral",
    )
    p.add_argument(
        "--engage-delay",
        type=positive_float,
        default=ENGAGE_DELAY,
        metavar="S",
        help=f"the virtual base's engage time (default {ENGAGE_DELAY:g} s, as the hardware)",
    )
    p.add_argument(
        "--moog-watchdog",
        type=positive_float,
        default=WATCHDOG_S,
        metavar="S",
        help=f"the virtual base faults when no valid packet has arrived for this long (default {WATCHDOG_S:g} s, "
        "judged by the kernel's arrival times)",
    )
    p.add_argument("--net-port", type=_port, metavar="PORT", help="receive NVMP frames on this UDP port")
    p.add_argument(
        "--net-host",
        default="127.0.0.1",
        metavar="ADDR",
        help="address the UDP listeners bind (default 127.0.0.1, loopback only)",
    )
    p.add_argument(
        "--moog-output",
        type=_host_port,
        metavar="HOST:PORT",
        help="drive a real 6DOF2000E at HOST:PORT (off unless given; the operator arms it in the GUI)",
    )
    p.add_argument(
        "--operator-token",
        metavar="TOKEN",
        help="the secret that arms --moog-output (default: a random one, printed at start)",
    )
    p.add_argument("--no-joystick", action="store_true", help="no joystick input (pygame/SDL is not started)")
    p.add_argument(
        "--joystick-mappings", default="joystick-mappings", metavar="DIR",
        help="folder for saved joystick mappings, one file per device model (default ./joystick-mappings)",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    from nvmp.cli.ride_commands import add_analyze_parser, add_convert_parser

    parser = argparse.ArgumentParser(
        prog="nvmp",
        description="NVMP: a virtual 6-DOF motion platform (Moog 6DOF2000E by default).",
        epilog=CONVENTIONS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--platform", metavar="FILE", help="platform TOML file (default: the built-in Moog 6DOF2000E)")
    common.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser(
        "platform",
        parents=[common],
        help="print the platform geometry, limits, neutral and park poses",
        description="Print the platform's joints (m), leg limits (m), DOF limits and poses.",
        epilog=CONVENTIONS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.set_defaults(func=cmd_platform)

    p = sub.add_parser(
        "ik",
        parents=[common],
        help="poses in, leg lengths out (inverse kinematics)",
        description="Read poses (CSV: roll, pitch, yaw in rad; heave, surge, sway in m; header optional) "
        "and print the six leg lengths (m) per pose, flagging each leg that is out of range.",
        epilog=CONVENTIONS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", nargs="?", default="-", metavar="FILE|-", help="CSV file of poses, or - for stdin")
    p.add_argument("--strict", action="store_true", help="exit with status 1 if any pose is out of range")
    p.set_defaults(func=cmd_ik)

    p = sub.add_parser(
        "fk",
        parents=[common],
        help="leg lengths in, poses out (forward kinematics)",
        description="Read leg lengths (CSV: six lengths in m, legs A-F; header optional) and print the pose "
        "(roll, pitch, yaw in rad; heave, surge, sway in m) per row by Newton-Raphson, each row warm-started "
        "from the previous one. Rows that do not converge get an error line and exit status 1.",
        epilog=CONVENTIONS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", nargs="?", default="-", metavar="FILE|-", help="CSV file of leg lengths, or - for stdin")
    p.set_defaults(func=cmd_fk)

    p = sub.add_parser(
        "serve",
        parents=[common],
        help="start the browser simulator: one independent platform per browser tab",
        description="Start the NVMP simulator. Every browser tab that opens the printed URL is one trainee "
        "with his own platform, simulated at 60 Hz. Binds loopback only unless --host says otherwise "
        "(use --host 0.0.0.0 for a classroom LAN).",
        epilog=CONVENTIONS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _web_options(p)
    _core_options(p)
    p.add_argument(
        "--workers", type=_workers, default=os.cpu_count() or 1, metavar="N",
        help="web processes sharing the port, with the 60 Hz core in a process of its own (default: one per "
        "core of this machine; docs/deploy.md); 0: everything in this one process",
    )  # fmt: skip
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "core",
        parents=[common],
        help="run the real-time core alone (every tab's 60 Hz tick, network roles, joysticks) for `nvmp web` workers",
        description="The real-time core of a classroom spread over processes or machines (docs/deploy.md): "
        "it runs every trainee's platform and serves the web workers that reach it at --link.",
    )
    p.add_argument(
        "--link", type=_link, required=True, metavar="ADDR",
        help="ZeroMQ address the workers reach: tcp://HOST:PORT (uses PORT and PORT+1) or ipc:///PATH",
    )  # fmt: skip
    _core_options(p)
    p.set_defaults(func=cmd_core)

    p = sub.add_parser(
        "web",
        help="run one web worker: a viser server for browser tabs, fed by an `nvmp core`",
        description="One web worker (docs/deploy.md): the tabs that connect to it get their platform from "
        "the real-time core at --core.",
    )
    p.add_argument("--core", type=_link, required=True, metavar="ADDR", help="the core's --link address")
    p.add_argument(
        "--worker-index", type=int, default=1, metavar="K",
        help="this worker's number, unique among the core's workers (0..1999; default 1)",
    )  # fmt: skip
    p.add_argument(
        "--reuse-port", action="store_true", help="share --port with other workers on this machine (SO_REUSEPORT)"
    )
    _web_options(p)
    p.set_defaults(func=cmd_web)

    p = sub.add_parser(
        "meshes",
        parents=[common],
        help="rebuild the platform's 3D model (GLB files) from its geometry",
        description="Build the 3D model of the platform (base, braces, cylinders, pistons, flying frame, "
        "cabin, model computer) with trimesh and write GLB files, by default into meshes/<platform>/.",
    )
    p.add_argument("--out", help="output folder (default meshes/<platform name>)")
    p.set_defaults(func=cmd_meshes)

    add_convert_parser(sub, common)
    add_analyze_parser(sub, common)
    return parser


BROKEN_PIPE_STATUS = 141  # 128 + SIGPIPE: what a shell reports for `yes | head`


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `nvmp` console script."""
    args = build_parser().parse_args(argv)
    try:
        status = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except (CliError, PlatformFileError) as exc:
        print(f"nvmp: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`nvmp analyze --json | head`): stop quietly. stdout is pointed at
        # devnull so that the interpreter's final flush of what is left cannot raise again.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
            pass
        return BROKEN_PIPE_STATUS


if __name__ == "__main__":
    sys.exit(main())
