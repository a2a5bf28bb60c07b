"""Synthetic sample rides: three small vehicle-motion models in the character of the paper's rides.

The paper's Table 1 rides ("Flight", an aggressive driving simulator; "Smooth", a slow and smooth
vehicle simulator; "Daytona", a race car) are proprietary Moog files. `synthesize` makes stand-ins
of the same character for any platform: `synthesize(platform, kind, seconds, seed)` returns the
frames (n, 6) in NVMP order (roll, pitch, yaw in rad; heave from the settled position, surge, sway
in m) at `rate_hz`. Pure numpy and deterministic: the same (kind, seconds, seed, rate) gives the
same array, bit for bit, on the same machine. scripts/make_rides.py writes the shipped rides/ from
it with fixed seeds (aggressive 4, smooth 1, daytona 2; see rides/README.md).

Each kind is a vehicle model, then a motion-cueing stage that turns the vehicle's motion into
platform DOFs, then a common finish:

- **aggressive**: a car driven hard in town at about 16 m/s. A random sequence of manoeuvres,
  each a smooth envelope: full-throttle launches (+3..+5 m/s^2), hard braking (-5..-8.5 m/s^2),
  lane changes (one full sine of lateral acceleration), corners (sustained lateral acceleration,
  often with braking before and a launch after) and slaloms. A bumpy road: band-limited roughness
  (0.5-6 Hz) on the left and right wheel tracks, speed bumps and one-sided potholes; the rear
  wheels see the road wheelbase / speed later than the front; the body follows through a
  1.4 Hz, damping 0.35 suspension. Cueing is classical washout: surge and sway are the
  longitudinal and lateral accelerations through a third-order high-pass with the double
  integration (impulse response (t - w t^2 / 2) e^-wt, so a sustained acceleration washes back
  to zero); pitch and roll add tilt coordination (asin of the low-passed acceleration over g,
  second-order critically damped low-pass) to the body's dive and roll and to the road's pitch
  and roll; yaw is the yaw rate (lateral acceleration / speed) through a second-order high-pass
  with the integration; heave is the body's road heave.
- **smooth**: a slow, heavy vehicle (a tour tram or a boat at low speed) cued by position, no
  washout. Long holds (10-25 s, almost still) alternate with drives (15-30 s) of gentle
  low-frequency motion (0.03-0.25 Hz in every DOF), and most drives contain one slow, large
  excursion (rise 2.5-4 s, hold 1.5-4 s, fall 2.5-4 s), either way round: a hill climb or descent
  (pitch, surge, heave), a long curve (roll, sway, yaw, heave), a crest or dip (heave, pitch,
  surge) or a climbing curve (five DOFs), each taking its DOFs to 70-100 % of their range at once.
  Few frames go beyond the legs' reach, but those go deep (the paper's "Smooth": far fewer
  violations than "Flight", the largest dml).
- **daytona**: a stock car on a 2.5-mile tri-oval at about 85 m/s: laps of 46-48 s, each with two
  long banked left turns (turns 1-2 and 3-4, about 2.1-2.6 g of lateral acceleration) and the
  tri-oval's dogleg, small throttle lifts at the turn entries, now and then a pass (a lane change
  on a straight). Cueing is game-style for a race car: the lateral acceleration (low-passed) is
  held as sustained roll (tilt coordination) and sway, with a washed-out onset on top, yaw is the
  washed-out yaw rate, heave dips with the banked turns' vertical load. The road: track seams
  every ~0.1 lap and a bump at a fixed place each lap (the same bump every lap, as on a real
  track), through a stiff 2 Hz suspension as for the car above; chassis vibration, a few
  sinusoids at 7-12 Hz with slowly wandering amplitudes. Mostly inside the legs' reach; the turn
  entries (sustained plus onset sway on top of the roll) go a little beyond it.

Common finish: the motion (deviation from the neutral pose) fades in over the first 3 s and out
over the last 3 s, so a ride starts and ends at neutral (loops seamlessly); then every DOF is
saturated softly toward the platform's software excursion limits: identity up to 75 % of the way
from neutral to a limit, tanh-shaped beyond it, so no DOF ever leaves the software range and no
limit is hit with a step. The cueing gains are tuned for the Moog 6DOF2000E; on another platform
the same vehicle motion is only limited to that platform's range.

Random numbers come from `numpy.random.default_rng((seed, kind index))`, so the three kinds never
share a stream. The models keep velocities within the 6DOF2000E's limits; accelerations may
exceed them on a few frames at bumps and potholes, as a real ride's would (`nvmp analyze` reports
such frames; rides/README.md has the figures of the shipped rides).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.core.limits import clamp_dofs

if TYPE_CHECKING:
    from nvmp.core.platform import Platform

KINDS: tuple[str, ...] = ("aggressive", "smooth", "daytona")
G = 9.80665
FADE_S = 3.0  # s of fade-in and fade-out of the motion at the ride's start and end
KNEE = 0.25  # soft limiting starts this fraction of the room short of each software limit


def synthesize(platform: Platform, kind: str, seconds: float, seed: int, rate_hz: float = 60.0) -> np.ndarray:
    """Frames (round(seconds * rate_hz), 6) of a synthetic ride of `kind` (one of KINDS), NVMP order, SI."""
    if kind not in KINDS:
        raise ValueError(f"unknown ride kind {kind!r}; choose one of {', '.join(KINDS)}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    n = int(round(seconds * rate_hz))
    if n < 2:
        raise ValueError(f"a ride needs at least 2 frames, got {seconds} s at {rate_hz} Hz")
    dt = 1.0 / rate_hz
    t = np.arange(n) * dt
    rng = np.random.default_rng((int(seed), KINDS.index(kind)))
    model = {"aggressive": _aggressive, "smooth": _smooth, "daytona": _daytona}[kind]
    motion = model(rng, t, dt)  # (n, 6) deviation from neutral
    fade = np.minimum(_ramp(t / FADE_S), _ramp((t[-1] - t) / FADE_S))
    return soft_limit(platform, platform.neutral + fade[:, None] * motion)


def soft_limit(platform: Platform, dofs: np.ndarray, knee: float = KNEE) -> np.ndarray:
    """Saturate DOFs (..., 6) smoothly toward the software limits: identity until `knee` of the room
    from neutral to a limit is left, then tanh-shaped (continuous slope), never beyond the limit."""
    lo, hi = platform.dof_min, platform.dof_max
    mid = clamp_dofs(platform, platform.neutral)
    k_hi = np.maximum(knee * (hi - mid), 1e-12)
    k_lo = np.maximum(knee * (mid - lo), 1e-12)
    a, b = hi - k_hi, lo + k_lo
    x = np.asarray(dofs, dtype=np.float64)
    x = np.where(x > a, a + k_hi * np.tanh((x - a) / k_hi), x)
    x = np.where(x < b, b - k_lo * np.tanh((b - x) / k_lo), x)
    return clamp_dofs(platform, x)  # only guards against rounding


# ---- building blocks ---------------------------------------------------------------------------


def _ramp(u: np.ndarray) -> np.ndarray:
    """0 for u <= 0, 1 for u >= 1, a half cosine between (continuous slope at both ends)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def _plateau(t: np.ndarray, start: float, rise: float, hold: float, fall: float) -> np.ndarray:
    """A smooth pulse: 0 before `start`, up to 1 over `rise` s, 1 for `hold` s, down over `fall` s."""
    return _ramp((t - start) / rise) - _ramp((t - start - rise - hold) / fall)


def _sine_pulse(t: np.ndarray, start: float, duration: float, lobes: int = 2) -> np.ndarray:
    """`lobes` half sines (alternating sign) over `duration` s from `start`, tapered by a sin window."""
    u = np.clip((t - start) / duration, 0.0, 1.0)
    return np.sin(np.pi * lobes * u) * np.sin(np.pi * u) ** 0.5


def _bump(t: np.ndarray, start: float, duration: float) -> np.ndarray:
    """A road bump as the wheel sees it: a raised cosine of height 1 lasting `duration` s."""
    u = np.clip((t - start) / duration, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(2 * np.pi * u)


def _delay(x: np.ndarray, seconds: float, dt: float) -> np.ndarray:
    """x delayed by `seconds` (whole frames), zero before."""
    k = int(round(seconds / dt))
    return np.concatenate([np.zeros(k), x[: x.size - k]]) if k > 0 else x


def _causal(x: np.ndarray, h: np.ndarray, dt: float) -> np.ndarray:
    """x through the continuous-time filter with impulse response h (sampled at dt from t = 0)."""
    return np.convolve(x, h)[: x.size] * dt


def _taps(dt: float, seconds: float) -> np.ndarray:
    return np.arange(int(np.ceil(seconds / dt)) + 1) * dt


def _washout_position(accel: np.ndarray, w: float, dt: float) -> np.ndarray:
    """Displacement cue from an acceleration: third-order high-pass (triple pole at w rad/s) with the
    double integration, s / (s + w)^3; a sustained acceleration washes back to zero."""
    t = _taps(dt, 14.0 / w)
    return _causal(accel, (t - 0.5 * w * t * t) * np.exp(-w * t), dt)


def _washout_angle(rate: np.ndarray, w: float, dt: float) -> np.ndarray:
    """Angle cue from an angular rate: second-order high-pass (double pole at w) with the
    integration, s / (s + w)^2."""
    t = _taps(dt, 14.0 / w)
    return _causal(rate, (1.0 - w * t) * np.exp(-w * t), dt)


def _lowpass(x: np.ndarray, w: float, dt: float, zeta: float = 1.0) -> np.ndarray:
    """Second-order low-pass, natural frequency w rad/s, damping zeta (<= 1), unit DC gain."""
    t = _taps(dt, 14.0 / (zeta * w))
    if zeta >= 1.0:
        h = w * w * t * np.exp(-w * t)
    else:
        wd = w * np.sqrt(1.0 - zeta * zeta)
        h = w * w / wd * np.exp(-zeta * w * t) * np.sin(wd * t)
    return _causal(x, h, dt)


def _noise(rng: np.random.Generator, n: int, dt: float, f_lo: float, f_hi: float) -> np.ndarray:
    """Unit-rms noise band-limited to about f_lo..f_hi Hz: white noise through the difference of two
    Gaussian low-passes with -3 dB at f_hi and f_lo (just the first when f_lo is 0)."""
    s_hi = 0.1325 / f_hi  # s; a Gaussian of this width is -3 dB at f_hi
    s_lo = 0.1325 / f_lo if f_lo > 0 else 0.0
    half = int(np.ceil(4.0 * max(s_hi, s_lo) / dt))
    tk = np.arange(-half, half + 1) * dt

    def gauss(s: float) -> np.ndarray:
        g = np.exp(-0.5 * (tk / s) ** 2)
        return g / g.sum()

    kernel = gauss(s_hi) - (gauss(s_lo) if f_lo > 0 else 0.0)
    y = np.convolve(rng.standard_normal(n + 2 * half), kernel, mode="valid")
    return y / np.sqrt(np.sum(kernel * kernel))


def _tilt(accel: np.ndarray, gain: float) -> np.ndarray:
    """Tilt-coordination angle (rad) that lets gravity stand in for a sustained acceleration."""
    return np.arcsin(np.clip(gain * accel / G, -0.9, 0.9))


def _assemble(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray, heave: np.ndarray, surge: np.ndarray,
              sway: np.ndarray) -> np.ndarray:  # fmt: skip
    out = np.empty((roll.size, 6))
    out[:, ROLL], out[:, PITCH], out[:, YAW] = roll, pitch, yaw
    out[:, HEAVE], out[:, SURGE], out[:, SWAY] = heave, surge, sway
    return out


# ---- aggressive driving ---------------------------------------------------------------------------

_CAR = {
    "speed": 16.0,  # m/s
    "wheelbase": 2.7,  # m
    "track": 1.55,  # m
    "suspension_hz": 1.4,
    "suspension_zeta": 0.35,
}
# Cueing (classical washout), tuned for the Moog 6DOF2000E.
_AGGRESSIVE_CUE = {
    "translation_gain": 0.17,
    "translation_w": 1.05,  # rad/s
    "tilt_gain": 0.35,
    "tilt_w": 1.6,  # rad/s
    "dive": 0.010,  # rad of body pitch per m/s^2 (nose down when braking)
    "body_roll": 0.010,  # rad of body roll per m/s^2 (outward in a corner)
    "yaw_gain": 0.6,
    "yaw_w": 0.8,  # rad/s
    "road_gain": 2.0,
}


def _aggressive(rng: np.random.Generator, t: np.ndarray, dt: float) -> np.ndarray:
    n, end = t.size, t[-1]
    ax, ay = np.zeros(n), np.zeros(n)

    def launch(at: float) -> float:
        hold = rng.uniform(1.5, 3.5)
        ax[:] += rng.uniform(3.0, 5.0) * _plateau(t, at, 0.4, hold, 0.8)
        return at + 1.2 + hold

    def brake(at: float) -> float:
        hold = rng.uniform(1.0, 2.5)
        ax[:] -= rng.uniform(5.0, 8.5) * _plateau(t, at, 0.25, hold, 0.5)
        return at + 0.75 + hold

    clock = FADE_S
    while clock < end - 8.0:
        choice = rng.random()
        side = rng.choice((-1.0, 1.0))
        if choice < 0.22:
            clock = launch(clock)
        elif choice < 0.42:
            clock = brake(clock)
        elif choice < 0.62:  # lane change: one full sine of lateral acceleration
            duration = rng.uniform(2.0, 3.5)
            ay += side * rng.uniform(3.0, 5.5) * _sine_pulse(t, clock, duration, 2)
            clock += duration
        elif choice < 0.90:  # corner, usually braked into and accelerated out of
            if rng.random() < 0.6:
                clock = brake(clock) - 0.6
            hold = rng.uniform(1.5, 4.0)
            ay += side * rng.uniform(4.0, 7.0) * _plateau(t, clock, 0.8, hold, 0.8)
            clock += 1.6 + hold
            if rng.random() < 0.5:
                clock = launch(clock - 0.8)
        else:  # slalom
            lobes = int(rng.integers(3, 6))
            duration = lobes * rng.uniform(0.9, 1.3)
            ay += side * rng.uniform(3.0, 5.0) * _sine_pulse(t, clock, duration, lobes)
            clock += duration
        clock += rng.uniform(0.3, 2.5)

    road_left, road_right = _road(rng, t, dt, _CAR["speed"])
    body = _car_body(road_left, road_right, dt, _CAR)
    c = _AGGRESSIVE_CUE
    surge = c["translation_gain"] * _washout_position(ax, c["translation_w"], dt)
    sway = c["translation_gain"] * _washout_position(ay, c["translation_w"], dt)
    # NVMP +pitch lowers the front: accelerating tilts the nose up (pitch < 0), braking down.
    pitch = -_tilt(_lowpass(ax, c["tilt_w"], dt), c["tilt_gain"]) - c["dive"] * _lowpass(ax, 6.0, dt)
    # NVMP +roll lowers the right side: a left turn (ay > 0) tilts and rolls the car to the right.
    roll = _tilt(_lowpass(ay, c["tilt_w"], dt), c["tilt_gain"]) + c["body_roll"] * _lowpass(ay, 6.0, dt)
    yaw = c["yaw_gain"] * _washout_angle(ay / _CAR["speed"], c["yaw_w"], dt)
    g = c["road_gain"]
    return _assemble(roll + g * body[0], pitch + g * body[1], yaw, g * body[2], surge, sway)


def _road(rng: np.random.Generator, t: np.ndarray, dt: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Road height (m) under the left and right front wheels: roughness, speed bumps, potholes."""
    n = t.size
    common = _noise(rng, n, dt, 0.5, 6.0)
    left = 0.004 * common + 0.002 * _noise(rng, n, dt, 0.5, 6.0)
    right = 0.004 * common + 0.002 * _noise(rng, n, dt, 0.5, 6.0)
    clock = FADE_S + rng.uniform(0.0, 8.0)
    while clock < t[-1] - FADE_S:
        if rng.random() < 0.5:  # speed bump, both wheels
            height, length = rng.uniform(0.03, 0.07), rng.uniform(1.4, 2.4)  # m
            shape = height * _bump(t, clock, length / speed)
            left, right = left + shape, right + shape
        else:  # pothole under one wheel
            depth, length = rng.uniform(0.03, 0.05), rng.uniform(1.0, 1.6)  # m
            shape = -depth * _bump(t, clock, length / speed)
            if rng.random() < 0.5:
                left = left + shape
            else:
                right = right + shape
        clock += rng.uniform(6.0, 16.0)
    return left, right


def _car_body(left: np.ndarray, right: np.ndarray, dt: float, car: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch (rad) and heave (m) of the car body from the road heights under the left and right
    front wheels: the rear wheels see the road wheelbase / speed later; the body follows through the
    suspension (a second-order low-pass)."""
    lag = car["wheelbase"] / car["speed"]
    rear_left, rear_right = _delay(left, lag, dt), _delay(right, lag, dt)
    front, rear = (left + right) / 2, (rear_left + rear_right) / 2
    w, zeta = 2 * np.pi * car["suspension_hz"], car["suspension_zeta"]
    heave = _lowpass((front + rear) / 2, w, dt, zeta)
    pitch = _lowpass((rear - front) / car["wheelbase"], w, dt, zeta)  # front up: nose up, pitch < 0
    # Left side up lowers the right side relatively: roll > 0.
    roll = _lowpass(((left + rear_left) - (right + rear_right)) / 2 / car["track"], w, dt, zeta)
    return roll, pitch, heave


# ---- slow and smooth vehicle ------------------------------------------------------------------------

# Gentle motion: rms per DOF (roll, pitch, yaw rad; heave, surge, sway m) while driving.
_SMOOTH_RMS = np.array([0.03, 0.03, 0.03, 0.02, 0.025, 0.025])
# Excursions: the DOFs a manoeuvre moves and how far (m, rad, before the soft limit), signed for
# one direction of it; the other direction (descent, right-hand curve, dip) flips every sign.
#   hill: a climb, nose up (pitch < 0), the grade slowing the vehicle (surge < 0), rising (heave > 0)
#   bank: a long left-hand curve, leaning out (roll > 0), pushed out (sway > 0 cue), turning left
#   crest: going over a crest, lifted (heave > 0), nose dropping (pitch > 0), running on (surge > 0)
#   combined: a climbing left-hand curve
_EXCURSIONS = {
    "hill": {PITCH: -0.38, SURGE: -0.24, HEAVE: 0.17},
    "bank": {ROLL: 0.36, SWAY: 0.24, YAW: 0.35, HEAVE: -0.12},
    "crest": {HEAVE: 0.17, PITCH: 0.36, SURGE: 0.2},
    "combined": {ROLL: 0.33, PITCH: -0.35, SURGE: -0.2, SWAY: 0.2, HEAVE: 0.15},
}
_EXCURSION_SIZE = (0.8, 1.1)  # each DOF's amplitude is scaled by uniform(low, high)
_EXCURSION_P = 0.8  # probability that a drive contains an excursion


def _smooth(rng: np.random.Generator, t: np.ndarray, dt: float) -> np.ndarray:
    n, end = t.size, t[-1]
    activity = np.zeros(n)
    excursions = np.zeros((n, 6))
    clock = FADE_S
    driving = True
    while clock < end:
        if driving:
            length = rng.uniform(15.0, 30.0)
            activity += _plateau(t, clock, 4.0, length, 4.0)
            if rng.random() < _EXCURSION_P:
                kind = list(_EXCURSIONS)[int(rng.integers(len(_EXCURSIONS)))]
                rise, hold, fall = rng.uniform(2.5, 4.0), rng.uniform(1.5, 4.0), rng.uniform(2.5, 4.0)
                start = clock + rng.uniform(3.0, max(3.5, length - rise - hold - fall))
                shape = rng.choice((-1.0, 1.0)) * _plateau(t, start, rise, hold, fall)
                for dof, amp in _EXCURSIONS[kind].items():
                    size = rng.uniform(*_EXCURSION_SIZE)
                    excursions[:, dof] += size * amp * shape
            clock += length + 8.0
        else:
            clock += rng.uniform(10.0, 25.0)  # a hold: the vehicle waits, almost still
        driving = not driving
    gentle = np.stack([_noise(rng, n, dt, 0.03, 0.25) for _ in range(6)], axis=1) * _SMOOTH_RMS
    return excursions + (0.1 + 0.9 * np.minimum(activity, 1.0))[:, None] * gentle


# ---- Daytona race car ----------------------------------------------------------------------------

_STOCK_CAR = {
    "speed": 85.0,  # m/s, about 190 mph
    "wheelbase": 2.75,  # m
    "track": 1.6,  # m
    "suspension_hz": 2.0,  # stiff race suspension
    "suspension_zeta": 0.4,
}
_TRACK = {
    "lap_s": (46.0, 48.0),
    # Lap fractions: (start, rise, hold, fall, lateral g) of turns 1-2, 3-4 and the tri-oval dogleg.
    "turns": ((0.06, 0.04, 0.20, 0.04, 2.3), (0.52, 0.04, 0.20, 0.04, 2.4), (0.88, 0.02, 0.04, 0.02, 0.8)),
    "bump_at": 0.78,  # lap fraction of the bump every lap meets (exit of turn 4)
    "seams": 10,  # track seams per lap
    "g_spread": 0.1,  # lap-to-lap variation of a turn's lateral g (fraction, uniform)
}
_DAYTONA_CUE = {
    "sustained_sway": 0.004,  # m per m/s^2 of low-passed lateral acceleration
    "onset_sway": 0.06,
    "tilt_gain": 0.10,
    "yaw_gain": 0.5,
    "yaw_w": 0.8,
    "heave_per_g": -0.015,  # m per g of lateral (banked-turn vertical load pushes the car down)
    "lift_tilt_gain": 0.5,  # tilt coordination of the throttle lifts
    "lift_surge_gain": 0.5,
    "translation_w": 1.8,  # rad/s
}


def _daytona(rng: np.random.Generator, t: np.ndarray, dt: float) -> np.ndarray:
    n, end = t.size, t[-1]
    ay, ax = np.zeros(n), np.zeros(n)
    road = np.zeros(n)  # m, under the car (both sides)
    kick = np.zeros(n)  # m, left minus right (one-sided bumps and seams)
    clock = FADE_S - 0.06 * 47.0
    while clock < end:
        lap = rng.uniform(*_TRACK["lap_s"])
        for start, rise, hold, fall, g in _TRACK["turns"]:
            at = clock + start * lap
            spread = _TRACK["g_spread"]
            ay += g * G * rng.uniform(1 - spread, 1 + spread) * _plateau(t, at, rise * lap, hold * lap, fall * lap)
            ax -= rng.uniform(0.5, 1.5) * _plateau(t, at - 0.02 * lap, 0.01 * lap, 0.02 * lap, 0.02 * lap)
        if rng.random() < 0.35:  # a pass on the back or front straight
            at = clock + rng.choice((0.34, 0.80)) * lap + rng.uniform(0.0, 0.04) * lap
            ay += rng.choice((-1.0, 1.0)) * rng.uniform(2.0, 4.0) * _sine_pulse(t, at, rng.uniform(1.8, 2.6), 2)
        road += rng.uniform(0.025, 0.035) * _bump(t, clock + _TRACK["bump_at"] * lap, 0.12)
        for k in range(_TRACK["seams"]):
            at = clock + (k + rng.uniform(0.2, 0.8)) / _TRACK["seams"] * lap
            seam = rng.uniform(0.004, 0.008) * _bump(t, at, 0.05)
            road += seam
            kick += rng.uniform(-0.5, 0.5) * seam
        clock += lap
    # Chassis vibration: a few sinusoids at 7-12 Hz with slowly wandering amplitude.
    vib = np.zeros((n, 3))
    for j in range(3):
        for f in rng.uniform(7.0, 12.0, size=3):
            wander = 1.0 + 0.4 * _noise(rng, n, dt, 0.0, 0.3)
            vib[:, j] += wander * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    vib *= np.array([0.0006, 0.0005, 0.00025]) / np.sqrt(3 * 0.5)  # rms roll, pitch (rad), heave (m)
    c = _DAYTONA_CUE
    body = _car_body(road + kick / 2, road - kick / 2, dt, _STOCK_CAR)
    ay_lp = _lowpass(ay, 1.2, dt)
    sway = c["sustained_sway"] * ay_lp + c["onset_sway"] * _washout_position(ay, c["translation_w"], dt)
    roll = _tilt(ay_lp, c["tilt_gain"]) + body[0] + vib[:, 0]
    pitch = -_tilt(_lowpass(ax, 1.6, dt), c["lift_tilt_gain"]) + body[1] + vib[:, 1]
    yaw = c["yaw_gain"] * _washout_angle(ay / _STOCK_CAR["speed"], c["yaw_w"], dt)
    heave = c["heave_per_g"] * ay_lp / G + body[2] + vib[:, 2]
    surge = c["lift_surge_gain"] * _washout_position(ax, c["translation_w"], dt)
    return _assemble(roll, pitch, yaw, heave, surge, sway)
