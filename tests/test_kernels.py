"""Kernel and weight functions against equations.md sections 3 and 4."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from mpsflow.kernels import (
    QUADRATIC_SUPPORT,
    mps_weight,
    quadratic_alpha,
    quadratic_dw,
    quadratic_dw_over_r,
    quadratic_w,
)

# Solid-angle factor of a radial integral: int f(|x|) d^d x = S_d int_0^inf f(r) r^(d-1) dr
# with S_1 = 2 (both half lines), S_2 = 2 pi, S_3 = 4 pi.
SPHERE = {1: 2.0, 2: 2.0 * math.pi, 3: 4.0 * math.pi}
H_VALUES = (0.013, 0.5, 1.0, 2.7)


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("h", H_VALUES)
def test_quadratic_kernel_normalised(dim, h):
    # Section 4: int W d^d r = 1 with alpha_d = 1/h, 2/(pi h^2), 5/(4 pi h^3)
    # ("the 1D, 2D and 3D integrals are all exactly 1"). quad is accurate to
    # ~1e-14 for a polynomial, so 1e-6 (the brief's tolerance) is very loose.
    alpha = quadratic_alpha(h, dim)
    value, err = integrate.quad(
        lambda r: SPHERE[dim] * r ** (dim - 1) * quadratic_w(r, h, alpha),
        0.0,
        QUADRATIC_SUPPORT * h,
        epsabs=1e-13,
        epsrel=1e-13,
    )
    assert err < 1e-10
    assert value == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("dim", [2, 3])
def test_quadratic_kernel_normalised_cartesian(dim):
    # Same normalisation with a Cartesian midpoint rule over the support box
    # (independent of the radial formula). The kernel is C1 at r = 2h (W and W'
    # vanish there, section 4), so the midpoint rule converges fast: with 400
    # (2D) / 120 (3D) cells per axis the error measured 3e-8 / 4e-8; 1e-6 is the
    # brief's tolerance.
    h = 1.3
    alpha = quadratic_alpha(h, dim)
    cells = 400 if dim == 2 else 120
    edge = np.linspace(-2 * h, 2 * h, cells + 1)
    mid = 0.5 * (edge[1:] + edge[:-1])
    grids = np.meshgrid(*([mid] * dim), indexing="ij")
    r = np.sqrt(sum(g * g for g in grids)).ravel()
    q = r / h
    w = np.where(q < 2.0, alpha * (3 / 16 * q * q - 0.75 * q + 0.75), 0.0)
    # cross-check a sample against the compiled kernel
    for rr, ww in zip(r[:: max(1, r.size // 97)], w[:: max(1, r.size // 97)], strict=True):
        assert quadratic_w(rr, h, alpha) == pytest.approx(ww, rel=1e-14, abs=1e-300)
    total = w.sum() * (edge[1] - edge[0]) ** dim
    assert total == pytest.approx(1.0, abs=1e-6)


def test_quadratic_alpha_values():
    # Section 4: alpha_d = 1/h, 2/(pi h^2), 5/(4 pi h^3).
    h = 0.013
    assert quadratic_alpha(h, 1) == pytest.approx(1.0 / h, rel=1e-15)
    assert quadratic_alpha(h, 2) == pytest.approx(2.0 / (math.pi * h * h), rel=1e-15)
    assert quadratic_alpha(h, 3) == pytest.approx(5.0 / (4.0 * math.pi * h**3), rel=1e-15)
    with pytest.raises(ValueError):
        quadratic_alpha(0.0, 2)
    with pytest.raises(ValueError):
        quadratic_alpha(-1.0, 2)
    with pytest.raises(ValueError):
        quadratic_alpha(1.0, 4)


def test_quadratic_kernel_values():
    # Section 4 with q = r/h: W(0) = 3/4 alpha, W(h) = 3/16 alpha, W(2h) = 0;
    # W'(0) = -3/4 alpha/h, W'(h) = -3/8 alpha/h, W'(2h) = 0.
    h, alpha = 0.5, 7.0
    assert quadratic_w(0.0, h, alpha) == pytest.approx(0.75 * alpha, rel=1e-15)
    assert quadratic_w(h, h, alpha) == pytest.approx(3 / 16 * alpha, rel=1e-15)
    assert quadratic_dw(0.0, h, alpha) == pytest.approx(-0.75 * alpha / h, rel=1e-15)
    assert quadratic_dw(h, h, alpha) == pytest.approx(-0.375 * alpha / h, rel=1e-15)
    # approaching the edge from inside, both go to 0 (C1 kernel)
    r = 2 * h * (1 - 1e-9)
    assert abs(quadratic_w(r, h, alpha)) < 1e-15 * alpha
    assert abs(quadratic_dw(r, h, alpha)) < 1e-8 * alpha / h


@pytest.mark.parametrize("h", H_VALUES)
def test_quadratic_derivative_matches_finite_difference(h):
    # W' must be dW/dr. W is a quadratic in r, so a central difference is exact
    # up to round-off ~ eps W / step; with step = 1e-6 h that is ~1e-10 alpha/h.
    alpha = quadratic_alpha(h, 2)
    step = 1e-6 * h
    for r in np.linspace(0.01 * h, 1.99 * h, 199):
        fd = (quadratic_w(r + step, h, alpha) - quadratic_w(r - step, h, alpha)) / (2 * step)
        assert quadratic_dw(r, h, alpha) == pytest.approx(fd, abs=1e-7 * alpha / h)


def test_quadratic_signs_and_monotonicity():
    # Section 4: W >= 0, W' <= 0 on [0, 2h], |W'| decreases monotonically toward
    # the support edge (no inflection point).
    h = 1.3
    alpha = quadratic_alpha(h, 2)
    r = np.linspace(0.0, 2 * h, 501)
    w = np.array([quadratic_w(x, h, alpha) for x in r])
    dw = np.array([quadratic_dw(x, h, alpha) for x in r])
    assert np.all(w >= 0.0)
    assert np.all(dw <= 0.0)
    assert np.all(np.diff(np.abs(dw)) < 0.0)
    assert np.all(np.diff(w) < 0.0)


@pytest.mark.parametrize("factor", [1.0, 1.0 + 1e-12, 1.5, 2.0, 100.0])
def test_quadratic_vanishes_beyond_support(factor):
    # Section 4: W = 0 for q > 2 (support radius 2h); W' = 0 there too.
    h = 0.013
    alpha = quadratic_alpha(h, 3)
    r = QUADRATIC_SUPPORT * h * factor
    assert quadratic_w(r, h, alpha) == 0.0
    assert quadratic_dw(r, h, alpha) == 0.0


def test_mps_weight_values():
    # Section 3: w(r) = r_e/r - 1 for 0 < r < r_e, else 0, evaluated from r^2. With
    # r_e = 2.1 l0: w(l0) = 1.1, w(sqrt2 l0) = 2.1/sqrt2 - 1, w(2 l0) = 0.05.
    l0 = 0.01
    re = 2.1 * l0
    assert mps_weight(l0**2, re) == pytest.approx(1.1, rel=1e-14)
    assert mps_weight(2 * l0**2, re) == pytest.approx(2.1 / math.sqrt(2) - 1, rel=1e-14)
    assert mps_weight((2 * l0) ** 2, re) == pytest.approx(0.05, rel=1e-12)
    assert mps_weight((0.5 * l0) ** 2, re) == pytest.approx(3.2, rel=1e-14)
    # zero at and beyond r_e, and at r = 0 (self / coincident particle excluded)
    assert mps_weight(re**2, re) == 0.0
    assert mps_weight((1.0001 * re) ** 2, re) == 0.0
    assert mps_weight((10 * re) ** 2, re) == 0.0
    assert mps_weight(0.0, re) == 0.0
    # continuity at r_e from inside
    assert 0.0 < mps_weight((re * (1 - 1e-9)) ** 2, re) < 2e-9
    # a NaN distance stays NaN (the branch-free form must not hide it as w = 0)
    assert math.isnan(mps_weight(float("nan"), re))


def test_mps_weight_formula_random():
    # Section 3 formula on random radii; strictly decreasing on (0, r_e).
    rng = np.random.default_rng(1)
    re = 0.04
    r = np.sort(rng.uniform(1e-6, re * 0.999999, 200))
    w = np.array([mps_weight(x * x, re) for x in r])
    np.testing.assert_allclose(w, re / r - 1.0, rtol=1e-13)
    assert np.all(np.diff(w) < 0.0)
    assert np.all(w > 0.0)


@settings(max_examples=200, deadline=None)
@given(q=st.floats(0.0, 3.0), h=st.sampled_from(H_VALUES), dim=st.sampled_from([1, 2, 3]))
def test_dw_over_r_is_derivative_over_distance(q, h, dim):
    # Section 4: the factor of grad_i W_ij = (W'(r)/r) r_ij; zero outside the
    # support and at r = 0 (no direction).
    alpha = quadratic_alpha(h, dim)
    r = q * h
    got = quadratic_dw_over_r(r, h, alpha)
    if r == 0.0 or q >= 2.0:
        assert got == 0.0
    else:
        expected = quadratic_dw(r, h, alpha) / r
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12 * alpha / h**2)
