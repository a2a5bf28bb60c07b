"""Telling a trainee's own GUI input from NVMP's echo of it (shared by every panel)."""

from __future__ import annotations

from collections.abc import Callable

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
