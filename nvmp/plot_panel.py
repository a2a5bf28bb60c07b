"""One tab's live charts: a floating "corner screen" with one chart, or a large view with all.

The 60 Hz loop keeps every frame's telemetry in the session's `History`; this panel turns the
chosen window of it into uPlot charts at CHART_HZ (corner) or LARGE_HZ (large view, every chart),
decimated to at most MAX_POINTS samples that keep every peak (`telemetry.decimate`). A uPlot
update re-sends its whole window as float64, so decimation is what keeps 30 tabs of charts
affordable (measured in bench/bench_serve.py). Pause freezes the charts on a snapshot of
the window; the exports (CSV of the window at the full 60 Hz, PNG of the chart) use what is shown.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from nvmp.charts import LIMIT_COLOR, ChartSpec, chart_arrays, chart_specs, render_png, window_csv
from nvmp.gui_events import user_only
from nvmp.jobs import BusyError, JobPool
from nvmp.session import Session
from nvmp.telemetry import WIDTH, decimate
from nvmp.viser_adapter import send_uplot_data

CHART_HZ = 10.0
LARGE_HZ = 5.0
# Charts sent per 60 Hz tick for ALL tabs together: a chart update costs ~0.25 ms in the tick and
# its share of viser's event loop (serialising ~12 KB), so the total is capped to keep the 3D
# frames at 60 Hz. 5 per tick (300/s) gives 30 corner charts their full 10 updates/s; beyond 30
# tabs each tab's rate shrinks. Measured at 30 tabs (bench/bench_serve.py): the frames stay at
# 60/s, and the server takes ~4 % of a core more than with 3 per tick (6 updates/s per tab).
CHARTS_PER_TICK = 5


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
# The corner screen sits at the bottom, right of the Status window, clear of the cabin; the large
# view takes the 3D view's and the Status window's place, left of the control panel on a
# 1280-pixel screen (negative y: measured from the bottom edge).
CORNER = {"x": 354, "y": -12, "width": 420}
LARGE = {"x": 12, "y": 12, "width": 910}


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
        self._told_busy = False  # one "still working" notice per busy spell, not one per click
        self.budget = budget or ChartBudget(per_tick=1_000_000)  # a panel alone is not rationed
        gui = client.gui
        self.specs = chart_specs(session.platform)
        self._titles = {spec.title: key for key, spec in self.specs.items()}
        # Tabs update their charts in different ticks (a phase per tab), not all 30 in one.
        self._phase = (session.id % 6) / 60.0
        self._due: float | None = None  # when the charts are sent next
        self._drawn_frozen = False
        self._columns = {key: sorted({ser.column for ser in spec.series}) for key, spec in self.specs.items()}
        self._frozen: tuple[np.ndarray, np.ndarray] | None = None  # the window while paused
        # The charts float in a window of their own; their controls sit in the control panel.
        self.panel = gui.add_panel()
        empty = (np.zeros(1),)
        with self.panel.add_tab("Charts"):
            self.charts: dict[str, viser.GuiUplotHandle] = {}
            for key, spec in self.specs.items():
                series = uplot_series(spec)
                self.charts[key] = gui.add_uplot(
                    data=empty * len(series),
                    series=series,
                    title=spec.title,
                    scales={"x": {"time": False, "auto": True}},
                    axes=({"label": "simulation time (s)"}, {"label": spec.unit}),
                    legend={"show": False},
                    aspect=2.2,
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
        for key, handle in self.charts.items():
            handle.visible = key in visible
            handle.aspect = 3.0 if self.large.value else 2.2
            handle.legend = {"show": bool(self.large.value)}  # the corner screen has no room for one
        self.panel.float(**(LARGE if self.large.value else CORNER))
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
            self._send(self.charts[key], chart_arrays(self.specs[key], t, full))

    @staticmethod
    def _send(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
        send_uplot_data(handle, data)

    def close(self) -> None:
        self._frozen = None  # a paused snapshot of up to 60 s of telemetry

    # ---- exports -----------------------------------------------------------------------------
    def _file_stem(self) -> str:
        t, _ = self.current_window()
        span = f"{t[0]:.1f}-{t[-1]:.1f}s" if len(t) else "empty"
        return f"nvmp-tab{self.session.id}-{span}"  # digits, dots and dashes only: a safe file name

    def _export(self, kind: str) -> None:
        """Export the window as CSV or the chart as PNG: built in a worker process (nvmp/jobs.py),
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
