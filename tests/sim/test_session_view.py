"""What crosses the core link of a session: its views and its stacked frame reports."""

from __future__ import annotations

import pickle
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp.io.core_link import loads
from nvmp.sim.session import FrameReport, Session
from nvmp.sim.session_view import FrameRows, view_of
from nvmp.sim.telemetry import WIDTH

finite = st.floats(-1e6, 1e6, allow_nan=False)


@st.composite
def reports(draw):
    vec = arrays(np.float64, 6, elements=finite)
    return FrameReport(
        commanded=draw(vec), dofs=draw(vec), lengths=draw(vec), input_lengths=draw(vec),
        out_of_range=draw(arrays(np.bool_, 6)), violated=draw(st.booleans()), cycles=draw(st.integers(0, 10**6)),
        dml=draw(finite), excess=draw(st.booleans()), factor=draw(finite), danger=draw(st.booleans()),
        moved=draw(st.booleans()), telemetry=draw(arrays(np.float64, WIDTH, elements=finite)),
        force_over=draw(st.booleans()),
    )  # fmt: skip


def same(a: FrameReport, b: FrameReport) -> bool:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


@settings(max_examples=60, deadline=None)
@given(st.lists(reports(), min_size=1, max_size=8), st.data())
def test_frame_rows_give_back_every_report_through_the_link(rs, data):
    ids = list(range(100, 100 + len(rs)))
    rows = loads(pickle.dumps(FrameRows.stack(ids, [0.5 * i for i in ids], rs), protocol=5))
    assert all(same(rows.report(i), r) for i, r in enumerate(rs))
    keep = data.draw(st.lists(st.sampled_from(range(len(rs))), unique=True))
    part = rows.take(keep)
    assert list(part.ids) == [ids[i] for i in keep]
    assert all(same(part.report(j), rs[i]) for j, i in enumerate(keep))


def test_a_view_hands_its_notices_over_once_and_later_views_have_higher_numbers(platform):
    s = Session(platform)
    s.notices.append("one")
    first = view_of(s, time.perf_counter())
    second = view_of(s, time.perf_counter())
    assert first.notices == ("one",) and second.notices == () and not s.notices
    assert second.seq > first.seq
    assert second.same_state(first)
    s.set_machine_state("demo")
    assert not view_of(s, time.perf_counter()).same_state(second)
    back = loads(pickle.dumps(second, protocol=5))
    assert back.machine_state == second.machine_state and np.array_equal(back.target, second.target)
