"""The park/neutral state machine (nvmp/sim/park.py): every transition, and what no sequence of
events can do."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from nvmp.sim.park import Phase, on_arrival, on_base_phase, on_input, on_park

R, N, T, S, K = Phase.RISING, Phase.NORMAL, Phase.TO_PARK, Phase.SETTLING, Phase.PARKED


@pytest.mark.parametrize(
    ("event", "table"),
    [
        (on_park, {R: S, N: T, T: T, S: S, K: K}),
        (on_input, {R: R, N: N, T: N, S: R, K: R}),
        (on_arrival, {R: N, N: N, T: S, S: K, K: K}),
        (lambda p: on_base_phase(p, True), {R: S, N: T, T: T, S: S, K: K}),
        (lambda p: on_base_phase(p, False), {R: R, N: N, T: N, S: R, K: R}),
    ],
)
def test_each_event_moves_each_phase_as_the_diagram_says(event, table):
    assert {phase: event(phase) for phase in Phase} == table


def test_only_the_stretch_between_park_and_neutral_bypasses_the_limits_and_each_phase_has_a_heading():
    assert {p for p in Phase if p.pure_heave} == {R, S, K}
    assert [p.heads_for for p in Phase] == ["neutral", None, "neutral", "park", "park"]


EVENTS = st.sampled_from(["park", "input", "arrival", "base parks", "base rises"])
APPLY = {
    "park": on_park,
    "input": on_input,
    "arrival": on_arrival,
    "base parks": lambda p: on_base_phase(p, True),
    "base rises": lambda p: on_base_phase(p, False),
}


@given(st.lists(EVENTS, max_size=40))
def test_no_sequence_of_events_leaves_the_pure_heave_stretch_except_by_rising_to_neutral(events):
    """The settled pose lies below the heave software range: the platform may enter or leave the
    pure-heave stretch only at neutral (TO_PARK arriving, RISING arriving), never from NORMAL
    straight to the settled side, and NORMAL is reached from that stretch only through RISING."""
    phase = R  # a new session
    for name in events:
        new = APPLY[name](phase)
        if new.pure_heave and not phase.pure_heave:
            assert (phase, name) == (T, "arrival")  # at neutral, at rest
        if phase.pure_heave and not new.pure_heave:
            assert (phase, name) == (R, "arrival")
        phase = new
