"""Fit the Moog 6DOF2000E joint geometry to its published limits and write the platform TOML.

Moog does not publish the joint geometry. What is published (../shared/reference/domain.md, §1):
legs 0.739-1.019 m (the paper); a heave command range of 0.4572 m from the settled bottom
(Moog's Ethernet interface); the DOF envelope (roll ±21°, pitch/yaw ±22°, heave ±0.178 m,
surge +0.259/-0.241 m, sway ±0.259 m); and the paper's Table 2 poses, which the real base
reached. The model:

1. A symmetric semi-regular hexagon: three pairs of base joints on a circle of radius Rb, pair
   centres 120° apart, joints ±θb about each centre; three pairs of platform joints on radius
   Rp, centres offset by 60°, ±θp. Each base joint connects to the nearest platform joint of the
   neighbouring pair. All joints lie in a plane (z = 0 in their frame). [A]
2. Pure heave spans exactly the stroke: all legs 0.739 m settled and 1.019 m at heave 0.4572 m.
   For identical legs this fixes the settled height z0 and the horizontal joint offset d:
   1.019² - 0.739² = (z0 + 0.4572)² - z0², d² = 0.739² - z0². [D]
3. Given Rb, θb and θp, Rp follows from |b_i - a_i|_horizontal = d. The script searches
   (Rb, θb, θp, orientation) for the layout whose pure surge and sway reach at neutral heave is
   largest, subject to: roll, pitch and yaw excursions of the envelope reachable alone at neutral
   heave, and the Table 2 poses inside the leg limits (hard constraints).

Run: python scripts/fit_moog_6dof2000e.py [--write] [--check]
  (no option)  print the fit and what it misses
  --write      also write nvmp/platforms/moog_6dof2000e.toml
  --check      exit 1 if the shipped TOML differs from what the fit produces (used by the tests)
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

from nvmp.core.platform import Platform
from nvmp.core.scaling import scale
from nvmp.formats.platform_file import dumps_platform

G = 9.80665
LEG_MIN, LEG_MAX = 0.739, 1.019
HEAVE_RANGE = 0.4572
NEUTRAL_HEAVE = HEAVE_RANGE / 2  # MCIS uses -0.2286 m (z down) for neutral
DEG = math.pi / 180
# Envelope, NVMP order roll, pitch, yaw, heave, surge, sway.
RANGE_MIN = np.array([-21 * DEG, -22 * DEG, -22 * DEG, round(NEUTRAL_HEAVE - 0.178, 10), -0.241, -0.259])
RANGE_MAX = np.array([21 * DEG, 22 * DEG, 22 * DEG, round(NEUTRAL_HEAVE + 0.178, 10), 0.259, 0.259])
VELOCITY = np.array([30 * DEG, 30 * DEG, 40 * DEG, 0.3, 0.5, 0.5])
ACCEL_MIN = -np.array([500 * DEG, 500 * DEG, 400 * DEG, 0.5 * G, 0.6 * G, 0.6 * G])
ACCEL_MAX = np.array([500 * DEG, 500 * DEG, 400 * DEG, round(0.7 * G, 10), 0.6 * G, 0.6 * G])
TABLE2 = np.array(
    [
        [-0.175, 0.035, 0.148, 0.251, 0.035, -0.013],
        [0.131, -0.105, -0.218, 0.260, -0.092, 0.006],
        [-0.087, -0.340, 0.061, 0.254, -0.114, 0.035],
    ]
)
TOML_PATH = Path(__file__).resolve().parent.parent / "nvmp" / "platforms" / "moog_6dof2000e.toml"

# Step 2: settled height and horizontal offset from the heave range.
Z0 = ((LEG_MAX**2 - LEG_MIN**2) - HEAVE_RANGE**2) / (2 * HEAVE_RANGE)
D = math.sqrt(LEG_MIN**2 - Z0**2)
RP_MIN = 0.30  # [A] platform joint circle at least 0.6 m across, to carry a cabin
PAIR_GAP = 0.08  # [A] m between the two joints of a pair, room for two universal joints
TABLE2_SLACK = 0.002  # [A] m: the real base reached Table 2, so keep them clear of the limits


def layout(rb: float, theta_b: float, theta_p: float, orientation: float, root: int):
    """Joints (base, platform) for one candidate, or None if no platform radius fits."""
    delta = (60 - theta_p - theta_b) * DEG
    disc = D**2 - (rb * math.sin(delta)) ** 2
    if disc < 0:
        return None
    rp = rb * math.cos(delta) + root * math.sqrt(disc)
    if not RP_MIN <= rp <= rb:
        return None
    if min(2 * rb * math.sin(theta_b * DEG), 2 * rp * math.sin(theta_p * DEG)) < PAIR_GAP:
        return None
    base, top = [], []
    for k in range(3):
        c = orientation + 120 * k
        # Legs counter-clockwise seen from above; legs 2k and 2k+1 share a base pair.
        for side in (-1, 1):
            a_ang = (c + side * theta_b) * DEG
            b_ang = (c + side * (60 - theta_p)) * DEG
            base.append([rb * math.cos(a_ang), rb * math.sin(a_ang), 0.0])
            top.append([rp * math.cos(b_ang), rp * math.sin(b_ang), 0.0])
    return np.array(base), np.array(top), rp


def make_platform(base: np.ndarray, top: np.ndarray, description: str = "") -> Platform:
    neutral = np.array([0, 0, 0, NEUTRAL_HEAVE, 0, 0.0])
    return Platform(
        name="Moog 6DOF2000E",
        description=description,
        base_joints=base,
        platform_joints=top,
        home_height=Z0,
        leg_min=LEG_MIN,
        leg_max=LEG_MAX,
        dof_min=RANGE_MIN,
        dof_max=RANGE_MAX,
        velocity_min=-VELOCITY,
        velocity_max=VELOCITY,
        acceleration_min=ACCEL_MIN,
        acceleration_max=ACCEL_MAX,
        neutral=neutral,
        park=np.zeros(6),
    )


def single_dof_reach(platform: Platform, heave: float | None = None) -> np.ndarray:
    """(6, 2) reach of each DOF alone, negative and positive, from (0,0,0,heave,0,0)."""
    centre = platform.neutral.copy()
    if heave is not None:
        centre[3] = heave
    far = np.array([1.0, 1.0, 1.0, 0.5, 1.0, 1.0])
    poses = np.repeat(centre[None], 12, axis=0)
    for i in range(6):
        poses[2 * i, i] -= far[i]
        poses[2 * i + 1, i] += far[i]
    # Exact scaling about `centre`: a platform whose neutral is the centre, limits opened wide.
    probe = Platform(
        **{**_fields(platform), "neutral": centre, "dof_min": np.full(6, -9.0), "dof_max": np.full(6, 9.0)}
    )
    kept = scale(probe, poses, method="exact").factor
    return (kept * np.repeat(far, 2)).reshape(6, 2) * np.array([-1, 1])


def _fields(p: Platform) -> dict:
    names = [f for f, spec in Platform.__dataclass_fields__.items() if spec.init]
    return {n: getattr(p, n) for n in names}


def evaluate(platform: Platform) -> tuple[float, dict]:
    reach = single_dof_reach(platform)
    need = np.stack([RANGE_MIN, RANGE_MAX], axis=1)
    need[3] -= NEUTRAL_HEAVE
    ratio = reach / np.where(need == 0, 1, need)
    table2 = platform.check(TABLE2).margin
    rotational_ok = np.all(ratio[:3] >= 1.0)
    score = float(np.min(ratio[4:])) if rotational_ok and np.all(table2 >= TABLE2_SLACK) else -1.0
    return score, {"reach": reach, "ratio": ratio, "table2_margin": table2}


def search():
    best = (-np.inf, None)
    rbs = np.arange(0.50, 1.001, 0.025)
    angles = np.arange(4.0, 30.01, 2.0)
    for rb, tb, tp, orient, root in itertools.product(rbs, angles, angles, (0.0, 60.0), (-1, 1)):
        geo = layout(rb, tb, tp, orient, root)
        if geo is None:
            continue
        score, _ = evaluate(make_platform(geo[0], geo[1]))
        if score > best[0]:
            best = (score, (rb, tb, tp, orient, root))
    # Refine around the best grid point by a shrinking coordinate search.
    params = list(best[1])
    steps = [0.0125, 1.0, 1.0]
    for _ in range(6):
        improved = True
        while improved:
            improved = False
            for k in range(3):
                for sign in (-1, 1):
                    trial = params.copy()
                    trial[k] = round(trial[k] + sign * steps[k], 6)
                    geo = layout(*trial)
                    if geo is None:
                        continue
                    score, _ = evaluate(make_platform(geo[0], geo[1]))
                    if score > best[0] + 1e-9:
                        best, params, improved = (score, tuple(trial)), trial, True
        steps = [s / 2 for s in steps]
    return best


def description(params, rp: float) -> str:
    rb, tb, tp, orient, _ = params
    return (
        "Moog 6DOF2000E, joint geometry fitted by scripts/fit_moog_6dof2000e.py (Moog does not publish it). "
        f"Base joints on radius {rb:.4f} m, pairs +-{tb:.3f} deg about {orient:.0f}/{orient + 120:.0f}/"
        f"{orient + 240:.0f} deg; platform joints on radius {rp:.4f} m, pairs +-{tp:.3f} deg about the "
        f"centres between; settled height {Z0:.4f} m so pure heave spans the stroke exactly."
    )


HEADER = """Moog 6DOF2000E: the default NVMP platform. GENERATED by scripts/fit_moog_6dof2000e.py --write;
edit the script, not this file (tests check the two agree).

Sources ([S] stated, [D] derived, [A] assumed; see ../shared/reference/domain.md and README):
- legs.min/max 0.739/1.019 m: the NVMP paper (Hulme & Pancotti) [S].
- heave command range 0.4572 m from the settled bottom; neutral at half of it, 0.2286 m
  (Moog Ethernet interface as implemented by the open-source MCIS host) [S].
- home_height: settled height of the platform joint plane so that pure heave spans exactly the
  stroke (all legs 0.739 m settled, 1.019 m at heave 0.4572 m) [D].
- joints: a symmetric semi-regular hexagon in two planes, fitted to maximise the pure surge and
  sway reach at neutral heave while roll +-21 deg, pitch and yaw +-22 deg are reachable alone and
  the paper's Table 2 poses are legal [A]. Origin of the platform frame = centre of the platform
  joint plane (the point the platform rotates about) [A].
- limits.*: the 6DOF2000E envelope (excursion, velocity, acceleration) as stated by two
  independent open-source drivers; heave range is neutral +-0.178 m [S].
- legs A-F counter-clockwise seen from above; A is the leg whose base joint comes first
  counter-clockwise from the front (+X) [A].
- dynamics: Moog publishes no mass data, so every value is assumed [A], reasoned in
  nvmp/core/dynamics.py: flying frame 150 kg, payload (cabin + rider) 400 kg with its COM 0.6 m above
  the joint plane, rider head 1.1 m above it, leg force limits -10/+10 kN (+ pushes)."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="write the TOML")
    parser.add_argument("--check", action="store_true", help="exit 1 if the shipped TOML differs")
    args = parser.parse_args()

    score, params = search()
    base, top, rp = layout(*params)
    platform = make_platform(base, top, description(params, rp))
    text = dumps_platform(platform, header=HEADER)
    if args.check:
        same = TOML_PATH.exists() and TOML_PATH.read_text(encoding="utf-8") == text
        print("shipped TOML matches the fit" if same else f"{TOML_PATH} differs from the fit: rerun with --write")
        return 0 if same else 1

    _, info = evaluate(platform)
    print(f"settled height z0 = {Z0:.5f} m, horizontal joint offset d = {D:.5f} m")
    print(f"legs lean {math.degrees(math.atan2(D, Z0)):.1f} deg from vertical settled, "
          f"{math.degrees(math.atan2(D, Z0 + HEAVE_RANGE)):.1f} deg at the top")  # fmt: skip
    rb, tb, tp, orient, root = params
    print(f"best layout: Rb {rb:.4f} m, theta_b {tb:.3f} deg, Rp {rp:.4f} m, theta_p {tp:.3f} deg, "
          f"orientation {orient:.0f} deg (score {score:.3f})")  # fmt: skip
    print("\nsingle-DOF reach at neutral heave (reached / envelope):")
    names = ("roll", "pitch", "yaw", "heave", "surge", "sway")
    need = np.stack([RANGE_MIN, RANGE_MAX], axis=1)
    need[3] -= NEUTRAL_HEAVE
    for i, name in enumerate(names):
        unit, k = ("deg", 1 / DEG) if i < 3 else ("m", 1.0)
        lo, hi = info["reach"][i] * k
        nlo, nhi = need[i] * k
        miss = [f"misses {side} by {abs(n - r):.3f} {unit}" for side, r, n in (("-", lo, nlo), ("+", hi, nhi))
                if abs(r) < abs(n) - 1e-9]  # fmt: skip
        print(f"  {name:6s} {lo:+8.3f} .. {hi:+8.3f} {unit:3s} of {nlo:+8.3f} .. {nhi:+8.3f}  "
              f"{'; '.join(miss) if miss else 'reached'}")  # fmt: skip
    heaves = np.linspace(0.0, HEAVE_RANGE, 47)
    best_surge = max(((h, single_dof_reach(platform, h)) for h in heaves), key=lambda t: np.min(np.abs(t[1][4:])))
    print(f"\nbest heave for surge/sway: {best_surge[0]:.3f} m -> surge {best_surge[1][4, 0]:+.3f} .. "
          f"{best_surge[1][4, 1]:+.3f} m, sway {best_surge[1][5, 0]:+.3f} .. {best_surge[1][5, 1]:+.3f} m "
          "(the envelope's +-0.26 m needs the hardware's augmentation of pure DOFs)")  # fmt: skip
    print(f"pure heave range: {platform.leg_lengths([0, 0, 0, 0, 0, 0])[0]:.4f} m legs settled, "
          f"{platform.leg_lengths([0, 0, 0, HEAVE_RANGE, 0, 0])[0]:.4f} m at {HEAVE_RANGE} m")  # fmt: skip
    print("Table 2 poses, smallest leg margin (m):", np.round(info["table2_margin"], 4))
    if args.write:
        TOML_PATH.write_text(text, encoding="utf-8")
        print(f"\nwrote {TOML_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
