"""Sets: zonotope operations against LPs and sampling; the mRPI approximation's guarantees."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from groundstation.core.sets import Box, HPolytope, Zonotope, mrpi_outer


def random_zonotope(rng: np.random.Generator, n: int = 2, m: int = 4) -> Zonotope:
    return Zonotope(rng.normal(size=n), rng.normal(size=(n, m)))


def lp_support(z: Zonotope, eta: np.ndarray) -> float:
    """max eta'(c + G xi), |xi| <= 1, by linprog (independent of the closed form)."""
    g = z.generators
    res = linprog(-(g.T @ eta), bounds=[(-1.0, 1.0)] * g.shape[1], method="highs")
    assert res.status == 0
    return float(eta @ z.center - res.fun)


def lp_contains(z: Zonotope, x: np.ndarray) -> bool:
    """Whether G xi = x - c has a solution with |xi| <= 1 (LP feasibility)."""
    g = z.generators
    res = linprog(
        np.zeros(g.shape[1]),
        A_eq=g,
        b_eq=x - z.center,
        bounds=[(-1.0, 1.0)] * g.shape[1],
        method="highs",
    )
    return res.status == 0


seeds = st.integers(min_value=0, max_value=2**32 - 1)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_support_function_matches_lp(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    z = random_zonotope(rng, n, int(rng.integers(1, 6)))
    for _ in range(5):
        eta = rng.normal(size=n)
        assert z.support(eta) == pytest.approx(lp_support(z, eta), abs=1e-8)
    d = rng.normal(size=(5, n))
    np.testing.assert_allclose(z.support_many(d), [z.support(e) for e in d], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_linear_map_and_minkowski_sum_identities(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z1, z2 = random_zonotope(rng), random_zonotope(rng, m=3)
    m = rng.normal(size=(3, 2))
    eta2, eta3 = rng.normal(size=2), rng.normal(size=3)
    assert z1.linear_map(m).support(eta3) == pytest.approx(z1.support(m.T @ eta3), abs=1e-10)
    s = z1.minkowski_sum(z2)
    assert s.support(eta2) == pytest.approx(z1.support(eta2) + z2.support(eta2), abs=1e-10)
    # a sampled point of each summand adds to a point of the sum
    p = z1.center + z1.generators @ rng.uniform(-1, 1, 4) + z2.center
    p = p + z2.generators @ rng.uniform(-1, 1, 3)
    assert lp_contains(s, p)


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_interval_hull_is_the_tightest_box(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z = random_zonotope(rng, 3, 5)
    box = z.interval_hull()
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        assert box.upper[i] == pytest.approx(lp_support(z, e), abs=1e-8)
        assert box.lower[i] == pytest.approx(-lp_support(z, -e), abs=1e-8)


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_vertices_and_halfspaces_describe_the_same_planar_set(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z = random_zonotope(rng, 2, int(rng.integers(2, 7)))
    v = z.vertices_2d()
    h = z.halfspaces()
    # every vertex is in Z and on its boundary; the hull of the vertices has Z's support function
    assert all(lp_contains(z, p) for p in v)
    assert np.all(h.F @ v.T - h.g[:, None] <= 1e-9)
    for _ in range(5):
        eta = rng.normal(size=2)
        assert float(np.max(v @ eta)) == pytest.approx(z.support(eta), abs=1e-9)
    # membership through the H-representation agrees with the LP on random points
    r = z.interval_radius()
    pts = z.center + rng.uniform(-1.2, 1.2, size=(40, 2)) * r
    inside_h = z.contains_points_2d(pts, tol=0.0)
    for p, ins in zip(pts, inside_h, strict=True):
        if np.min(np.abs(h.F @ p - h.g)) > 1e-7:  # skip points on the boundary
            assert ins == lp_contains(z, p)


def test_three_dimensional_halfspaces_match_lp_membership() -> None:
    rng = np.random.default_rng(3)
    z = random_zonotope(rng, 3, 5)
    h = z.halfspaces()
    pts = z.center + rng.uniform(-1.0, 1.0, size=(60, 3)) * z.interval_radius()
    for p in pts:
        slack = h.F @ p - h.g
        if np.min(np.abs(slack)) > 1e-7:
            assert bool(np.all(slack <= 0.0)) == lp_contains(z, p)


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_pontryagin_difference_of_box_matches_lp_and_is_tight(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z = Zonotope(rng.normal(scale=0.1, size=2), rng.normal(scale=0.2, size=(2, 4)))
    box = Box(np.array([-2.0, -2.0]), np.array([3.0, 2.5]))
    assert not box.pontryagin_diff(z).is_empty()
    diff = box.pontryagin_diff(z)
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1.0
        assert diff.upper[i] == pytest.approx(box.upper[i] - lp_support(z, e), abs=1e-8)
        assert diff.lower[i] == pytest.approx(box.lower[i] + lp_support(z, -e), abs=1e-8)
    # a corner of the difference plus every vertex of z stays in the box (definition) ...
    corner = diff.upper
    assert all(box.contains(corner + v, tol=1e-9) for v in z.vertices_2d())
    # ... and pushing the corner out by a little leaves the box for some vertex (tightness)
    assert not all(box.contains(corner + 1e-6 + v) for v in z.vertices_2d())
    # the H-polytope version gives the same numbers
    hp = box.to_hpolytope().pontryagin_diff(z)
    np.testing.assert_allclose(hp.g, np.concatenate([diff.upper, -diff.lower]), atol=1e-12)


def test_box_edge_cases() -> None:
    b = Box(np.array([0.0, -np.inf]), np.array([1.0, np.inf]))
    assert b.to_hpolytope().F.shape == (2, 2)  # only the finite sides
    assert b.support(np.array([1.0, 0.0])) == 1.0
    assert b.support(np.array([0.0, 1.0])) == np.inf
    z = Zonotope(np.zeros(2), np.diag([0.6, 0.1]))
    assert b.pontryagin_diff(z).is_empty()
    with pytest.raises(ValueError):
        b.to_zonotope()
    hp = HPolytope(np.eye(2), np.ones(2))
    assert hp.contains([1.0, 1.0]) and not hp.contains([1.1, 0.0])


def stable_matrix(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(2, 2))
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    return a * rng.uniform(0.3, 0.95) / rho


def series(a: np.ndarray, w: Zonotope, terms: int) -> Zonotope:
    """c_inf + sum_{i<terms} A^i W_c (a truncation of F_inf, built term by term)."""
    c_inf = np.linalg.solve(np.eye(2) - a, w.center)
    blocks = []
    power = np.eye(2)
    for _ in range(terms):
        blocks.append(power @ w.generators)
        power = power @ a
    return Zonotope(c_inf, np.hstack(blocks))


@settings(max_examples=25, deadline=None)
@given(seeds, st.booleans())
def test_mrpi_outer_is_invariant_and_within_epsilon(seed: int, segment: bool) -> None:
    rng = np.random.default_rng(seed)
    a = stable_matrix(rng)
    if segment:  # the tube's case: a disturbance through one input direction, not centred
        w = Zonotope.from_segment(rng.normal(size=2), -0.5, 0.6)
    else:
        w = Zonotope(rng.normal(scale=0.05, size=2), rng.normal(scale=0.2, size=(2, 3)))
    eps = 1e-4
    m = mrpi_outer(a, w, eps)
    s = m.outer
    assert m.epsilon <= eps
    # robust positive invariance, exactly on the facets of S: A S (+) W inside S
    h = s.halfspaces()
    image = s.linear_map(a).minkowski_sum(w)
    assert np.all(image.support_many(h.F) <= h.g + 1e-12 * (1.0 + np.abs(h.g)))
    # inner subset F_inf subset S subset inner (+) eps B_inf, through support functions
    d = rng.normal(size=(50, 2))
    f_long = series(a, w, 4 * m.terms).support_many(d)
    assert np.all(m.inner.support_many(d) <= f_long + 1e-12)
    assert np.all(f_long <= s.support_many(d) + 1e-12)
    slack = m.inner.support_many(d) + eps * np.sum(np.abs(d), axis=1) + 1e-12
    assert np.all(s.support_many(d) <= slack)


def test_mrpi_trajectories_stay_in_s() -> None:
    rng = np.random.default_rng(7)
    a = np.array([[0.9, 0.2], [-0.1, 0.8]])
    w = Zonotope.from_segment([0.1, 1.0], -0.5, 0.6)
    s = mrpi_outer(a, w, 1e-5).outer
    h = s.halfspaces()
    e = np.tile(s.center, (50, 1))
    for _ in range(2000):
        sigma = rng.choice([-0.5, 0.6], size=50)  # the extremes push hardest
        e = e @ a.T + np.outer(sigma, [0.1, 1.0])
        assert np.all(e @ h.F.T <= h.g + 1e-9)


def test_mrpi_rejects_unstable_dynamics() -> None:
    w = Zonotope.from_box([-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="Schur"):
        mrpi_outer(np.array([[1.0, 0.1], [0.0, 1.0]]), w, 1e-3)


def test_mrpi_of_a_point_disturbance_is_its_steady_state() -> None:
    a = np.array([[0.5, 0.0], [0.0, 0.5]])
    w = Zonotope(np.array([1.0, -1.0]), np.zeros((2, 0)))
    m = mrpi_outer(a, w, 1e-6)
    np.testing.assert_allclose(m.outer.center, [2.0, -2.0])
    assert np.max(m.outer.interval_radius()) <= 1e-6


@settings(max_examples=6, deadline=None)
@given(seeds)
def test_mrpi_outer_in_three_dimensions_is_invariant_and_within_epsilon(seed: int) -> None:
    """The integral-form tube's case: a 3-state error system and a segment W through (B_d, 0).
    Invariance is checked exactly, on every facet of S (few generators: a fast A)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    a *= rng.uniform(0.3, 0.5) / float(np.max(np.abs(np.linalg.eigvals(a))))
    b = np.append(rng.normal(size=2), 0.0)
    w = Zonotope.from_segment(b, -0.5, 0.6)
    eps = 1e-3 * float(np.max(np.abs(b)))
    m = mrpi_outer(a, w, eps)
    s = m.outer
    assert m.epsilon <= eps and s.dim == 3
    h = s.halfspaces()
    image = s.linear_map(a).minkowski_sum(w)
    assert np.all(image.support_many(h.F) <= h.g + 1e-12 * (1.0 + np.abs(h.g)))
    # F_inf between the inner and outer sets, the outer within epsilon of the inner
    c_inf = np.linalg.solve(np.eye(3) - a, w.center)
    blocks, power = [], np.eye(3)
    for _ in range(4 * m.terms):
        blocks.append(power @ w.generators)
        power = power @ a
    f_long = Zonotope(c_inf, np.hstack(blocks))
    d = rng.normal(size=(60, 3))
    assert np.all(m.inner.support_many(d) <= f_long.support_many(d) + 1e-12)
    assert np.all(f_long.support_many(d) <= s.support_many(d) + 1e-12)
    slack = m.inner.support_many(d) + eps * np.sum(np.abs(d), axis=1) + 1e-12
    assert np.all(s.support_many(d) <= slack)
