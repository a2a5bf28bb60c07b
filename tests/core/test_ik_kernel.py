"""The compiled batch IK (nvmp.core.ik_kernel) against the reference formulations.

`leg_lengths` runs the numba kernel for every batch; `leg_lengths_numpy` (the fallback) and
`inverse(...).lengths` (einsum over rotation matrices) are the references it must equal to 1e-12 m,
for poses inside and far beyond the workspace, in any batch shape, with NaN propagating the same.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from nvmp import default_platform
from nvmp.core import ik_kernel
from nvmp.core import kinematics as kin

P = default_platform()
SPREAD = np.array([0.15, 0.15, 0.15, 0.08, 0.06, 0.06])  # rad, m: about the workspace's reach


def references(dofs):
    return kin.leg_lengths_numpy(P, dofs), kin.inverse(P, dofs).lengths


def batch(shape, scale, finite=True):
    """Poses of shape (*shape, 6) about neutral, uniform within +-scale * SPREAD."""
    elements = st.floats(-1, 1, allow_nan=False) if finite else st.floats(allow_nan=True, allow_infinity=True)
    return arrays(np.float64, (*shape, 6), elements=elements).map(
        lambda u: P.neutral + u * scale * SPREAD if finite else u
    )


def test_the_kernel_is_in_use():
    # numba is a dependency: leg_lengths must be the compiled path here, not the fallback.
    assert kin.load_kernel() is ik_kernel


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_any_batch_shape_inside_and_beyond_the_workspace(data):
    shape = data.draw(array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9), label="batch shape")
    scale = data.draw(st.sampled_from([1.0, 4.0, 30.0]), label="scale")  # workspace, beyond, far out
    dofs = data.draw(batch(shape, scale))
    fast = kin.leg_lengths(P, dofs)
    numpy_path, einsum = references(dofs)
    assert fast.shape == dofs.shape
    np.testing.assert_allclose(fast, numpy_path, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast, einsum, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, (17, 6), elements=st.floats(-50, 50, allow_nan=False)))
def test_wild_poses_angles_over_many_turns(dofs):
    # Angles up to +-50 rad (8 turns) and translations of 50 m: the reduction to [-pi/4, pi/4].
    fast = kin.leg_lengths(P, dofs)
    numpy_path, einsum = references(dofs)
    np.testing.assert_allclose(fast, numpy_path, rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(fast, einsum, rtol=1e-14, atol=1e-12)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's reference on inf and NaN
@settings(max_examples=200, deadline=None)
@given(batch((11,), 1.0, finite=False))
def test_nan_and_inf_propagate_like_the_numpy_path(dofs):
    fast = kin.leg_lengths(P, dofs)
    numpy_path, _ = references(dofs)
    # NaN anywhere in a pose makes all six lengths NaN in both; an infinite DOF makes them
    # non-finite in both (an infinite angle NaN; numpy's matrix product turns 0 * inf into NaN
    # where the kernel may keep an infinite translation's inf).
    has_nan = np.isnan(dofs).any(axis=-1)
    assert np.isnan(fast[has_nan]).all() and np.isnan(numpy_path[has_nan]).all()
    assert np.array_equal(np.isfinite(fast), np.isfinite(numpy_path))
    assert not (np.isnan(fast) & ~np.isnan(numpy_path)).any()
    ok = np.isfinite(numpy_path)
    np.testing.assert_allclose(fast[ok], numpy_path[ok], rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("dof", range(6))
def test_one_nan_dof_makes_the_pose_nan_and_leaves_its_neighbours(dof):
    dofs = np.tile(P.neutral, (3, 1))
    dofs[1, dof] = np.nan
    fast = kin.leg_lengths(P, dofs)
    assert np.isnan(fast[1]).all() and np.isfinite(fast[[0, 2]]).all()
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(kin.leg_lengths_numpy(P, dofs)))


@pytest.mark.parametrize(
    "n", [0, 1, 2, ik_kernel.CHUNK - 1, ik_kernel.CHUNK, ik_kernel.CHUNK + 1, 3 * ik_kernel.CHUNK + 5]
)
def test_chunk_boundaries_and_empty_batches(n):
    rng = np.random.default_rng(n)
    dofs = P.neutral + rng.uniform(-1, 1, (n, 6)) * SPREAD
    fast = kin.leg_lengths(P, dofs)
    assert fast.shape == (n, 6)
    np.testing.assert_allclose(fast, kin.leg_lengths_numpy(P, dofs), rtol=0, atol=1e-12)
    # A pose's lengths do not depend on its batch or its place in it: bit for bit.
    for i in range(0, n, max(1, n // 7)):
        assert np.array_equal(kin.leg_lengths(P, dofs[i]), fast[i])
        assert kin.one_pose_lengths(P, dofs[i].tolist()) == fast[i].tolist()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_far_out_angles_take_libm_and_nan_is_kept_in_its_pose():
    # Beyond TRIG_BOUND the reduction would lose digits: those angles go through math.sin/cos.
    dofs = np.tile(P.neutral, (ik_kernel.CHUNK + 3, 1))
    dofs[5, 0] = 3e7
    dofs[ik_kernel.CHUNK + 1, 2] = -1e300
    dofs[7, 1] = np.inf
    fast = kin.leg_lengths(P, dofs)
    np.testing.assert_allclose(fast[5], kin.leg_lengths_numpy(P, dofs[5]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast[ik_kernel.CHUNK + 1], kin.inverse(P, dofs[ik_kernel.CHUNK + 1]).lengths, atol=1e-12)
    assert np.isnan(fast[7]).all()
    others = np.ones(len(dofs), bool)
    others[[5, 7, ik_kernel.CHUNK + 1]] = False
    assert (fast[others] == kin.leg_lengths(P, P.neutral)).all()


@settings(max_examples=200, deadline=None)
@given(
    arrays(
        np.float64,
        st.integers(0, 40),
        elements=st.one_of(
            st.floats(-7, 7),
            st.floats(-2 * ik_kernel.TRIG_BOUND, 2 * ik_kernel.TRIG_BOUND),
            st.floats(allow_nan=True, allow_infinity=True),
        ),
    )
)
def test_sincos_is_libms_to_two_ulp(x):
    s, c = np.empty_like(x), np.empty_like(x)
    ik_kernel.sincos(x, s, c)
    for xi, si, ci in zip(x.tolist(), s.tolist(), c.tolist(), strict=True):
        if not math.isfinite(xi):
            assert math.isnan(si) and math.isnan(ci)
            continue
        for got, want in ((si, math.sin(xi)), (ci, math.cos(xi))):
            assert abs(got - want) <= max(2 * math.ulp(want), 2.3e-16), (xi, got, want)


def test_sincos_on_a_dense_grid_matches_numpy():
    x = np.linspace(-4 * np.pi, 4 * np.pi, 200_001)
    s, c = np.empty_like(x), np.empty_like(x)
    ik_kernel.sincos(x, s, c)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=2.3e-16)


def test_inputs_of_any_layout_and_type():
    rng = np.random.default_rng(3)
    dofs = P.neutral + rng.uniform(-1, 1, (40, 6)) * SPREAD
    want = kin.leg_lengths(P, dofs)
    wide = np.zeros((40, 12))
    wide[:, ::2] = dofs  # a strided view
    readonly = dofs.copy()
    readonly.setflags(write=False)
    fortran = np.asfortranarray(dofs)
    for variant in (wide[:, ::2], readonly, fortran, dofs.tolist()):
        assert np.array_equal(kin.leg_lengths(P, variant), want)
    single = dofs.astype(np.float32)
    assert np.array_equal(kin.leg_lengths(P, single), kin.leg_lengths(P, single.astype(np.float64)))
    with pytest.raises(ValueError, match="last axis of 6"):
        kin.leg_lengths(P, np.zeros((3, 5)))


def test_the_numpy_fallback_serves_when_numba_is_missing(monkeypatch):
    rng = np.random.default_rng(4)
    dofs = P.neutral + rng.uniform(-1, 1, (300, 6)) * SPREAD
    compiled = kin.leg_lengths(P, dofs)
    monkeypatch.setattr(kin, "_kernel", None)
    monkeypatch.setattr(kin, "_kernel_tried", True)
    fallback = kin.leg_lengths(P, dofs)
    np.testing.assert_array_equal(fallback, kin.leg_lengths_numpy(P, dofs))
    np.testing.assert_allclose(fallback, compiled, rtol=0, atol=1e-12)
    one = kin.one_pose_lengths(P, dofs[0].tolist())
    np.testing.assert_allclose(one, compiled[0], rtol=0, atol=1e-12)


def test_other_platform_geometry():
    # Not the Moog layout: joints off the z = 0 planes and a different home height.
    from dataclasses import replace

    rng = np.random.default_rng(5)
    other = replace(
        P,
        base_joints=P.base_joints + rng.normal(0, 0.05, (6, 3)),
        platform_joints=P.platform_joints + rng.normal(0, 0.05, (6, 3)),
        home_height=0.41,
    )
    dofs = other.neutral + rng.uniform(-1, 1, (500, 6)) * SPREAD
    np.testing.assert_allclose(kin.leg_lengths(other, dofs), kin.inverse(other, dofs).lengths, rtol=0, atol=1e-12)
