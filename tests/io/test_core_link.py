"""The core link's parsing of what a peer sends: link addresses and allow-listed pickles."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp.io.core_link import dumps, endpoints, loads
from nvmp.sim.session import Settings


@given(st.integers(1, 65533))
def test_a_tcp_link_uses_its_port_and_the_next(port):
    assert endpoints(f"tcp://10.0.0.5:{port}") == (f"tcp://10.0.0.5:{port}", f"tcp://10.0.0.5:{port + 1}")


@pytest.mark.parametrize("bad", ["", "tcp://", "tcp://host", "tcp://host:0", "tcp://host:65535", "udp://h:1", "ipc://"])
def test_a_bad_link_address_is_refused(bad):
    with pytest.raises(ValueError):
        endpoints(bad)


def test_plain_data_arrays_and_nvmp_data_pass():
    message = {"a": np.arange(6.0), "b": np.array([True, False]), "s": Settings(step_m=0.01), "t": (1, "x", None)}
    back = loads(dumps(message))
    assert np.array_equal(back["a"], message["a"]) and back["s"].step_m == 0.01 and back["t"] == (1, "x", None)


@pytest.mark.parametrize(
    "evil", [(print, ("hi",)), (eval, ("1+1",)), (__import__, ("os",)), (getattr, (object, "mro"))]
)
def test_a_pickle_calling_anything_else_is_refused(evil):
    class Evil:
        def __reduce__(self):
            return evil

    with pytest.raises(pickle.UnpicklingError, match="does not carry"):
        loads(pickle.dumps({"x": Evil()}))


def test_an_object_array_cannot_smuggle_objects():
    with pytest.raises(pickle.UnpicklingError):
        loads(pickle.dumps(np.array([print, 1], dtype=object)))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_are_refused_as_a_bad_message(data):
    # What a broken or hostile peer's bytes can do: be refused with one of these (the link answers
    # that peer with the error), or be plain data. Never a call of anything not allow-listed.
    try:
        value = loads(data)
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError, OverflowError, MemoryError):
        return
    assert isinstance(value, (int, float, complex, str, bytes, bytearray, bool, type(None), tuple, list, dict,
                              set, frozenset))  # fmt: skip
