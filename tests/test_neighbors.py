"""Cell-linked-list neighbour search against an O(N^2) brute force (equations.md section 8)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import distance

from mpsflow.neighbors import NeighborList, filter_pairs_multi, find_pairs, morton_order


def brute_force_csr(position: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i != j with r_ij < radius by O(N^2) numpy, rows sorted by j.

    The squared distance is summed component by component in the same order
    and compared with radius^2, as find_pairs documents (r_ij < radius), so
    pairs at exactly the radius are classified identically.
    """
    n, d = position.shape
    r2 = np.zeros((n, n))
    for k in range(d):
        dx = position[None, :, k] - position[:, None, k]
        r2 += dx * dx
    close = r2 < radius * radius
    np.fill_diagonal(close, False)
    counts = close.sum(axis=1)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.nonzero(close)[1].astype(np.int64)  # row-major -> sorted within rows
    return indptr, indices


def assert_same_csr(got, expected):
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])


def assert_rows_sorted_symmetric(indptr, indices, n):
    assert indptr.shape == (n + 1,)
    assert indptr[0] == 0 and indptr[-1] == indices.shape[0]
    pairs = set()
    for i in range(n):
        row = indices[indptr[i] : indptr[i + 1]]
        assert np.all(np.diff(row) > 0), f"row {i} not strictly increasing"
        assert i not in row, "self pair"
        pairs.update((i, int(j)) for j in row)
    assert pairs == {(j, i) for i, j in pairs}, "neighbour relation not symmetric"


@pytest.mark.parametrize("dim", [2, 3])
def test_find_pairs_matches_scipy_pdist_uniform(dim):
    # Random uniform points: find_pairs must equal the O(N^2) list from scipy's
    # pdist exactly (a random set has no pair within 1e-9 of the radius; checked).
    rng = np.random.default_rng(10 + dim)
    n = 600 if dim == 2 else 500
    position = rng.uniform(0.0, 1.0, (n, dim))
    radius = 0.06 if dim == 2 else 0.15
    dist = distance.squareform(distance.pdist(position))
    assert np.abs(dist - radius).min() > 1e-9
    close = dist < radius
    np.fill_diagonal(close, False)
    indptr, indices = find_pairs(position, radius)
    assert_rows_sorted_symmetric(indptr, indices, n)
    np.testing.assert_array_equal(np.diff(indptr), close.sum(axis=1))
    np.testing.assert_array_equal(indices, np.nonzero(close)[1])
    assert indices.shape[0] > 5 * n  # the test is not vacuous


@pytest.mark.parametrize("dim", [2, 3])
def test_find_pairs_clustered_and_duplicates(dim):
    # Tight clusters (sigma < radius), exact duplicates (r = 0 < radius, so they
    # are neighbours, i != j) and outliers that leave most cells empty. (The
    # cell grid is dense over the bounding box, so extent/radius is kept <= 150
    # per axis here; see the report on find_pairs' memory use.)
    rng = np.random.default_rng(20 + dim)
    centres = rng.uniform(-1.0, 1.0, (6, dim))
    clusters = np.concatenate([c + rng.normal(0.0, 0.01, (40, dim)) for c in centres])
    duplicates = np.repeat(clusters[:15], 3, axis=0)
    outliers = rng.uniform(-1.5, 1.5, (10, dim))
    position = np.concatenate([clusters, duplicates, outliers])
    position = position[rng.permutation(position.shape[0])]
    for radius in (0.02, 0.05, 0.5):
        got = find_pairs(position, radius)
        assert_same_csr(got, brute_force_csr(position, radius))
        assert_rows_sorted_symmetric(*got, position.shape[0])


def test_find_pairs_coincident_points_are_neighbours():
    # r_ij = 0 < radius: coincident particles are (distinct) neighbours of each other.
    position = np.array([[0.1, 0.2], [0.1, 0.2], [0.1, 0.2], [0.5, 0.5]])
    indptr, indices = find_pairs(position, 0.01)
    assert indptr.tolist() == [0, 2, 4, 6, 6]
    assert indices.tolist() == [1, 2, 0, 2, 0, 1]


def test_find_pairs_lattice_boundary_is_strict():
    # Spec and docstring: pairs with r_ij < radius. On an integer lattice the
    # nearest-neighbour distance is exactly 1, so radius = 1 gives no pairs and
    # radius slightly above 1 gives the 4 (2D) nearest neighbours of an interior site.
    g = np.meshgrid(np.arange(7.0), np.arange(7.0), indexing="ij")
    position = np.stack([x.ravel() for x in g], axis=1)
    indptr, indices = find_pairs(position, 1.0)
    assert indices.shape[0] == 0
    indptr, indices = find_pairs(position, 1.0 + 1e-9)
    centre = 3 * 7 + 3
    row = set(indices[indptr[centre] : indptr[centre + 1]].tolist())
    assert row == {centre - 7, centre + 7, centre - 1, centre + 1}
    assert_same_csr((indptr, indices), brute_force_csr(position, 1.0 + 1e-9))


def test_find_pairs_edge_cases():
    # N = 0, N = 1 and an invalid radius.
    indptr, indices = find_pairs(np.zeros((0, 2)), 1.0)
    assert indptr.tolist() == [0] and indices.shape == (0,)
    indptr, indices = find_pairs(np.zeros((1, 3)), 1.0)
    assert indptr.tolist() == [0, 0] and indices.shape == (0,)
    with pytest.raises(ValueError):
        find_pairs(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError):
        find_pairs(np.zeros((3, 2)), -1.0)


@st.composite
def point_sets(draw):
    """Random (positions, radius) in 1-3 D, with duplicated and lattice-like points."""
    dim = draw(st.integers(1, 3))
    n = draw(st.integers(0, 70))
    coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False, width=64)
    base = draw(st.lists(st.tuples(*([coord] * dim)), min_size=n, max_size=n))
    position = np.array(base, dtype=np.float64).reshape(n, dim)
    if n:
        # duplicate some points exactly
        dup = draw(st.lists(st.integers(0, n - 1), max_size=10))
        position = np.concatenate([position, position[dup]]) if dup else position
        if draw(st.booleans()):
            # snap to a coarse grid so exact ties with the radius occur
            position = np.round(position * 4.0) / 4.0
    radius = draw(st.sampled_from([0.25, 0.5, 1.0]) | st.floats(0.02, 3.0))
    return position, radius


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(point_sets())
def test_find_pairs_property_brute_force(case):
    # Property: for any point set (incl. duplicates, exact ties at the radius,
    # extents much larger or smaller than the radius) find_pairs == brute force.
    position, radius = case
    got = find_pairs(position, radius)
    assert_same_csr(got, brute_force_csr(position, radius))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(point_sets(), st.lists(st.floats(0.01, 1.0), min_size=1, max_size=3))
def test_filter_pairs_multi_property_brute_force(case, fractions):
    # Property: filtering the list of the largest radius down to 1-3 shorter radii gives,
    # for each, exactly the pairs of a brute-force search at that radius (rows sorted).
    position, radius = case
    full = find_pairs(position, radius)
    radii = tuple(radius * f for f in fractions)
    for got, r in zip(filter_pairs_multi(position, *full, radii), radii, strict=True):
        assert_same_csr(got, brute_force_csr(position, r))


def test_filter_pairs_multi_rejects_too_many_radii():
    position = _points()
    full = find_pairs(position, 0.2)
    with pytest.raises(ValueError, match="1 to 3 radii"):
        filter_pairs_multi(position, *full, (0.1, 0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="1 to 3 radii"):
        filter_pairs_multi(position, *full, ())


@given(point_sets(), st.floats(0.01, 1.0))
@settings(max_examples=60, deadline=None)
def test_morton_order_is_permutation(case, cell):
    position, _ = case
    if position.shape[0] == 0:
        return
    order = morton_order(position, cell)
    assert np.array_equal(np.sort(order), np.arange(position.shape[0]))


def test_morton_order_is_z_curve():
    # Hand-written Z-order of a 4 x 4 lattice with cell = spacing and x as the
    # lowest bit (code = x0 | y0<<1 | x1<<2 | y1<<3): 2 x 2 blocks first.
    expected = [
        (0, 0), (1, 0), (0, 1), (1, 1), (2, 0), (3, 0), (2, 1), (3, 1),
        (0, 2), (1, 2), (0, 3), (1, 3), (2, 2), (3, 2), (2, 3), (3, 3),
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    # cells are counted from the lowest point, so integer points with cell = 1
    # avoid round-off at cell faces
    points = np.array(expected, dtype=float)[rng.permutation(16)]
    order = morton_order(points, 1.0)
    got = [tuple(int(v) for v in p) for p in points[order]]
    assert got == expected


def test_morton_order_3d_octants():
    # 3D, 2 x 2 x 2 cells: codes x | y<<1 | z<<2 -> cell (x, y, z) has rank x + 2y + 4z.
    cells = np.array([(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    rng = np.random.default_rng(4)
    perm = rng.permutation(8)
    order = morton_order(cells[perm] + 0.5, 1.0)
    np.testing.assert_array_equal(perm[order], np.arange(8))


# ----------------------------------------------------------------- Verlet list


def _points(seed=0, n=300):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 0.3, (n, 2))


def test_neighborlist_build_equals_find_pairs():
    pos = _points()
    nl = NeighborList.build(pos, 0.026, 0.004)
    assert_same_csr((nl.indptr, nl.indices), find_pairs(pos, 0.030))
    assert nl.builds == 1
    assert np.array_equal(nl.reference, pos) and nl.reference is not pos
    with pytest.raises(ValueError):
        NeighborList.build(pos, 0.026, -0.001)


@pytest.mark.parametrize("fraction, rebuilt", [(0.49, False), (0.51, True)])
def test_neighborlist_rebuilds_exactly_past_half_skin(fraction, rebuilt):
    # Verlet criterion (neighbors.py docstring, section 8): valid while no particle
    # moved more than skin/2 since the build; a single particle moved by 0.49 skin
    # keeps the list, 0.51 skin forces a rebuild.
    radius, skin = 0.026, 0.004
    pos = _points(1)
    nl = NeighborList.build(pos, radius, skin)
    old = (nl.indptr.copy(), nl.indices.copy())
    moved = pos.copy()
    direction = np.array([0.6, -0.8])
    moved[17] += fraction * skin * direction
    assert nl.update(moved) is rebuilt
    assert nl.builds == (2 if rebuilt else 1)
    if rebuilt:
        assert_same_csr((nl.indptr, nl.indices), find_pairs(moved, radius + skin))
        assert np.array_equal(nl.reference, moved)
    else:
        assert_same_csr((nl.indptr, nl.indices), old)
        assert np.array_equal(nl.reference, pos)


def test_neighborlist_invalid_for_non_finite_positions():
    # A NaN position anywhere (here in the middle, where a parallel maximum could
    # drop it) makes the list invalid, so the rebuild reports the bad particle.
    pos = _points(1)
    nl = NeighborList.build(pos, 0.026, 0.004)
    bad = pos.copy()
    bad[len(pos) // 2, 0] = np.nan
    assert nl.is_valid_for(pos) and not nl.is_valid_for(bad)


def test_neighborlist_displacement_measured_from_reference():
    # Two moves of 0.3 skin each: the second update must see 0.6 skin > skin/2.
    radius, skin = 0.026, 0.004
    pos = _points(2)
    nl = NeighborList.build(pos, radius, skin)
    step = np.zeros_like(pos)
    step[5] = [0.3 * skin, 0.0]
    assert nl.update(pos + step) is False
    assert nl.update(pos + 2 * step) is True
    assert nl.builds == 2


def test_neighborlist_valid_list_contains_all_pairs_within_radius():
    # The point of the skin: after every particle moved by up to skin/2 (random
    # directions, here 0.4999 skin each) the stale list still contains every pair
    # closer than `radius` at the new positions.
    radius, skin = 0.02, 0.006
    rng = np.random.default_rng(5)
    pos = rng.uniform(0.0, 0.2, (800, 2))
    nl = NeighborList.build(pos, radius, skin)
    angle = rng.uniform(0.0, 2 * np.pi, pos.shape[0])
    moved = pos + 0.4999 * skin * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    assert nl.update(moved) is False
    need_ptr, need_idx = find_pairs(moved, radius)
    for i in range(pos.shape[0]):
        have = set(nl.indices[nl.indptr[i] : nl.indptr[i + 1]])
        need = set(need_idx[need_ptr[i] : need_ptr[i + 1]])
        assert need <= have


def test_neighborlist_shape_change_and_zero_skin():
    pos = _points(3, 50)
    nl = NeighborList.build(pos, 0.05, 0.01)
    assert nl.update(pos[:-1]) is True  # a particle was removed -> rebuild
    assert nl.indptr.shape == (50,)
    nl0 = NeighborList.build(pos, 0.05, 0.0)
    assert nl0.update(pos.copy()) is False  # identical positions
    moved = pos.copy()
    moved[0, 0] += 1e-12
    assert nl0.update(moved) is True  # any motion with zero skin


def test_neighborlist_sub_lists_equal_filtered_search():
    # A sub-list of radius r holds exactly the pairs closer than r + skin at the
    # reference positions (rows sorted), before and after a rebuild; pairs() hands
    # out the shortest list covering the radius asked for.
    radius, skin = 0.04, 0.006
    pos = _points(4, 500)
    nl = NeighborList.build(pos, radius, skin, sub_radii=(0.026, 0.021, 0.04))
    assert nl.sub_radii == (0.021, 0.026)  # the full radius itself is not duplicated
    for r in nl.sub_radii:
        assert_same_csr(nl.pairs(r), find_pairs(pos, r + skin))
    assert_same_csr(nl.pairs(0.01), find_pairs(pos, 0.021 + skin))
    assert_same_csr(nl.pairs(0.03), find_pairs(pos, radius + skin))
    with pytest.raises(ValueError, match="exceeds"):
        nl.pairs(0.05)
    moved = pos + 0.6 * skin * np.array([1.0, 0.0])
    assert nl.update(moved) is True
    assert_same_csr(nl.pairs(0.026), find_pairs(moved, 0.026 + skin))
    with pytest.raises(ValueError, match="sub-list radii"):
        NeighborList.build(pos, radius, skin, sub_radii=(0.05,))
