"""Stiffness K and damping B of the linear-response problem for G*(omega) (docs/model.md §4).

After B. P. Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303.
Degrees of freedom ``q = (u_1 .. u_N, gamma)``: non-affine displacements of the bubbles
(``dim`` components each) and the shear strain of the cell. For one contact ``c = (i, j)`` with
separation ``r = x_j - x_i`` (minimum image, Lees–Edwards under ``tilt``), the strained and
displaced separation is linear in ``q``::

    r_c(q) = r_c + (u_j - u_i) + gamma * y_c * e_x ,     J_c = dr_c/dq = [-I (at i), +I (at j),
                                                                        a_c = y_c e_x (at gamma)]

Elastic energy (docs/model.md §1, Durian, PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
``U(d) = (f0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``, force magnitude ``f = f0 (1 - d/s)``
(> 0: repulsive, ``U'(d) = -f``), stiffness ``k = f0/s``. The Hessian of ``U(|r|)`` with respect
to the vector ``r`` is (``n = r/d``)::

    H_c = k n n^T - (f/d) (I - n n^T)

and, ``r_c(q)`` being linear, the stiffness matrix is exactly ``K = sum_c J_c^T H_c J_c``:
particle blocks ``K_ii += H, K_jj += H, K_ij = K_ji -= H``; strain column ``K_{i,gamma} -= H a``,
``K_{j,gamma} += H a``; ``K_gg = sum_c y_c^2 H_c[x, x]``. The shear stress is
``sigma_xy = (1/V) dE/dgamma = -(1/V) sum_c f_c n_x y_c``.

Damping ``B`` from a Rayleigh dissipation function with ``b = mu0``:

- ``"contact"`` (Durian's full model): ``R = (b/2) sum_c |J_c dq/dt|^2``, so
  ``B = b sum_c J_c^T J_c`` (a vector graph Laplacian, plus the strain row
  ``B_gg = b sum_c y_c^2``). The affine flow cannot be undone by non-affine motion in a periodic
  cell (pairs that cross the y boundary), so the high-frequency limit is
  ``G* -> G_inf + i omega eta_inf`` with ``eta_inf V = B_gg - B_gp B_pp^-1 B_pg > 0``.
- ``"mean_field"``: drag relative to the affine background flow, ``R = (b/2) sum_i |du_i/dt|^2``,
  so ``B_pp = b I`` and the strain row and column of ``B`` vanish: there is no viscous stress
  from the affine flow itself. Then ``G'' = omega b K_gp (K_pp^2 + omega^2 b^2)^-1 K_pg / V -> 0``
  and ``G' -> K_gg/V = G_aff`` as ``omega -> infinity``.

Rattlers are removed before assembly (:mod:`.contacts`); ``f`` and ``k`` come from the shared
pair law :func:`foamlab.engine.laws.harmonic_force_and_stiffness`. Units: lengths in box units,
``f0`` a force, ``mu0`` a drag coefficient (force per velocity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from foamlab.engine.geometry import box_volume
from foamlab.engine.laws import harmonic_force_and_stiffness

from .contacts import find_contacts, load_bearing_contacts

DAMPING_MODELS = ("contact", "mean_field")


@dataclass(frozen=True)
class ResponseMatrices:
    """K and B of the linear-response problem, split into particle (p) and strain (g) parts.

    Particle dofs are ordered ``(u_0x, u_0y[, u_0z], u_1x, ...)`` over the non-rattlers
    ``active`` (original indices), ``m = dim * len(active)`` of them.

    Fields: ``kpp``, ``bpp`` sparse CSR ``[m, m]``; ``kpg``, ``bpg`` ``[m]`` (strain columns);
    ``kgg``, ``bgg`` floats; ``component [n_active]`` connected-cluster label of each active
    bubble; ``volume`` box volume; ``stress`` ``sigma_xy = (1/V) dE/dgamma``; ``n_contacts``
    contacts among non-rattlers; ``n_rattlers``; ``damping``.
    """

    kpp: sp.csr_matrix
    kpg: np.ndarray
    kgg: float
    bpp: sp.csr_matrix
    bpg: np.ndarray
    bgg: float
    active: np.ndarray
    component: np.ndarray
    dim: int
    volume: float
    stress: float
    n_contacts: int
    n_rattlers: int
    damping: str

    @property
    def n_dofs(self) -> int:
        """Number of particle degrees of freedom ``m``."""
        return self.kpg.shape[0]

    def full_k(self) -> sp.csr_matrix:
        """The whole ``[m+1, m+1]`` stiffness matrix, strain last."""
        return _bordered(self.kpp, self.kpg, self.kgg)

    def full_b(self) -> sp.csr_matrix:
        """The whole ``[m+1, m+1]`` damping matrix, strain last."""
        return _bordered(self.bpp, self.bpg, self.bgg)

    def fixed_dofs(self) -> np.ndarray:
        """Dofs of one bubble per connected cluster (the first): fixing them removes the
        rigid translations of the clusters exactly."""
        if len(self.component) == 0:
            return np.zeros(0, dtype=np.int64)
        _, first = np.unique(self.component, return_index=True)
        return (first[:, None] * self.dim + np.arange(self.dim)[None, :]).ravel()


def _bordered(app, apg, agg):
    col = sp.csr_matrix(apg.reshape(-1, 1))
    return sp.bmat([[app, col], [col.T, sp.csr_matrix([[agg]])]], format="csr")


def _pair_blocks(i, j, blocks, m):
    """Assemble ``sum_c J^T blk_c J`` over particle dofs: ``+blk`` on (i,i), (j,j), ``-blk`` on
    (i,j), (j,i). ``i, j`` [c] active indices, ``blocks`` [c, dim, dim]."""
    dim = blocks.shape[1]
    a = np.arange(dim)
    ri = (i[:, None] * dim + a[None, :])[:, :, None]  # [c, dim, 1]
    rj = (j[:, None] * dim + a[None, :])[:, :, None]
    ci = np.swapaxes(ri, 1, 2)  # [c, 1, dim]
    cj = np.swapaxes(rj, 1, 2)
    shape = blocks.shape
    rows = np.concatenate([np.broadcast_to(r, shape).ravel() for r in (ri, rj, ri, rj)])
    cols = np.concatenate([np.broadcast_to(c, shape).ravel() for c in (ci, cj, cj, ci)])
    vals = np.concatenate([blocks.ravel(), blocks.ravel(), -blocks.ravel(), -blocks.ravel()])
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, m))


def response_matrices(
    positions, radii, box, *, f0, damping="contact", tilt=0.0, mu0=1.0, pairs=None, rij=None
) -> ResponseMatrices:
    """Build K (elastic Hessian) and B (Rayleigh damping) for ``q = (u, gamma)``; see module doc.

    ``positions [n, dim]``, ``radii [n]``, ``box [dim]``; ``tilt`` the Lees–Edwards strain;
    ``pairs [m, 2]``/``rij [m, dim]`` optional precomputed contacts (``r_ij = x_j - x_i``).
    Rattlers are removed before assembly.
    """
    if damping not in DAMPING_MODELS:
        raise ValueError(f"damping must be one of {DAMPING_MODELS}, got {damping!r}")
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n, dim = positions.shape
    if dim not in (2, 3) or len(box) != dim or radii.shape != (n,):
        raise ValueError("positions must be [n, 2|3], radii [n], box [dim]")
    if pairs is None or rij is None:
        pairs, rij = find_contacts(positions, radii, box, tilt)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    rij = np.asarray(rij, dtype=np.float64).reshape(-1, dim)
    volume = box_volume(box)

    contacts = load_bearing_contacts(pairs, rij, radii)
    i, j, rij, d = contacts.i, contacts.j, contacts.rij, contacts.d
    n_act = len(contacts.active)
    m = dim * n_act

    # Pair Hessians H_c = k n n^T - (f/d)(I - n n^T); strain lever a_c = y_c e_x.
    f, k = harmonic_force_and_stiffness(d, contacts.s, f0)
    nvec = rij / d[:, None]
    t = f / d
    eye = np.eye(dim)
    nn = nvec[:, :, None] * nvec[:, None, :]
    hess = (k + t)[:, None, None] * nn - t[:, None, None] * eye[None, :, :]
    y = rij[:, 1]

    kpp = _pair_blocks(i, j, hess, m)
    ha = hess[:, :, 0] * y[:, None]  # H a, [c, dim]
    kpg = np.zeros(m)
    a = np.arange(dim)
    np.add.at(kpg, (j[:, None] * dim + a).ravel(), ha.ravel())
    np.add.at(kpg, (i[:, None] * dim + a).ravel(), -ha.ravel())
    kgg = float(np.sum(y * ha[:, 0]))
    stress = float(-np.sum(f * nvec[:, 0] * y) / volume)

    if damping == "contact":
        bpp = _pair_blocks(i, j, np.broadcast_to(mu0 * eye, (len(i), dim, dim)), m)
        bpg = np.zeros(m)
        np.add.at(bpg, j * dim, mu0 * y)
        np.add.at(bpg, i * dim, -mu0 * y)
        bgg = float(mu0 * np.sum(y * y))
    else:
        bpp = sp.identity(m, format="csr") * mu0
        bpg = np.zeros(m)
        bgg = 0.0

    return ResponseMatrices(
        kpp=kpp,
        kpg=kpg,
        kgg=kgg,
        bpp=bpp,
        bpg=bpg,
        bgg=bgg,
        active=contacts.active,
        component=contacts.cluster_labels(),
        dim=dim,
        volume=volume,
        stress=stress,
        n_contacts=len(i),
        n_rattlers=n - n_act,
        damping=damping,
    )
