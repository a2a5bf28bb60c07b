"""One tab's Network folder: follow a network source, watch the counters, operate the output."""

from __future__ import annotations

import html
from collections.abc import Callable, Coroutine
from typing import Any

import viser

from nvmp.io.network import FrameInputService, MoogBaseService, MoogOutput
from nvmp.sim.session import Session
from nvmp.web.gui_events import user_only, user_only_async

NONE = "none"


class NetworkPanel:
    def __init__(
        self,
        gui: viser.GuiApi,
        session: Session,
        sources: list[MoogBaseService | FrameInputService],
        output: MoogOutput | None,
        notify: Callable[[str, str, bool], None],
    ) -> None:
        self.session, self.output, self._notify = session, output, notify
        self.sources = {f"{s.label} (udp {s.status()['address']})": s for s in sources}
        self._syncing = False
        self._text = ""
        with gui.add_folder("Network", expand_by_default=False):
            self.info = gui.add_html(self._status_html())
            if self.sources:
                self.follow = gui.add_dropdown("Follow", (NONE, *self.sources), initial_value=NONE)
                self.follow.on_update(self._user(self._select))
            if output is not None:
                self.token = gui.add_text("Operator token", "")
                # On viser's event loop (async callbacks), not behind other tabs' work in its shared
                # thread pool: each does only quick, non-blocking work (STOP: a flag, a datagram).
                gui.add_button("Arm: send this platform to the motion base").on_click(self._now(self._arm))
                gui.add_button("STOP: park the motion base", color="red").on_click(self._now(self._stop))
                gui.add_button("Reset base faults").on_click(self._now(self._reset))

    def _user(self, action: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
        return user_only(action, lambda: self._syncing)

    def _now(self, action: Callable[[], None]) -> Callable[[viser.GuiEvent], Coroutine[Any, Any, None]]:
        return user_only_async(action, lambda: self._syncing)

    def _select(self) -> None:
        label = self.follow.value
        current = self.session.network
        if current is not None:
            current.release(self.session)
        if label == NONE:
            self.session.unfollow_network()
            return
        source = self.sources[label]
        try:
            source.claim(self.session)
        except LookupError as exc:
            self._notify("Network", str(exc), True)
            self.session.unfollow_network()
            self._show_follow()
            return
        self.session.follow_network(source)

    def _show_follow(self) -> None:
        if not self.sources:
            return
        source = self.session.network if self.session.machine_state == "network" else None
        label = next((k for k, s in self.sources.items() if s is source), NONE)
        if self.follow.value != label:
            self._syncing = True
            self.follow.value = label
            self._syncing = False

    def _arm(self) -> None:
        problem = self.output.arm(self.session, str(self.token.value))
        if problem:
            self._notify("Not armed", problem, True)
        else:
            self.token.value = ""  # the secret does not stay on the screen once used
            self._notify("Armed", "this platform's motion now goes to the motion base (STOP parks it)", False)

    def _stop(self) -> None:
        self.output.stop()
        self._notify("Stop", "the motion base is parking", False)

    def _reset(self) -> None:
        problem = self.output.reset(str(self.token.value), self.session)
        if problem:
            self._notify("Not reset", problem, True)
        else:
            self.token.value = ""

    def refresh(self) -> None:
        self._show_follow()
        text = self._status_html()
        if text != self._text:
            self._text = text
            self.info.content = text

    def _status_html(self) -> str:
        if not self.sources and self.output is None:
            return _div("Network roles are off: start with --moog-port, --net-port or --moog-output.")
        rows = []
        for source in self.sources.values():
            st = source.status()
            udp = st["udp"]
            last_error = udp.get("last_error")
            if source.kind == "moog base":
                holder = "nobody (own model)" if st["holder"] is None else f"trainee #{st['holder']}"
                detail = f"{st['state']}, faults {', '.join(st['faults']) or 'none'}; platform: {holder}"
                c = st["counters"]
                refused = {k: v for k, v in c.items() if v and k not in ("packets", "valid")}
                bad = ", ".join(f"{k} {v}" for k, v in refused.items()) or "none"
                last_error = st["last_error"] or last_error
            else:
                detail = "stream fresh" if st["fresh"] else "no fresh frames (followers hold)"
                bad = ", ".join(f"{k} {v}" for k, v in udp.get("bad_by_kind", {}).items()) or "none"
            rows.append(
                f"<b>{source.label}</b> udp {st['address']}: {html.escape(detail)}<br>"
                f"packets {udp.get('received', 0)} ({udp.get('packets_per_s', 0)}/s), refused: {html.escape(bad)}, "
                f"oversize {udp.get('oversize', 0)}, dropped by the kernel (buffer full) {udp.get('kernel_drops', 0)}"
                + (f"<br><i>last error: {html.escape(str(last_error))}</i>" if last_error else "")
            )
        if self.output is not None:
            st = self.output.status()
            armed = "" if st["session"] is None else f" for trainee #{st['session']}"
            faults = ", ".join(st["base_faults"]) or "none"
            counts = ", ".join(f"{k} {v}" for k, v in st["counters"].items() if v and k not in ("frames", "sent"))
            rows.append(
                f"<b>Motion base output</b> to udp {st['peer']}: {st['phase']}{armed}; base "
                f"{st['base_state'] or 'silent'}, faults {html.escape(faults)}; sent {st['counters']['sent']}"
                f", replies {st['udp'].get('received', 0)} (dropped by the kernel {st['udp'].get('kernel_drops', 0)})"
                + (f"; {html.escape(counts)}" if counts else "")
            )
        return _div("<br>".join(rows))


def _div(text: str) -> str:
    return f'<div style="font-size:0.85em">{text}</div>'
