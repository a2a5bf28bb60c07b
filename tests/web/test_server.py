"""The server shell without a browser: startup checks, the loop's statistics, the CLI entry."""

import json
import socket
import time
from collections import Counter

import pytest
from conftest import RawTab, free_port, running_app, start_app, wait_for

from nvmp.cli.cli import main
from nvmp.web.plot_panel import CHART_HZ, PlotPanel
from nvmp.web.server import RATE_HZ, ServeError, TickStats, check_port_free, lan_addresses


def test_busy_port_is_reported_not_silently_moved():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ServeError, match=f"cannot listen on 127.0.0.1:{port}"):
            check_port_free("127.0.0.1", port)


def test_cli_serve_on_a_busy_port_exits_2(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        code = main(["serve", "--port", str(s.getsockname()[1])])
    assert code == 2 and "cannot listen" in capsys.readouterr().err


def test_loop_runs_at_60_hz_and_writes_stats(tmp_path):
    stats = tmp_path / "stats.json"
    with running_app(demo=True, stats_file=stats) as app:
        assert app.url == f"http://127.0.0.1:{app.port}"
        time.sleep(2.5)
        data = json.loads(stats.read_text())
        assert data["ticks"] >= 100 and data["sessions"] == 0
        assert 55 < data["rate_hz"] < 65
        assert data["tick_lateness_ms"]["p99"] < 20


def test_tick_stats_window_is_bounded():
    s = TickStats()
    for i in range(5000):
        s.record(i / 60, 0.001, 0.002, 3)
    summary = s.summary()
    assert len(s.starts) == 600 and summary["ticks"] == 5000
    assert summary["rate_hz"] == pytest.approx(60.0)
    assert summary["lateness_ms_p99"] == pytest.approx(1.0) and summary["work_ms_p50"] == pytest.approx(2.0)


def test_lan_addresses_are_not_loopback():
    assert all(not a.startswith("127.") for a in lan_addresses())


def test_a_busy_udp_port_for_the_moog_base_is_an_error_and_frees_the_web_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        udp = busy.getsockname()[1]
        web = free_port()
        with pytest.raises(ServeError, match="cannot open a network port"):
            start_app(port=web, moog_port=udp)
    check_port_free("127.0.0.1", web)  # the web server was stopped again


def test_charts_are_rationed_across_tabs_each_getting_a_fair_share(monkeypatch):
    """The loop sends at most `per_tick` charts a tick for all tabs together, and the tab served
    first rotates, so with the budget saturated every tab gets the same share."""
    sent: list[tuple[int, int]] = []  # (tick, id of the uPlot handle)
    n_tabs = 16
    assert RATE_HZ / n_tabs < CHART_HZ  # the budget, not each tab's own rate, is what limits
    with running_app(demo=True) as app:
        monkeypatch.setattr(
            PlotPanel, "_send", staticmethod(lambda handle, data: sent.append((app.stats.ticks, id(handle))))
        )
        app.chart_budget.per_tick = 1  # 60 charts/s shared by 16 tabs: 3.75/s each, below the 5/s cap
        tabs = []
        try:
            for _ in range(n_tabs):
                tabs.append(RawTab(app.port))
            wait = time.monotonic() + 20
            while len(app.views) < n_tabs and time.monotonic() < wait:
                time.sleep(0.05)
            assert len(app.views) == n_tabs
            handles = {id(view.panel.plots.charts["dofs"]): view.session.id for view in app.views}
            time.sleep(1.0)  # every tab has history and has had its first chart
            start, first = app.stats.ticks, len(sent)
            time.sleep(4.0)
            ticks, window = app.stats.ticks - start, sent[first:]
            per_tick = Counter(tick for tick, _ in window)
            assert max(per_tick.values()) == 1  # never two charts in one tick
            assert len(window) >= 0.9 * ticks  # the budget is used, not wasted
            per_tab = Counter(handles[h] for _, h in window)
            assert set(per_tab) == set(handles.values())  # only the tabs' corner charts, all of them
            share = ticks / n_tabs
            assert all(0.8 * share <= n <= 1.2 * share for n in per_tab.values()), (share, per_tab)
        finally:
            for tab in tabs:
                tab.close()


def test_the_stats_file_is_never_written_through_a_planted_symlink(tmp_path):
    """The old writer used stats.json.tmp: a symlink planted there overwrote any file it named."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    stats = tmp_path / "stats.json"
    (tmp_path / "stats.json.tmp").symlink_to(victim)
    with running_app(stats_file=stats):
        wait_for(lambda: stats.exists(), what="the stats file")
        time.sleep(1.2)  # a second write replaces the first
    assert victim.read_text() == "precious"
    assert json.loads(stats.read_text())["ticks"] > 0 and not stats.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stats.json", "stats.json.tmp", "victim.txt"]


def test_the_virtual_base_s_watchdog_timeout_is_an_option(capsys):
    udp = free_port()
    with running_app(moog_port=udp, moog_watchdog=0.5) as app:
        assert app.moog_base.status()["watchdog_s"] == 0.5
    for bad in ("0", "-1", "nan", "inf"):
        with pytest.raises(SystemExit) as exit_:
            main(["serve", "--moog-port", str(udp), "--moog-watchdog", bad])
        assert exit_.value.code == 2 and "--moog-watchdog" in capsys.readouterr().err
