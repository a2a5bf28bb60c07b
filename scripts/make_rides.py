"""Make the sample rides in rides/: three synthetic stand-ins for the paper's proprietary Moog rides.

Each ride is `nvmp.analysis.ride_synth.synthesize(default_platform(), kind, seconds, seed)` at 60 Hz (the
models are documented there), written with NVMP's ride writer both as CSV (rides/<name>.csv) and as
a Moog-style 16-bit binary file (rides/<name>.ride, default layout: no header, big-endian, Moog
channel order roll, pitch, heave, surge, yaw, sway). The seeds are fixed: for each kind, of seeds
1-8 the one whose violated-frame fraction is nearest the paper's Table 1 figure for its ride.

Run: python scripts/make_rides.py [--check]
  (no option)  write the six files and print their figures (a Markdown table, as in rides/README.md)
  --check      regenerate in memory and exit 1 if any file in rides/ differs, byte for byte
               (tests/analysis/test_ride_synth.py runs this, so the shipped rides stay what the script makes)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nvmp.analysis.ride_synth import synthesize
from nvmp.core.dofs import DOF_NAMES
from nvmp.core.platform import Platform
from nvmp.core.scaling import scale
from nvmp.formats.platform_file import default_platform
from nvmp.formats.ride import Ride, write_ride

RIDES_DIR = Path(__file__).resolve().parent.parent / "rides"
RATE_HZ = 60.0
FORMATS = (".csv", ".ride")


@dataclass(frozen=True)
class RideSpec:
    name: str  # file stem in rides/
    kind: str  # nvmp.analysis.ride_synth kind
    seconds: float
    seed: int
    title: str
    paper: str  # the paper's ride it stands in for


RIDES = (
    RideSpec("aggressive_driving", "aggressive", 280.0, 4, "Aggressive driving (synthetic)", "Flight"),
    RideSpec("smooth_vehicle", "smooth", 240.0, 1, "Slow and smooth vehicle (synthetic)", "Smooth"),
    RideSpec("daytona", "daytona", 300.0, 2, "Daytona race car (synthetic)", "Daytona"),
)


# Rounded to 0.1 um / 0.1 urad (far below the 16-bit step of ~8 um): the CSV text then does not
# depend on the last bit a particular CPU or numpy build gives sin/exp/convolve, so --check holds
# on any machine, and the files are smaller.
ROUND_DECIMALS = 7


def build(spec: RideSpec, platform: Platform) -> Ride:
    dofs = synthesize(platform, spec.kind, spec.seconds, spec.seed, rate_hz=RATE_HZ)
    return Ride(np.round(dofs, ROUND_DECIMALS), rate_hz=RATE_HZ, title=spec.title)


def encode(ride: Ride, platform: Platform, suffix: str) -> bytes:
    """The file's bytes as write_ride writes them (through a temporary file: the writer is the API)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"ride{suffix}"
        write_ride(path, ride, platform)
        return path.read_bytes()


def figures(ride: Ride, platform: Platform) -> dict:
    """The paper's Table 1 columns (heuristic scaling) plus duration and the envelope check."""
    dofs = ride.dofs
    result = scale(platform, dofs)
    violated = result.violated
    velocity = np.diff(dofs, axis=0) * ride.rate_hz
    accel = np.diff(dofs, n=2, axis=0) * ride.rate_hz**2
    v_ratio = np.where(velocity >= 0, velocity / platform.velocity_max, velocity / platform.velocity_min)
    a_ratio = np.where(accel >= 0, accel / platform.acceleration_max, accel / platform.acceleration_min)
    worst = int(np.argmax(v_ratio.max(axis=0)))
    return {
        "frames": ride.frames,
        "duration_s": ride.duration_s,
        "violated": int(violated.sum()),
        "violated_pct": 100.0 * float(violated.mean()),
        "excess": int(result.excess.sum()),
        "max_dml": float(result.dml.max()),
        "avg_dml": float(result.dml[violated].mean()) if violated.any() else 0.0,
        "max_v_ratio": float(v_ratio.max()),
        "max_v_dof": DOF_NAMES[worst],
        "frames_over_v": int((v_ratio > 1).any(axis=1).sum()),
        "frames_over_a": int((a_ratio > 1).any(axis=1).sum()),
    }


def table(rows: list[tuple[RideSpec, dict, dict[str, int]]]) -> str:
    head = (
        "| ride | stands in for | kind, seed | frames | duration | violated | excess | max dml | avg dml "
        "| max \\|v\\| / limit | frames over v / a limit | CSV | binary |"
    )
    lines = [head, "|" + "---|" * len(head.split(" | "))]
    for spec, f, sizes in rows:
        lines.append(
            f"| {spec.name} | {spec.paper} | {spec.kind}, {spec.seed} | {f['frames']} | "
            f"{f['duration_s'] / 60:.2f} min | {f['violated']} ({f['violated_pct']:.1f} %) | {f['excess']} | "
            f"{f['max_dml']:.2f} | {f['avg_dml']:.3f} | {f['max_v_ratio']:.2f} ({f['max_v_dof']}) | "
            f"{f['frames_over_v']} / {f['frames_over_a']} | {sizes['.csv'] / 1e6:.2f} MB | "
            f"{sizes['.ride'] / 1e3:.0f} kB |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if the files in rides/ differ")
    args = parser.parse_args()

    platform = default_platform()
    stale: list[str] = []
    rows = []
    for spec in RIDES:
        ride = build(spec, platform)
        sizes = {}
        for suffix in FORMATS:
            data = encode(ride, platform, suffix)
            path = RIDES_DIR / f"{spec.name}{suffix}"
            sizes[suffix] = len(data)
            if args.check:
                if not path.exists():
                    stale.append(f"{path} is missing")
                elif path.read_bytes() != data:
                    stale.append(f"{path} differs from what the script makes")
            else:
                RIDES_DIR.mkdir(exist_ok=True)
                path.write_bytes(data)
        if not args.check:
            rows.append((spec, figures(ride, platform), sizes))
    if args.check:
        for line in stale:
            print(line)
        print("rides/ is stale: rerun python scripts/make_rides.py" if stale else "rides/ matches the script")
        return 1 if stale else 0
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
