"""What one tab costs on the wire: messages and bytes a second, counted by a raw websocket client
against the real server (docs/performance.md#per-tab-cost).

Counts, not timings: a loaded machine can only send fewer frames, charts and panel refreshes in
a second (nothing here catches up in bursts), so the upper bounds hold however busy the cores
are; the lower bounds only check that the tab was really moving and charting.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import msgspec
import numpy as np
import pytest
from conftest import RawTab, free_port, wait_for

from nvmp import default_platform
from nvmp.core.dofs import HEAVE
from nvmp.sim.session import Phase
from nvmp.sim.telemetry import WIDTH
from nvmp.web.plot_panel import CHART_HZ, FLOAT32_TIME_S, MAX_POINTS, uplot_arrays
from nvmp.web.server import App

KIB = 1024
BYTES_PER_S_TARGET = 80 * KIB  # per tab with its corner chart open (the target)
FRAME_HZ = 60.0


def kind_of(message: dict) -> str:
    ty = str(message.get("type", ""))
    if ty == "GuiUpdateMessage":
        return "chart" if "data" in message.get("updates", {}) else "gui"
    if ty.startswith("Gui"):
        return "gui"
    if ty in ("SceneNodeUpdateMessage", "BackgroundImageMessage"):
        return "scene"
    return "other"


class CountingTab(RawTab):
    """A raw tab that counts websocket messages, viser messages by kind, bytes, and keeps the
    updates of the flying frame and the charts' binary arrays (dtype, bytes)."""

    def __init__(self, port: int) -> None:
        self.lock = threading.Lock()
        self.ws_messages = 0
        self.nbytes = 0
        self.kinds: Counter[str] = Counter()
        self.poses = 0  # /legs pose updates: one per moving frame
        self.frame_updates: list[tuple[str, ...]] = []  # the keys of each /platform update
        self.chart_arrays: list[list[tuple[str, int]]] = []  # per chart update: (dtype, bytes) per array
        super().__init__(port, decode=True)

    def _read(self, data: bytes) -> None:
        super()._read(data)
        ulen = int.from_bytes(data[0:8], "little")
        clen = int.from_bytes(data[8:16], "little")
        window = msgspec.msgpack.decode(self._zstd.decompress(data[16 : 16 + clen], max_output_size=ulen))
        lengths = window.get("binaryBufferLengths", [])
        with self.lock:
            self.ws_messages += 1
            self.nbytes += len(data)
            for m in window.get("messages", []):
                kind = kind_of(m)
                self.kinds[kind] += 1
                updates = m.get("updates") if isinstance(m.get("updates"), dict) else {}
                node = m.get("name") if m.get("type") == "SceneNodeUpdateMessage" else None
                if node == "/legs" and "batched_positions" in updates:
                    self.poses += 1
                if node == "/platform":
                    self.frame_updates.append(tuple(sorted(updates)))
                if kind == "chart":
                    self.chart_arrays.append([(a["dtype"], lengths[a["__binary_index"]]) for a in updates["data"]])

    def snapshot(self) -> dict:
        with self.lock:
            return {
                "ws": self.ws_messages,
                "bytes": self.nbytes,
                "poses": self.poses,
                "charts": len(self.chart_arrays),
                **{k: self.kinds[k] for k in ("scene", "gui", "chart", "other")},
            }


@pytest.fixture(scope="module")
def demo():
    app = App(default_platform(), "127.0.0.1", free_port(), demo=True, verbose=False, joystick=None)
    yield app
    app.stop()


def test_one_moving_tab_with_its_corner_chart_stays_within_the_per_tab_budget(demo):
    tab = CountingTab(demo.port)
    try:
        wait_for(lambda: demo.views, what="the tab's session")
        wait_for(lambda: tab.snapshot()["charts"] >= 3, 20, "the corner chart to be fed")
        time.sleep(1.0)  # past the first panel refreshes and the GUI's build
        before, t0 = tab.snapshot(), time.perf_counter()
        time.sleep(5.0)
        after, t1 = tab.snapshot(), time.perf_counter()
    finally:
        tab.close()
    seconds = t1 - t0
    n = {k: after[k] - before[k] for k in after}
    rate = {k: v / seconds for k, v in n.items()}
    assert n["poses"] > 60 and n["charts"] >= 2, n  # it moved and charted (loose: a busy machine)
    # Bytes: within the target with room to spare (measured ~66 KiB/s at 60 frames/s).
    assert rate["bytes"] <= 0.95 * BYTES_PER_S_TARGET, rate
    # Websocket messages: one per frame with its poses (viser_adapter.DirectPoses), and one for
    # the GUI messages of a tick that has any (the Status window, the DOF inputs, the chart: at
    # most CHART_HZ + 3 ticks a second).
    assert rate["ws"] <= FRAME_HZ + CHART_HZ + 3 + 2, rate
    # The scene: two messages per moving frame (the flying frame and the legs; viser 1.1.1 has
    # no fewer, see nvmp/web/scene.py), plus a colour change or background flip now and then.
    assert n["scene"] <= 2 * n["poses"] + 2 * seconds, n
    # The GUI at the rate a person reads it: the Status window once a second (one message), the
    # six DOF inputs (thumb and box) following the demo once a second; the chart at CHART_HZ.
    # 13 a refresh, and a 5 s window holds 5 or 6 refreshes: at most 15.6 a second, plus the odd
    # ride or machine-state value (a CI run measured 16.2, so 16 was too tight).
    assert rate["gui"] <= 18, rate
    assert rate["chart"] <= CHART_HZ + 0.5, rate
    assert n["other"] <= 2, n
    # Each chart update: float32 arrays of at most MAX_POINTS samples (the DOF chart has 13).
    for arrays in tab.chart_arrays:
        assert all(dtype == "<f4" and size <= 4 * MAX_POINTS for dtype, size in arrays), arrays


def test_a_pure_heave_moves_the_flying_frame_without_resending_its_orientation():
    app = App(default_platform(), "127.0.0.1", free_port(), verbose=False, joystick=None, charts="off")
    tab = CountingTab(app.port)
    try:
        view = wait_for(lambda: app.views and app.views[0], what="the tab's session")
        s = view.session
        wait_for(lambda: s.phase is Phase.NORMAL and s.last is not None and not s.last.moved, 20, "rest at neutral")
        with tab.lock:
            tab.frame_updates.clear()
        tab.set("heave (m)", 0.3)
        wait_for(lambda: s.target[HEAVE] == pytest.approx(0.3), 10, "the heave input")
        wait_for(lambda: s.last is not None and not s.last.moved and s.pose[HEAVE] == pytest.approx(0.3), 20, "rest")
        time.sleep(0.3)
    finally:
        tab.close()
        app.stop()
    with tab.lock:
        updates = list(tab.frame_updates)
    assert len(updates) > 10, updates  # the frame moved, frame after frame
    assert set(updates) == {("batched_positions",)}, Counter(updates)


def test_uplot_arrays_are_float32_and_keep_a_frame_s_resolution_in_time():
    from nvmp.web.charts import chart_arrays, chart_specs

    spec = chart_specs(default_platform())["dofs"]
    rows = np.random.default_rng(1).normal(size=(120, WIDTH)).astype(np.float32)
    for start in (0.0, 3600.0, FLOAT32_TIME_S - 10.0):
        t = start + np.arange(120) / FRAME_HZ
        arrays = uplot_arrays(spec, t, rows)
        reference = chart_arrays(spec, t, rows)
        assert all(a.dtype == np.float32 for a in arrays) and len(arrays) == len(reference) == 13
        assert np.all(np.diff(arrays[0]) > 0)  # every frame keeps its own time
        for a, b in zip(arrays[1:], reference[1:], strict=True):
            np.testing.assert_array_equal(a, b.astype(np.float32))
    t = FLOAT32_TIME_S + np.arange(120) / FRAME_HZ  # past 36 h: the time axis goes as float64
    arrays = uplot_arrays(spec, t, rows)
    assert arrays[0].dtype == np.float64 and np.all(np.diff(arrays[0]) > 0)
