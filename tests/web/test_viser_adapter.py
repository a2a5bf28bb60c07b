"""The inbound limits of nvmp/web/viser_adapter.py, as pure logic (time passed in)."""

from __future__ import annotations

import pytest
from viser import _messages

from nvmp.web.viser_adapter import DELIVER_BURST, DELIVER_RATE, InboundQueue, TokenBucket


def update(uuid: str, value: object) -> _messages.GuiUpdateMessage:
    return _messages.GuiUpdateMessage(uuid, {"value": value})


def exhausted_queue(out: list) -> InboundQueue:
    queue = InboundQueue(out.append, now=0.0)
    for _ in range(int(DELIVER_BURST)):  # spend the burst at t=0
        queue.put(update("camera-like", float(len(out))), 0.0)
    out.clear()
    return queue


def values(out: list) -> list:
    return [(m.uuid, m.updates["value"]) for m in out]


def test_token_bucket_allows_its_rate_and_its_burst():
    bucket = TokenBucket(rate=10.0, burst=3.0, now=0.0)
    passed = 0
    t = 0.0
    while t < 1.0:
        if bucket.wait(t) == 0.0:
            bucket.take(t)
            passed += 1
        t += 0.001
    assert 12 <= passed <= 14  # the burst of 3 plus 10 a second
    empty = TokenBucket(rate=10.0, burst=3.0, now=0.0)
    for _ in range(3):
        empty.take(0.0)
    assert empty.wait(0.0) == pytest.approx(0.1)  # the next one waits a tenth of a second
    empty.take(0.0, 2**20)  # a 1 MiB message charged to a byte bucket: in debt for a while
    assert empty.wait(0.0, 0.0) == pytest.approx(2**20 / 10.0)


def test_at_a_persons_pace_every_message_goes_straight_through():
    out: list = []
    queue = InboundQueue(out.append, now=0.0)
    for i in range(300):  # 60 a second for 5 s
        queue.put(update("roll", i / 1000), i / 60)
    assert len(out) == 300 and not queue.pending and queue.merged == 0


def test_a_flood_of_one_slider_is_one_update_and_the_latest_wins():
    out: list = []
    queue = exhausted_queue(out)
    for i in range(10_000):
        queue.put(update("roll", i / 10_000), 0.0)
    assert out == [] and len(queue.pending) == 1
    queue.drain(1.0 / DELIVER_RATE)
    assert values(out) == [("roll", 9_999 / 10_000)]


def test_a_merged_update_goes_after_what_was_sent_before_it():
    out: list = []
    queue = exhausted_queue(out)
    queue.put(update("roll", 0.1), 0.0)
    queue.put(update("machine", "demo"), 0.0)
    queue.put(update("roll", 0.2), 0.0)  # the trainee took over again with the slider
    while queue.pending:
        queue.drain(10.0)
    assert values(out) == [("machine", "demo"), ("roll", 0.2)]


def test_different_clicks_are_never_merged_but_a_flood_of_one_click_is():
    out: list = []
    queue = exhausted_queue(out)
    for option in ("Stop", "Play", "Stop", "Play"):
        queue.put(update("transport", option), 0.0)
    for _ in range(50):
        queue.put(update("export", "PNG"), 0.0)
    while queue.pending:
        queue.drain(10.0)
    assert values(out) == [("transport", "Stop"), ("transport", "Play"), ("export", "PNG")]


def test_file_parts_are_never_merged_or_held():
    out: list = []
    queue = exhausted_queue(out)
    for i in range(5):
        queue.put(_messages.FileTransferPart("button", "t", i, b"x" * 10), 0.0)
    assert [m.part_index for m in out] == [0, 1, 2, 3, 4] and not queue.pending
