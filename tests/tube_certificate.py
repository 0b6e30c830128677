"""A membership proof for the tube: coefficients that place every error of a trajectory in S.

Shared by the tube and Tube-MPC tests (a helper module, not a test file). The tube S of
``core/sets.py`` is a zonotope with thousands of generators; in three dimensions (the integral
form) its H-representation has millions of facets, so membership is shown constructively: for
each point e of a trajectory, coefficients xi with ``e = c + G_S xi`` and ``||xi||_inf <= 1``.
"""

from __future__ import annotations

import numpy as np


def certify_invariance(ax, e0_coeffs: np.ndarray, sigma: np.ndarray) -> float:
    """Run e+ = A_K e + B sigma for the disturbance sequences ``sigma`` (steps, trajectories)
    from e0 = c + G_S xi0 (``e0_coeffs`` = xi0, (trajectories, generators)) and, at every step,
    exhibit coefficients xi with ``e = c + G_S xi``: ``||xi||_inf <= 1`` proves e in S. Returns
    the largest ||xi||_inf met.

    S is stored as ``c + (1 - alpha)^-1 sum_{i<s} A_K^i [g, delta I]`` (g the centred segment
    W_c, delta the enclosure of sets.py); that structure is checked against the generators
    first, so the proof is about the set the controller uses. One step shifts the blocks
    (A_K A_K^i = A_K^(i+1)); the last block A_K^s [g, delta I] xi_(s-1) is re-expressed in
    [g, delta I] with the smallest inf-norm coefficients (exact: a 1-D piecewise-linear
    minimization over the free coefficient of g), and the new disturbance enters the first
    block with weight (1 - alpha). The error itself is propagated separately and compared with
    the certificate's point every 500 steps."""
    m = ax.mrpi
    s_terms, alpha, delta = m.terms, m.alpha, m.inflation
    n = ax.error_dim
    a = ax.A_K
    g = m.outer.generators[:, 0] * (1.0 - alpha)
    blocks_g, blocks_d, power = [], [], np.eye(n)
    for _ in range(s_terms):
        blocks_g.append(power @ g)
        blocks_d.append(delta * power)
        power = power @ a
    g_s = np.hstack([np.column_stack(blocks_g), *blocks_d]) / (1.0 - alpha)
    np.testing.assert_allclose(g_s, m.outer.generators, rtol=1e-9, atol=1e-15)
    last = power @ np.column_stack([g, delta * np.eye(n)])  # A_K^s [g, delta I]
    n_traj = e0_coeffs.shape[0]

    def to_blocks(flat: np.ndarray) -> np.ndarray:
        out = np.empty((n_traj, s_terms, 1 + n))
        out[:, :, 0] = flat[:, :s_terms]
        out[:, :, 1:] = flat[:, s_terms:].reshape(n_traj, s_terms, n)
        return out

    def to_flat(blocks: np.ndarray) -> np.ndarray:
        return np.concatenate([blocks[:, :, 0], blocks[:, :, 1:].reshape(n_traj, -1)], axis=1)

    # a ring buffer of blocks: slot (head + i) % s holds block i
    xi = to_blocks(e0_coeffs)
    head = 0
    c = m.outer.center
    e = c + e0_coeffs @ m.outer.generators.T
    b = unit_input(ax)
    w_c = ax.W.center
    # ||eta(t)||_inf for eta(t) = (t, (v - g t) / delta) is max_k |slope_k t + off_k|; its
    # minimum over t lies where one line crosses zero or two lines cross (+-)
    slopes = np.concatenate([[1.0], -g / delta])
    idx = np.arange(n + 1)
    kk, qq = np.meshgrid(idx, idx, indexing="ij")
    upper = kk < qq
    kk, qq = np.concatenate([kk[upper]] * 2), np.concatenate([qq[upper]] * 2)
    sg = np.repeat([1.0, -1.0], kk.size // 2)
    den = slopes[kk] - sg * slopes[qq]
    ok = den != 0.0
    kk, qq, sg, den = kk[ok], qq[ok], sg[ok], den[ok]
    single = idx[slopes != 0.0]
    worst = float(np.max(np.abs(xi)))
    rows = np.arange(n_traj)
    for step in range(sigma.shape[0]):
        w = np.outer(sigma[step], b)
        e = e @ a.T + w
        tail = (head - 1) % s_terms
        v = xi[:, tail, :] @ last.T
        offs = np.column_stack([np.zeros(n_traj), v / delta])
        t = np.hstack([-offs[:, single] / slopes[single], -(offs[:, kk] - sg * offs[:, qq]) / den])
        vals = np.max(np.abs(slopes * t[:, :, None] + offs[:, None, :]), axis=2)
        best = t[rows, np.argmin(vals, axis=1)]
        head = tail  # the old last block's slot becomes block 0
        xi[:, head, 0] = best + (1.0 - alpha) * ((w - w_c) @ g) / (g @ g)
        xi[:, head, 1:] = (v - np.outer(best, g)) / delta
        worst = max(worst, float(np.max(np.abs(xi[:, head, :]))))
        if step % 500 == 0 or step == sigma.shape[0] - 1:
            ordered = np.roll(xi, -head, axis=1)
            np.testing.assert_allclose(c + to_flat(ordered) @ m.outer.generators.T, e, atol=1e-12)
    return worst


def unit_input(ax) -> np.ndarray:
    """The direction (B_d, 0) (or B_d) through which sigma enters the error state."""
    b = np.zeros(ax.error_dim)
    b[:2] = ax.model.B.reshape(2)
    return b


def disturbance_sequences(
    rng: np.random.Generator, lo: float, hi: float, n_steps: int, n_traj: int
) -> np.ndarray:
    """(steps, trajectories): uniform, bang-bang extremes, slowly switching extremes."""
    switch = rng.integers(20, 200, size=n_traj)
    steps = np.arange(n_steps)[:, None]
    uniform = rng.uniform(lo, hi, size=(n_steps, n_traj))
    bang = np.where(rng.random((n_steps, n_traj)) < 0.5, lo, hi)
    slow = np.where((steps // switch) % 2 == 0, lo, hi)
    kind = np.arange(n_traj) % 3
    return np.where(kind == 0, uniform, np.where(kind == 1, bang, slow))
