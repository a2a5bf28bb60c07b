"""`limits.clamp_dofs`, the one clamp of a DOF vector: inside the software limits (less a
margin), the identity inside them, NaN to neutral, any batch shape."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from nvmp import default_platform
from nvmp.core.limits import clamp_dofs

P = default_platform()
ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, array_shapes(min_dims=1, max_dims=3).map(lambda s: (*s[:-1], 6)), elements=ANY),
       st.sampled_from([0.0, 1e-5, 1e-3]))  # fmt: skip
def test_the_clamp_lands_inside_the_limits_keeps_what_is_inside_and_makes_nan_neutral(dofs, margin):
    out = clamp_dofs(P, dofs, margin=margin)
    lo, hi = P.dof_min + margin, P.dof_max - margin
    assert out.shape == dofs.shape and np.isfinite(out).all()
    assert (out >= lo).all() and (out <= hi).all()
    inside = (dofs >= lo) & (dofs <= hi)
    assert np.array_equal(out[inside], dofs[inside])
    nan = np.isnan(dofs)
    assert np.array_equal(out[nan], np.broadcast_to(np.clip(P.neutral, lo, hi), dofs.shape)[nan])
    beyond = ~inside & ~nan
    assert np.array_equal(out[beyond], np.where(dofs > hi, hi, lo)[beyond])


def test_the_clamp_does_not_change_its_input():
    dofs = np.array([10.0, -10.0, np.nan, 0.0, 0.0, 0.0])
    before = dofs.copy()
    clamp_dofs(P, dofs)
    assert np.array_equal(dofs, before, equal_nan=True)
