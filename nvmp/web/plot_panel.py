"""One tab's live charts: a floating "corner screen" with one chart, or a large view with all.

The 60 Hz loop keeps every frame's telemetry in the session's `History`; this panel turns the
chosen window of it into uPlot charts at CHART_HZ (corner) or LARGE_HZ (large view, every chart),
decimated to at most MAX_POINTS samples that keep every peak (`telemetry.decimate`). A uPlot
update re-sends its whole window, every series, as raw arrays (viser does not compress them), so
the bytes a tab receives are points x series x rate: the arrays go as float32 (the telemetry is
float32 already; time too while float32 resolves a frame, see `uplot_arrays`), and the corner
chart is redrawn 5 times a second, which keeps a tab with its chart open within 80 KiB/s
(docs/performance.md#per-tab-cost). Pause freezes the charts on a snapshot of the window; the
exports (CSV of the window at the full 60 Hz, PNG of the chart) use what is shown.
"""

from __future__ import annotations

import html
from collections.abc import Callable

import numpy as np
import viser

from nvmp.io.jobs import BusyError, JobPool
from nvmp.sim.session import Session
from nvmp.sim.telemetry import WIDTH, decimate
from nvmp.web.charts import LIMIT_COLOR, ChartSpec, chart_arrays, chart_specs, render_png, window_csv
from nvmp.web.gui_events import user_only
from nvmp.web.viser_adapter import send_uplot_data

# The corner chart's redraws a second. The DOF chart is 13 arrays of 120 points: 6.2 KB of float32
# a redraw, 31 KiB/s at 5 Hz (at 10 Hz in float64 it was 121 KiB/s, three quarters of a tab's bytes).
CHART_HZ = 5.0
LARGE_HZ = 5.0
# Charts sent per 60 Hz tick for ALL tabs together: a chart update costs ~0.25 ms in the tick and
# its share of viser's event loop, so the total is capped to keep the 3D frames at 60 Hz. 5 per
# tick (300/s) gives 60 corner charts their full 5 updates/s; beyond that each tab's rate shrinks.
# A large view's 8 charts go together in a tick of their own (one tab's whole set a tick), so with
# the large view in every one of 30 tabs each gets about 2 refreshes a second.
CHARTS_PER_TICK = 5
# float32 holds the simulation time to better than a frame (1/60 s) below 2**17 s (36 h of one tab);
# beyond that the time axis goes as float64.
FLOAT32_TIME_S = 2.0**17


class ChartBudget:
    """How many charts may still be sent in this tick (the loop resets it every tick): at most
    `per_tick`, or one tab's visible charts if they are more."""

    def __init__(self, per_tick: int = CHARTS_PER_TICK) -> None:
        self.per_tick = per_tick
        self.left = per_tick

    def new_tick(self) -> None:
        self.left = self.per_tick


MAX_POINTS = 120
DEFAULT_WINDOW_S = 20.0
DEFAULT_CHART = "dofs"
# The corner screen sits at the bottom, right of the Status window and left of the control panel,
# low and wide: at 1280x720 the platform (base included) stays above it (the platform's size
# follows the window's height: at any size its base ends ~30 % above the bottom edge; the corner
# screen takes ~27 %, 195 px at 720). The large view takes the 3D view's and the Status window's
# place, left of the control panel on a 1280-pixel screen (negative y: from the bottom edge).
CORNER = {"x": 350, "y": -6, "width": 580}
LARGE = {"x": 12, "y": 12, "width": 910}
CORNER_HEIGHT = 108  # px of the corner chart's canvas (axes included); the large view uses an aspect
LARGE_ASPECT = 3.0


def legend_html(spec: ChartSpec) -> str:
    """The corner chart's title and legend in one or two lines: one swatch per colour with the
    names drawn in it ("roll" for both roll lines: the title says which is dashed), limits last;"""
    names: dict[str, list[str]] = {}
    for s in spec.series:
        names.setdefault(s.color, [])
        if s.label not in names[s.color]:
            names[s.color].append(s.label)
    items = []
    for color, labels in names.items():
        kept = [x for x in labels if not any(x == f"{other} in" for other in labels)]
        items.append(_legend_item(f"height:0.25em;background:{color}", " / ".join(kept)))
    if spec.limits:
        items.append(_legend_item(f"border-top:2px dotted {LIMIT_COLOR}", ", ".join(x for x, _ in spec.limits)))
    items.append('<span style="white-space:nowrap;opacity:0.7">x: time (s)</span>')
    title = f'<b style="margin-right:0.8em">{html.escape(spec.title)}</b>'
    return f'<div style="font-size:0.75em;line-height:1.35;padding:0 0.5em">{title}{"".join(items)}</div>'


def corner_axes(spec: ChartSpec) -> tuple[dict, ...]:
    """Compact axes for the low corner chart: no x label (the legend line says "x: time (s)": the
    simulation time in s), narrow y axis."""
    return ({"size": 28}, {"label": spec.unit, "size": 44, "labelSize": 14})


def large_axes(spec: ChartSpec) -> tuple[dict, ...]:
    return ({"label": "simulation time (s)"}, {"label": spec.unit})


def _legend_item(mark_style: str, text: str) -> str:
    mark = f'<span style="display:inline-block;width:0.9em;vertical-align:middle;{mark_style}"></span>'
    return f'<span style="white-space:nowrap;margin-right:0.7em">{mark} {html.escape(text)}</span>'


def uplot_series(spec: ChartSpec) -> tuple[dict, ...]:
    series: list[dict] = [{"label": "t (s)"}]
    for s in spec.series:
        entry = {"label": s.label, "stroke": s.color, "width": 1.5}
        if s.dashed:
            entry["dash"] = [6, 4]
        series.append(entry)
    for label, _ in spec.limits:
        series.append({"label": label, "stroke": LIMIT_COLOR, "width": 1, "dash": [2, 4]})
    return tuple(series)


def uplot_arrays(spec: ChartSpec, t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """`charts.chart_arrays` in float32: half the bytes, drawn the same. The telemetry columns are
    float32 already; the time axis goes as float32 while that still tells frames apart (below
    FLOAT32_TIME_S), as float64 after."""
    arrays = chart_arrays(spec, t, rows)
    x = arrays[0] if len(t) and abs(float(t[-1])) >= FLOAT32_TIME_S else arrays[0].astype(np.float32)
    return (x, *(a.astype(np.float32) for a in arrays[1:]))


class PlotPanel:
    def __init__(
        self,
        client: viser.ClientHandle,
        session: Session,
        notify: Callable[[str, str, bool], None],
        budget: ChartBudget | None = None,
        jobs: JobPool | None = None,
    ) -> None:
        self.client, self.session, self._notify = client, session, notify
        self.jobs = jobs or JobPool(inline=True)
        self.closed = False
        self._told_busy = False  # one "still working" notice per busy spell, not one per click
        self.budget = budget or ChartBudget(per_tick=1_000_000)  # a panel alone is not rationed
        gui = client.gui
        self.specs = chart_specs(session.platform)
        self._titles = {spec.title: key for key, spec in self.specs.items()}
        # Tabs update their charts in different ticks (a phase per tab), not all 30 in one.
        ticks = max(1, round(60.0 / CHART_HZ))
        self._phase = (session.id % ticks) / 60.0
        self._due: float | None = None  # when the charts are sent next
        self._drawn_frozen = False
        self._columns = {key: sorted({ser.column for ser in spec.series}) for key, spec in self.specs.items()}
        self._frozen: tuple[np.ndarray, np.ndarray] | None = None  # the window while paused
        # The charts float in a window of their own; their controls sit in the control panel.
        self.panel = gui.add_panel()
        empty = (np.zeros(1),)
        with self.panel.add_tab("Charts"):
            # The corner chart's title and legend (the large view shows uPlot's under every chart).
            self.legend = gui.add_html(legend_html(self.specs[DEFAULT_CHART]))
            self.charts: dict[str, viser.GuiUplotHandle] = {}
            for key, spec in self.specs.items():
                series = uplot_series(spec)
                self.charts[key] = gui.add_uplot(
                    data=empty * len(series),
                    series=series,
                    title=None,
                    scales={"x": {"time": False, "auto": True}},
                    axes=corner_axes(spec),
                    legend={"show": False},
                    height=CORNER_HEIGHT,
                    visible=key == DEFAULT_CHART,
                )
        with gui.add_folder("Charts"):
            self.show = gui.add_checkbox("Show charts", True)
            self.chart = gui.add_dropdown("Chart", tuple(self._titles), initial_value=self.specs[DEFAULT_CHART].title)
            self.window = gui.add_slider("Window (s)", 5.0, 60.0, 1.0, DEFAULT_WINDOW_S)
            self.pause = gui.add_checkbox("Pause", False)
            self.large = gui.add_checkbox("Large view (all charts)", False)
            self.export = gui.add_button_group("Export", ("CSV", "PNG"))
        # Only the trainee's own input: set_shown and the server's --charts view set these values
        # themselves and lay the charts out once (a callback would lay them out again).
        self.show.on_update(user_only(lambda: self.set_shown(self.show.value)))
        self.chart.on_update(user_only(self._layout))
        self.large.on_update(user_only(self._layout))
        self.pause.on_update(lambda e: self._toggle_pause())
        self.window.on_update(lambda e: self._redraw())
        self.export.on_click(lambda e: self._export(self.export.value))
        self.panel.float(**CORNER)

    # ---- layout -----------------------------------------------------------------------------
    @property
    def selected(self) -> str:
        return self._titles.get(self.chart.value, DEFAULT_CHART)

    def visible_keys(self) -> list[str]:
        if not self.show.value:
            return []
        return list(self.specs) if self.large.value else [self.selected]

    def _layout(self) -> None:
        visible = set(self.visible_keys())
        large = bool(self.large.value)
        for key, handle in self.charts.items():
            handle.visible = key in visible
            handle.aspect = LARGE_ASPECT
            handle.height = None if large else CORNER_HEIGHT
            handle.title = self.specs[key].title if large else None
            handle.axes = large_axes(self.specs[key]) if large else corner_axes(self.specs[key])
            handle.legend = {"show": large}  # the corner has its own one-line legend
        self.legend.content = legend_html(self.specs[self.selected])
        self.legend.visible = not large
        self.panel.float(**(LARGE if large else CORNER))
        self._redraw()

    def set_shown(self, shown: bool) -> None:
        """Show charts on/off: hidden charts cost nothing."""
        self.show.value = bool(shown)
        if self.show.value:
            self.panel.expand()
        else:
            self.panel.minimize()
        self._layout()

    def _toggle_pause(self) -> None:
        self._frozen = self._snapshot() if self.pause.value else None
        self._redraw()

    def _snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """The window, read under the session's lock (this runs on a viser thread, the loop appends)."""
        with self.session.lock:
            return self.session.history.window(float(self.window.value))

    # ---- data ------------------------------------------------------------------------------------
    def current_window(self) -> tuple[np.ndarray, np.ndarray]:
        """What the charts show: the paused snapshot, or the live window (viser threads: locked)."""
        frozen = self._frozen
        return frozen if frozen is not None else self._snapshot()

    def _redraw(self) -> None:
        self._due, self._drawn_frozen = 0.0, False  # at the next refresh

    def refresh(self, now: float) -> None:
        """Called by the 60 Hz loop; sends the visible charts at their rate."""
        keys = self.visible_keys()
        if not keys:
            return
        period = 1.0 / (LARGE_HZ if self.large.value else CHART_HZ)
        if self._due is None:
            self._due = now + self._phase
        if now < self._due or (self._frozen is not None and self._drawn_frozen):
            return
        budget = self.budget
        if budget.left < budget.per_tick and len(keys) > budget.left:
            # Due, but this tick's charts are spent: next tick (the loop rotates who is first).
            # A tab's whole set always fits in an unspent tick, or a large view (8 charts) could
            # never be sent under a budget of 5.
            return
        self.budget.left -= len(keys)
        self._due = self._due + period if self._due + period > now else now + period
        self._drawn_frozen = self._frozen is not None
        columns = np.array(sorted({c for key in keys for c in self._columns[key]}))
        frozen = self._frozen  # read once: Pause runs on another thread
        if frozen is not None:
            t, rows = frozen[0], frozen[1][:, columns]
        else:  # the loop's own thread, between its appends: no lock needed
            t, rows = self.session.history.window(float(self.window.value), columns)
        if len(t) < 2:
            return
        t, small = decimate(t, rows, MAX_POINTS)
        full = np.zeros((len(t), WIDTH))
        full[:, columns] = small
        for key in keys:
            self._send(self.charts[key], uplot_arrays(self.specs[key], t, full))

    @staticmethod
    def _send(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
        send_uplot_data(handle, data)

    def close(self) -> None:
        self.closed = True
        self._frozen = None  # a paused snapshot of up to 60 s of telemetry

    # ---- exports -----------------------------------------------------------------------------
    def _file_stem(self) -> str:
        t, _ = self.current_window()
        span = f"{t[0]:.1f}-{t[-1]:.1f}s" if len(t) else "empty"
        return f"nvmp-tab{self.session.id}-{span}"  # digits, dots and dashes only: a safe file name

    def _export(self, kind: str) -> None:
        """Export the window as CSV or the chart as PNG: built in a worker process (nvmp/io/jobs.py),
        sent to this tab when done; one export at a time per tab."""
        t, rows = self.current_window()
        if len(t) < 2:
            self._notify("Nothing to export", "the charts have no data yet", True)
            return
        if kind == "CSV":
            name, job = f"{self._file_stem()}.csv", (window_csv, self.session.platform, t, rows)
        else:
            spec = self.specs[self.selected]
            name, job = f"{self._file_stem()}-{spec.key}.png", (render_png, spec, t, rows)

        def done(data: bytes | None, error: Exception | None) -> None:
            self._told_busy = False
            if self.closed:
                return
            if error is not None:  # an export must never take the panel down
                self._notify("Export failed", f"{type(error).__name__}: {error}", True)
            else:
                self.client.send_file_download(name, data, save_immediately=True)

        try:
            self.jobs.submit(self.session.id, *job, done=done)
        except BusyError as exc:
            if not self._told_busy:
                self._told_busy = True
                self._notify("Export", str(exc), True)
