"""The live charts: which telemetry columns each one plots, its limit lines, and a PNG of it.

Pure: specs and arrays (and PNG bytes). The viser panel (nvmp/web/plot_panel.py) turns a spec and a
decimated telemetry window into a uPlot chart; `render_png` draws the same chart with matplotlib
for the export button, so an exported picture never depends on the browser.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from nvmp.core.dofs import DOF_NAMES
from nvmp.core.limits import envelope_leg_rates
from nvmp.core.platform import Platform
from nvmp.sim.telemetry import GROUPS, column_names

DOF_COLORS = ("#d62728", "#2ca02c", "#1f77b4", "#9467bd", "#ff7f0e", "#17becf")
XYZ_COLORS = ("#d62728", "#2ca02c", "#1f77b4")
LIMIT_COLOR = "#555555"


@dataclass(frozen=True)
class Series:
    column: int  # telemetry column
    label: str
    color: str
    dashed: bool = False
    scale: float = 1.0  # drawn value = column value * scale (e.g. N -> kN)


@dataclass(frozen=True)
class ChartSpec:
    key: str
    title: str
    unit: str  # the y axis
    series: tuple[Series, ...]
    limits: tuple[tuple[str, float], ...] = ()  # constant lines: label, value (in drawn units)


def _columns(group: str) -> range:
    sl = GROUPS[group][0]
    return range(sl.start, sl.stop)


def chart_specs(platform: Platform) -> dict[str, ChartSpec]:
    """Every chart of a platform, in menu order."""
    letters, colors = platform.letters, platform.colors
    legs = lambda group, scale=1.0: tuple(  # noqa: E731 - six leg series of a group
        Series(c, letters[i], colors[i], scale=scale) for i, c in enumerate(_columns(group))
    )
    xyz = lambda group, prefix, dashed=False: tuple(  # noqa: E731
        Series(c, f"{prefix} {'xyz'[i]}", XYZ_COLORS[i], dashed) for i, c in enumerate(_columns(group))
    )
    v_leg, a_leg = envelope_leg_rates(platform)
    dyn = platform.dynamics
    specs = [
        ChartSpec(
            "dofs",
            "DOFs: commanded (dashed) and after scaling",
            "rad | m",
            tuple(Series(c, f"{DOF_NAMES[i]} in", DOF_COLORS[i], True) for i, c in enumerate(_columns("commanded")))
            + tuple(Series(c, DOF_NAMES[i], DOF_COLORS[i]) for i, c in enumerate(_columns("dofs"))),
        ),
        ChartSpec(
            "leg_lengths",
            "Leg lengths",
            "m",
            legs("leg_length"),
            (("min", platform.leg_min), ("max", platform.leg_max)),
        ),
        ChartSpec(
            "leg_velocities",
            "Leg velocities (limits: the DOF envelope's, at neutral)",
            "m/s",
            legs("leg_velocity"),
            (("-limit", -v_leg), ("+limit", v_leg)),
        ),
        ChartSpec(
            "leg_accelerations",
            "Leg accelerations (limits: the DOF envelope's, at neutral)",
            "m/s²",
            legs("leg_acceleration"),
            (("-limit", -a_leg), ("+limit", a_leg)),
        ),
        ChartSpec(
            "platform_velocity",
            "Platform velocity: linear m/s, angular (dashed) rad/s",
            "m/s | rad/s",
            xyz("linear_velocity", "v") + xyz("angular_velocity", "ω", True),
        ),
        ChartSpec(
            "platform_acceleration",
            "Platform acceleration: linear m/s², angular (dashed) rad/s²",
            "m/s² | rad/s²",
            xyz("linear_acceleration", "a") + xyz("angular_acceleration", "α", True),
        ),
        ChartSpec(
            "leg_forces",
            "Leg forces (+ pushes the platform up)",
            "kN",
            legs("leg_force", 1e-3),
            (("min", dyn.force_min * 1e-3), ("max", dyn.force_max * 1e-3)),
        ),
        ChartSpec(
            "rider_head",
            "Specific force at the rider's head (rider axes)",
            "g",
            xyz("head_specific_force", "f"),
        ),
    ]
    return {spec.key: spec for spec in specs}


def chart_arrays(spec: ChartSpec, t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """(x, series..., limit lines...) as float64 arrays of one length, for uPlot."""
    x = np.asarray(t, dtype=np.float64)
    data = [x]
    data += [rows[:, s.column].astype(np.float64) * s.scale for s in spec.series]
    data += [np.full(len(x), value) for _, value in spec.limits]
    return tuple(data)


def render_png(spec: ChartSpec, t: np.ndarray, rows: np.ndarray, width_px: int = 1200, height_px: int = 600) -> bytes:
    """The chart as a PNG (matplotlib, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    ax = fig.add_subplot()
    for s in spec.series:
        ax.plot(t, rows[:, s.column] * s.scale, color=s.color, linestyle="--" if s.dashed else "-", label=s.label)
    for label, value in spec.limits:
        ax.axhline(value, color=LIMIT_COLOR, linestyle=":", linewidth=1)
        ax.annotate(label, (1.0, value), xycoords=("axes fraction", "data"), fontsize=8, ha="right", va="bottom")
    ax.set_title(spec.title)
    ax.set_xlabel("simulation time (s)")
    ax.set_ylabel(spec.unit)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7, ncol=6)
    fig.tight_layout()
    out = io.BytesIO()
    fig.savefig(out, format="png")
    return out.getvalue()


def window_csv(platform: Platform, t: np.ndarray, rows: np.ndarray) -> bytes:
    """The charts' window as CSV: time and every telemetry column, at full rate, %.9g.

    Written with the csv module: column names hold commas ("velocity (m/s, rad/s)"), which a
    hand-joined header left unquoted (67 header fields for 52 per row)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["time (s)", *column_names(platform)])
    body = np.column_stack([np.asarray(t, dtype=np.float64), np.asarray(rows, dtype=np.float64)])
    writer.writerows([f"{v:.9g}" for v in row] for row in body.tolist())
    return out.getvalue().encode()
