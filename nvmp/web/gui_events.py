"""Telling a trainee's own GUI input from NVMP's echo of it (shared by every panel)."""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

import viser


def user_only(
    action: Callable[[], None], syncing: Callable[[], bool] = lambda: False
) -> Callable[[viser.GuiEvent], None]:
    """A viser callback that runs `action` only for the trainee's own input.

    Programmatic value changes (a panel showing the session's state) reach callbacks with
    `event.client` None, or while the panel says it is `syncing`; those are ignored.
    """

    def callback(event: viser.GuiEvent) -> None:
        if event.client is not None and not syncing():
            action()

    return callback


def user_only_async(
    action: Callable[[], None], syncing: Callable[[], bool] = lambda: False
) -> Callable[[viser.GuiEvent], Coroutine[Any, Any, None]]:
    """`user_only` as a coroutine function: viser then awaits it on its event loop instead of
    queueing it behind other callbacks in its shared thread pool. `action` runs on that loop, so it
    must be quick and never block (no waiting on locks, files or the network)."""

    async def callback(event: viser.GuiEvent) -> None:
        if event.client is not None and not syncing():
            action()

    return callback
