"""The one-pass kernels of the real-pole Krylov solver (engine/rheology/blockops.py) against
scipy's and numpy's products, and the Gram–Schmidt step built on them.

Sizes are chosen so that row blocks and the three-column blocking have remainders
(``m`` not a multiple of ``ROW_BLOCK``, basis widths not multiples of 3).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from foamlab.engine.rheology import blockops, realkrylov

M = 3 * blockops.ROW_BLOCK + 37


def _symmetric_pair(rng, m, same_pattern):
    a = sp.random(m, m, density=8.0 / m, random_state=rng, format="csr")
    k = (a + a.T + sp.eye(m)).tocsr()
    if same_pattern:
        b = k.copy()
        b.data = rng.standard_normal(b.nnz)
        b = (b + b.T).tocsr()
    else:
        c = sp.random(m, m, density=4.0 / m, random_state=rng, format="csr")
        b = (c + c.T + 2.0 * sp.eye(m)).tocsr()
    return k, b


@pytest.mark.parametrize("same_pattern", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_fused_products_equal_scipy(same_pattern, n):
    rng = np.random.default_rng(3)
    k, b = _symmetric_pair(rng, M, same_pattern)
    indptr, indices, kdata, bdata = realkrylov.shared_pattern(k, b)
    cap, k0 = 9, 4
    w = np.asfortranarray(rng.standard_normal((M, cap)))
    kw = np.zeros((M, cap), order="F")
    bw = np.zeros((M, cap), order="F")
    if n == 2:
        blockops.pattern_products2(indptr, indices, kdata, bdata, w, kw, bw, k0)
    else:
        blockops.pattern_products(indptr, indices, kdata, bdata, w, kw, bw, k0, n)
    q = w[:, k0:k0 + n]
    scale = np.abs(k).max() * np.abs(q).max() * 20
    assert np.max(np.abs(kw[:, k0:k0 + n] - k @ q)) < 1e-14 * scale
    assert np.max(np.abs(bw[:, k0:k0 + n] - b @ q)) < 1e-14 * scale
    # nothing outside the block is written
    assert not kw[:, :k0].any() and not kw[:, k0 + n:].any() and not bw[:, :k0].any()


@pytest.mark.parametrize("e", [1, 2, 4, 5, 7])
def test_dot_kernels_equal_numpy(e):
    rng = np.random.default_rng(e)
    cap, n = 9, 2
    w = np.asfortranarray(rng.standard_normal((M, cap)))
    kw = np.asfortranarray(rng.standard_normal((M, cap)))
    bw = np.asfortranarray(rng.standard_normal((M, cap)))
    g = np.asfortranarray(rng.standard_normal((M, 2)))
    x = np.asfortranarray(rng.standard_normal((M, n)))
    h = rng.standard_normal((e, n))
    tol = 1e-12 * M

    out = np.full((cap, n), np.nan)
    blockops.dots(w, e, x, out)
    np.testing.assert_allclose(out[:e], w[:, :e].T @ x, rtol=0, atol=tol)

    y = x.copy(order="F")
    blockops.subtract(w, e, h, y)
    np.testing.assert_allclose(y, x - w[:, :e] @ h, rtol=0, atol=tol)

    y = x.copy(order="F")
    norm2 = np.full(n, np.nan)
    blockops.subtract_then_dots(w, e, h, y, out, norm2)
    ref = x - w[:, :e] @ h
    np.testing.assert_allclose(y, ref, rtol=0, atol=tol)
    np.testing.assert_allclose(out[:e], w[:, :e].T @ ref, rtol=0, atol=tol)
    np.testing.assert_allclose(norm2, (ref**2).sum(axis=0), rtol=1e-13)

    k0 = max(e - n, 0)
    nn = e - k0
    pk, pb, pg = np.empty((e, nn)), np.empty((e, nn)), np.empty((3 * nn, 2))
    blockops.new_column_dots(w, kw, bw, g, k0, e, pk, pb, pg)
    np.testing.assert_allclose(pk, w[:, :e].T @ kw[:, k0:e], rtol=0, atol=tol)
    np.testing.assert_allclose(pb, w[:, :e].T @ bw[:, k0:e], rtol=0, atol=tol)
    three = np.hstack([w[:, k0:e], kw[:, k0:e], bw[:, k0:e]])
    np.testing.assert_allclose(pg, three.T @ g, rtol=0, atol=tol)


def _projection(rng, m=M):
    k, b = _symmetric_pair(rng, m, True)
    kg, bg = rng.standard_normal(m), rng.standard_normal(m)
    return realkrylov._Projection(k, b, kg, bg, np.logspace(-2, 1, 5))


def test_projection_matches_explicit_products():
    """After a few blocks, the projected pencil, the strain dots and the (lazily updated)
    Gram matrices equal the products formed from the basis explicitly."""
    rng = np.random.default_rng(5)
    proj = _projection(rng)
    for _ in range(4):
        q = proj.orthonormalise(rng.standard_normal((M, 2)))
        proj.add(q)
    w = proj.basis
    e = w.shape[1]
    assert e == 8
    np.testing.assert_allclose(w.T @ w, np.eye(e), atol=1e-13)
    kw, bw = proj.kmat @ w, proj.bmat @ w
    proj._update_gram()
    kr, br, gkk, gkb, gbb = (mat[:e, :e] for mat in proj._sq)
    for got, ref in ((kr, w.T @ kw), (br, w.T @ bw), (gkk, kw.T @ kw), (gkb, kw.T @ bw),
                     (gbb, bw.T @ bw)):
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    for got, ref in zip(proj._vec, (w.T @ proj.kg, w.T @ proj.bg, kw.T @ proj.kg,
                                    kw.T @ proj.bg, bw.T @ proj.kg, bw.T @ proj.bg),
                        strict=True):
        np.testing.assert_allclose(got[:e], ref, rtol=0, atol=1e-11 * np.abs(ref).max())


def test_gram_schmidt_repeats_where_needed_and_drops_dependent_columns():
    rng = np.random.default_rng(6)
    proj = _projection(rng)
    proj.add(proj.orthonormalise(rng.standard_normal((M, 2))))
    w = proj.basis.copy()
    # almost in the span: one pass leaves far more than REORTH_TOL in it, the second removes it
    near = w @ rng.standard_normal((2, 2)) + 1e-9 * rng.standard_normal((M, 2))
    q = proj.orthonormalise(near)
    assert q.shape[1] == 2
    assert np.abs(w.T @ q).max() < 1e-13
    np.testing.assert_allclose(q.T @ q, np.eye(2), atol=1e-13)
    # a column inside the span (to round-off) is dropped, the other kept and orthonormalised
    block = np.stack([w @ np.array([1.0, 2.0]), rng.standard_normal(M)], axis=1)
    q = proj.orthonormalise(block)
    assert q.shape[1] == 1
    assert np.abs(w.T @ q).max() < 1e-13


def test_local_order_permutes_the_same_reduced_blocks():
    """``reduced_blocks(..., local_order=True)``: the same free dofs, permuted (the Schur
    complement is unchanged), with a far narrower band than the placement order."""
    from foamlab.engine.rheology import response_matrices
    from foamlab.engine.rheology.pencil import reduced_blocks

    rng = np.random.default_rng(7)
    n = 500
    radii = rng.normal(1.0, 0.1, n)
    side = np.sqrt(np.pi * np.sum(radii**2) / 0.9)
    mats = response_matrices(rng.uniform(0.0, side, (n, 2)), radii, np.array([side, side]),
                             f0=1.0, damping="contact")
    kpp, kpg, bpp, bpg = reduced_blocks(mats, True)
    lkpp, lkpg, lbpp, lbpg = reduced_blocks(mats, True, local_order=True)
    assert lkpp.shape == kpp.shape
    # the same multiset of strain-column entries and the same quadratic forms
    np.testing.assert_array_equal(np.sort(lkpg), np.sort(kpg))
    assert abs(kpg @ (kpp @ kpg) - lkpg @ (lkpp @ lkpg)) < 1e-9 * abs(kpg @ (kpp @ kpg))
    assert abs(bpg @ (bpp @ bpg) - lbpg @ (lbpp @ lbpg)) < 1e-9 * abs(bpg @ (bpp @ bpg))
    w = 0.3  # the Schur complement a^T A^-1 a at one frequency, dense, in both orders
    schur = [a @ np.linalg.solve((k + 1j * w * b).toarray(), a)
             for k, b, a in ((kpp, bpp, kpg + 1j * w * bpg), (lkpp, lbpp, lkpg + 1j * w * lbpg))]
    assert abs(schur[0] - schur[1]) < 1e-10 * abs(schur[0])

    def band(a):
        a = a.tocoo()
        return int(np.abs(a.row - a.col).max())

    assert band(lkpp) < band(kpp) / 4
