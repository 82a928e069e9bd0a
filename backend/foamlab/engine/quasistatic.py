"""Quasistatic coarsening: the epsilon -> 0 limit of a gas stage (docs/engine.md, docs/model.md §3).

In the limit of slow gas exchange the bubbles sit at mechanical equilibrium at every instant:
positions are slaved to the radii, ``x = x*(V)`` (a local minimum of the elastic energy at
frozen radii, the one reached continuously from the previous state), and only the volumes
evolve, ``dV/dt = f_V(x*(V), V)``, with the film fluxes evaluated at that equilibrium.

:class:`Quasistatic` integrates that ODE with the same adaptive second-order scheme as
:class:`~foamlab.engine.integrators.PC2` (AB2 predictor, trapezoidal corrector, step factor
``0.9 (tol/err)^(1/3)`` in [0.2, 2]; the error is the root mean square over bubbles of
``|R_p - R_c|`` in units of ``<R_in>``, where pc2 takes the largest);
each stage of the step re-equilibrates the positions (:class:`Equilibrium`: the minimum the
overdamped flow at frozen radii reaches from the previous equilibrium: Newton continuation,
else the flow itself) before the fluxes are evaluated:

1. predict ``V_p`` (AB2), equilibrate ``x_p`` at ``R(V_p)`` starting from ``x_n``, evaluate
   ``f_p = f_V(x_p, V_p)``;
2. correct ``V_c = V_n + h/2 (f_n + f_p)``, equilibrate ``x_c`` at ``R(V_c)`` starting from
   ``x_p``; the error is ``rms |R(V_p) - R(V_c)| / <R_in>``;
3. accept ``(x_c, V_c)`` (its rates ``f_n+1`` evaluated at that equilibrium) or reject and shrink.

What makes the right-hand side non-smooth is handled by step control:

- contacts opening and closing make ``f_V`` non-smooth in V (a film flux grows like the square
  root of the overlap: infinite slope at a contact's birth): the embedded error estimate sees
  the kink and shrinks the step over it; its norm, the root mean square over bubbles, keeps
  one bubble's birth from holding the whole foam's step (the largest error would);
- a rearrangement (the minimum the foam sits in disappears: an avalanche) moves bubbles far
  in one equilibration. A step whose equilibrium moves any bubble by more than ``jump``
  ``<R_in>``, or whose equilibrations follow the flow for more than ``avalanche_steps`` steps,
  is rejected and shrunk (factor 1/4) until it is shorter than ``dt_star_event`` (t*): the
  avalanche is then taken, whatever the error estimate says (it measures the rates' jump),
  located in t* to within that resolution; above it the flow stops once it has taken
  ``avalanche_steps`` steps (the step is rejected anyway); a smaller rearrangement is
  accepted where the error estimate allows (it bounds the jump's misplacement in t*); the
  estimate is then first order in h, so a step that followed the flow and is rejected on it
  is retried at ``max(0.2, 0.9 tol/err)`` of its size (not the cube-root factor), and the
  steps up to its end are capped at that size (``event_caps``);
- an equilibration that does not reach ``ftol`` within ``max_relax_steps`` gradient-flow
  steps rejects the step (shrunk by 1/4);
- removals: a step that takes a bubble below the removal volume is landed on the crossing
  exactly as pc2 does (the trapezoid's quadratic in V); after the removal the state is
  re-equilibrated at once (:meth:`Quasistatic.settle`), so every state a run reports in such
  a stage is at equilibrium.

The clock: a quasistatic stage advances ``t`` by ``dt*/epsilon`` (the scene's
``physics.epsilon``), so ``t* = epsilon (t - t_gas)`` keeps holding; ``t`` is then the
mechanical time an explicit run at that epsilon would have reached, not time that elapsed in
the mechanics (which is infinitely fast here).
"""

from __future__ import annotations

import math
import os

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

from .dynamics import StageDynamics
from .effects.elastic import elastic_forces
from .errors import StateOutOfRange, StepSizeFloor
from .geometry import radii_from_volumes, volume_prefactor
from .integrators import PC2, Integrator, _first_crossing, ab2_predict, trapezoid_correct_volumes
from .minimize import _max_norm
from .neighbors import PairList, _image_pairs, max_shift, pair_geometry
from .rheology.direct import SymmetricFactor, pardiso_available
from .sparse_cholesky import CholeskyPattern
from .state import State

#: the effects a quasistatic stage may list: elastic forces (relaxed to equilibrium) and gas
#: exchange (integrated in t*); at least one gas effect
QUASISTATIC_EFFECTS = frozenset({"elastic", "gas_film", "gas_bulk"})
QUASISTATIC_GAS = frozenset({"gas_film", "gas_bulk"})


def quasistatic_refusal(effects) -> str | None:
    """Why a stage with these effects cannot run quasistatically, or None if it can."""
    other = [e for e in effects if e not in QUASISTATIC_EFFECTS]
    if other:
        return (f"the stage lists {', '.join(other)}, which drive the foam in mechanical time "
                "and keep their explicit meaning; quasistatic accepts only elastic with "
                "gas_film and/or gas_bulk")
    if not any(e in QUASISTATIC_GAS for e in effects):
        return ("the stage exchanges no gas, so there is no coarsening age to advance; "
                "quasistatic needs gas_film or gas_bulk (with or without elastic)")
    return None


@njit(cache=True, inline="always")
def _pair_block(r, q, dq, sq, f0, kab):
    """The D x D stiffness block of touching pair ``q`` (distance ``dq``, contact distance
    ``sq``) into ``kab``: normal stiffness along n, tension term across it."""
    k = f0 / sq
    t = -k * (sq - dq) / dq
    dim = kab.shape[0]
    for a in range(dim):
        na = r[q, a] / dq
        for b in range(dim):
            nb = r[q, b] / dq
            kab[a, b] = k * na * nb + t * ((1.0 if a == b else 0.0) - na * nb)


@njit(cache=True)
def _hessian_csc(r, d, s, pi, pj, n, f0, shift):
    """(The reference assembly, full CSC on the touching pairs only; the integrator uses
    :func:`_hessian_values` on the fixed pattern.) The Hessian of the harmonic elastic
    energy over touching listed pairs (pair law of
    docs/model.md §1: ``U = F0 (s - d)^2 / (2 s)``, so ``U'' = F0/s`` along the normal and
    ``U'/d = -F0 (s - d) / (s d)`` across it), plus ``shift`` on the diagonal, as CSC arrays
    ``(data, indices, indptr)`` written directly (per bubble: its own block, then one block per
    touching pair; a pair listed twice through two images gives duplicate rows, summed by the
    factorisation's canonical format)."""
    dim = r.shape[1]
    npair = pi.shape[0]
    deg = np.zeros(n, np.int64)
    for q in range(npair):
        if d[q] < s[q] and d[q] > 1e-14 * s[q]:
            deg[pi[q]] += 1
            deg[pj[q]] += 1
    indptr = np.zeros(n * dim + 1, np.int32)
    for i in range(n):
        for a in range(dim):
            indptr[i * dim + a + 1] = indptr[i * dim + a] + dim * (1 + deg[i])
    nnz = indptr[n * dim]
    indices = np.empty(nnz, np.int32)
    data = np.zeros(nnz)
    for i in range(n):
        for a in range(dim):
            start = indptr[i * dim + a]
            for b in range(dim):
                indices[start + b] = i * dim + b
            data[start + a] += shift
    slot = np.ones(n, np.int64)
    kab = np.empty((dim, dim))
    for q in range(npair):
        dq = d[q]
        sq = s[q]
        if dq >= sq or dq <= 1e-14 * sq:
            continue
        _pair_block(r, q, dq, sq, f0, kab)
        i = pi[q]
        j = pj[q]
        ki = slot[i]
        kj = slot[j]
        slot[i] += 1
        slot[j] += 1
        for a in range(dim):
            si = indptr[i * dim + a]
            sj = indptr[j * dim + a]
            for b in range(dim):
                v = kab[b, a]
                data[si + b] += v
                indices[si + dim * ki + b] = j * dim + b
                data[si + dim * ki + b] = -v
                data[sj + b] += v
                indices[sj + dim * kj + b] = i * dim + b
                data[sj + dim * kj + b] = -v
    return data, indices, indptr



def hessian_pattern(pi, pj, n: int, dim: int):
    """The superset pattern of the Hessian on a pair list: the upper triangle (CSR, sorted)
    of every bubble's diagonal block and of one block per listed pair (a pair listed through
    two images, or twice, shares one block; a bubble paired with its own image adds nothing:
    its energy does not depend on its position). Returns ``(indptr, indices, rank)``, rank
    the position of each pair's block among its lower bubble's blocks (-1 for self pairs)."""
    pi = np.asarray(pi, np.int64)
    pj = np.asarray(pj, np.int64)
    lo, hi = np.minimum(pi, pj), np.maximum(pi, pj)
    keys = lo * n + hi
    real = lo != hi
    uniq = np.unique(keys[real])
    rank = np.full(pi.shape[0], -1, np.int64)
    brow = uniq // n
    first = np.searchsorted(brow, np.arange(n))
    if real.any():
        rank[real] = np.searchsorted(uniq, keys[real]) - first[lo[real]]
    nb = np.bincount(brow, minlength=n).astype(np.int64)
    indptr, indices = _pattern_arrays(uniq % n, nb, n, dim)
    return indptr, indices, rank


@njit(cache=True)
def _pattern_arrays(cols, nb, n, dim):
    indptr = np.zeros(n * dim + 1, np.int32)
    for i in range(n):
        for a in range(dim):
            indptr[i * dim + a + 1] = indptr[i * dim + a] + (dim - a) + dim * nb[i]
    indices = np.empty(indptr[n * dim], np.int32)
    k0 = 0
    for i in range(n):
        for a in range(dim):
            p = indptr[i * dim + a]
            for b in range(a, dim):
                indices[p] = i * dim + b
                p += 1
            for k in range(nb[i]):
                for b in range(dim):
                    indices[p] = cols[k0 + k] * dim + b
                    p += 1
        k0 += nb[i]
    return indptr, indices


@njit(cache=True)
def _hessian_values(r, d, s, pi, pj, rank, indptr, n, f0, shift):
    """The Hessian of :func:`_hessian_csc` (plus ``shift`` on the diagonal) as values on the
    pattern of :func:`hessian_pattern` (zeros where a listed pair does not touch)."""
    dim = r.shape[1]
    data = np.zeros(indptr[n * dim])
    for i in range(n * dim):
        data[indptr[i]] = shift
    kab = np.empty((dim, dim))
    for q in range(pi.shape[0]):
        dq = d[q]
        sq = s[q]
        if dq >= sq or dq <= 1e-14 * sq or rank[q] < 0:
            continue
        _pair_block(r, q, dq, sq, f0, kab)
        i = pi[q]
        j = pj[q]
        lo = min(i, j)
        for a in range(dim):
            pl = indptr[lo * dim + a]
            pi_ = indptr[i * dim + a]
            pj_ = indptr[j * dim + a]
            for b in range(a, dim):
                data[pi_ + b - a] += kab[a, b]
                data[pj_ + b - a] += kab[a, b]
            off = pl + (dim - a) + dim * rank[q]
            for b in range(dim):
                data[off + b] -= kab[a, b]
    return data


@njit(cache=True)
def _local_hessian(r, d, s, pi, pj, loc, m, f0, shift):
    """The dense Hessian block of the ``m`` active bubbles (``loc[i]`` the local index of
    bubble i, -1 for a bubble held fixed), plus ``shift`` on the diagonal: the rows and columns
    of :func:`_hessian_values`'s matrix that belong to active bubbles (a pair between an active
    and a fixed bubble adds its block to the active bubble's diagonal only)."""
    dim = r.shape[1]
    md = m * dim
    h = np.zeros((md, md))
    for k in range(md):
        h[k, k] = shift
    kab = np.empty((dim, dim))
    for q in range(pi.shape[0]):
        dq = d[q]
        sq = s[q]
        i = pi[q]
        j = pj[q]
        if dq >= sq or dq <= 1e-14 * sq or i == j:
            continue
        li = loc[i]
        lj = loc[j]
        if li < 0 and lj < 0:
            continue
        _pair_block(r, q, dq, sq, f0, kab)
        for a in range(dim):
            for b in range(dim):
                v = kab[a, b]
                if li >= 0:
                    h[li * dim + a, li * dim + b] += v
                if lj >= 0:
                    h[lj * dim + a, lj * dim + b] += v
                if li >= 0 and lj >= 0:
                    h[li * dim + a, lj * dim + b] -= v
                    h[lj * dim + a, li * dim + b] -= v
    return h


@njit(cache=True)
def _block_curvature(r, d, s, pi, pj, n, f0):
    """Per bubble, the lowest eigenvalue of its own D x D Hessian block (its neighbours held
    fixed): negative where the bubble alone is unstable (e.g. squeezed between two contacts)."""
    dim = r.shape[1]
    blocks = np.zeros((n, dim, dim))
    kab = np.empty((dim, dim))
    for q in range(pi.shape[0]):
        dq = d[q]
        sq = s[q]
        i = pi[q]
        j = pj[q]
        if dq >= sq or dq <= 1e-14 * sq or i == j:
            continue
        _pair_block(r, q, dq, sq, f0, kab)
        for a in range(dim):
            for b in range(dim):
                blocks[i, a, b] += kab[a, b]
                blocks[j, a, b] += kab[a, b]
    out = np.empty(n)
    for i in range(n):
        out[i] = np.linalg.eigvalsh(blocks[i])[0]
    return out


#: the gradient flows an equilibration may follow where Newton continuation gives up
FLOWS = ("explicit", "implicit")


@njit(cache=True)
def _euler_chunk(x, rad, pi, pj, m, box, tilt, f0, c, nmax, slack, r, d, s, f, touch):
    """Up to ``nmax`` explicit Euler steps of the gradient flow ``dx/dtau = F(x)`` at frozen
    radii (the overdamped dynamics with ``tau = t / mu0``), in place. Each step is
    ``c / L`` with ``L = max_i 2 sum_j (k_ij + |t_ij|)`` over bubble i's contacts (normal
    stiffness ``k = F0/s`` and tension term ``t = -k (s - d)/d`` of the pair's Hessian block):
    a Gershgorin bound on the Hessian's largest eigenvalue, so ``c < 2`` is stable. Stops
    before a step that would take a bubble further than ``slack`` from where the chunk began
    (the pair list's validity). ``touch`` [p] holds which pairs touch on entry and is updated;
    returns ``(steps taken, contacts born or lost on the way, pseudo-time travelled)``.
    On return ``f`` holds the forces at the last state the steps started from (not the
    final one)."""
    n, dim = x.shape
    x0 = x.copy()
    lam = np.empty(n)
    flips = 0
    tau = 0.0
    slack2 = slack * slack
    img = _image_pairs(m)
    for step in range(nmax):
        pair_geometry(x, rad, pi, pj, m, box, tilt, r, d, s, img)
        f[:] = 0.0
        elastic_forces(r, d, s, pi, pj, f0, f)
        lam[:] = 0.0
        for q in range(pi.shape[0]):
            dq = d[q]
            sq = s[q]
            t = dq < sq
            if t != touch[q]:
                flips += 1
                touch[q] = t
            if t and dq > 1e-14 * sq:
                k = f0 / sq
                v = k + k * (sq - dq) / dq
                lam[pi[q]] += v
                lam[pj[q]] += v
        big = 0.0
        for i in range(n):
            if lam[i] > big:
                big = lam[i]
        if big <= 0.0:
            return step, flips, tau
        h = c / (2.0 * big)
        for i in range(n):
            acc = 0.0
            for a in range(dim):
                y = x[i, a] + h * f[i, a] - x0[i, a]
                acc += y * y
            if acc > slack2:
                return step, flips, tau
        for i in range(n):
            for a in range(dim):
                x[i, a] += h * f[i, a]
        tau += h
    return nmax, flips, tau


#: environment variable choosing the Hessian factorisation: ``auto`` (PARDISO where the mkl
#: package is installed, else the native sparse Cholesky), ``pardiso``, ``native``, ``scipy``
#: (SuperLU)
BACKEND_VAR = "FOAMLAB_QS_BACKEND"
FACTOR_BACKENDS = ("pardiso", "native", "scipy")


def factor_backend(requested: str | None = None) -> str:
    """The quasistatic Hessian's factorisation backend (``$FOAMLAB_QS_BACKEND``)."""
    name = (requested or os.environ.get(BACKEND_VAR, "") or "auto").strip().lower()
    if name == "auto":
        return "pardiso" if pardiso_available() else "native"
    if name not in FACTOR_BACKENDS or (name == "pardiso" and not pardiso_available()):
        raise ValueError(f"{BACKEND_VAR} must be 'auto', 'native', 'scipy' or (with the mkl "
                         f"package) 'pardiso', got {name!r}")
    return name


def _new_factor(indptr, indices, backend):
    m = indptr.shape[0] - 1
    if backend == "native":
        return CholeskyPattern(indptr, indices, m)
    return SymmetricFactor(indptr, indices, m, backend)


@njit(cache=True)
def _rms_difference(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += (a[i] - b[i]) ** 2
    return math.sqrt(acc / a.shape[0])


class _LUSolve:
    """A kept SuperLU factor (of a saddle held by symmetry) behind ``solve``."""

    def __init__(self, lu):
        self.lu = lu

    def solve(self, rhs):
        return self.lu.solve(np.ascontiguousarray(rhs))

    def close(self):
        pass


class Equilibrium:
    """Mechanical equilibrium at frozen radii on the run's shared pair list: the minimum the
    overdamped elastic dynamics reaches from the positions given (relaxed in place, not
    wrapped), to ``max |F_i| < ftol F0``.

    The epsilon -> 0 limit of overdamped coarsening is the gradient flow of the elastic energy
    at frozen radii, started from the previous equilibrium. Where the minimum has moved a
    little (the usual case) that flow ends in the nearest minimum, which Newton continuation
    finds (:meth:`_newton`: a handful of iterations from the previous equilibrium, the kept
    factorisation reused). Where it has disappeared (a rearrangement), Newton's answer is not
    the flow's, and the flow itself is followed (:meth:`_flow`): linearly implicit Euler in
    pseudo-time ``tau`` (``(H + I/tau) dx = F``, L-stable, so the stiff contact modes relax as
    they do in the flow), each step moving no bubble further than ``flow_step`` ``<R_in>``,
    ``tau`` growing while the steps stay short: near the minimum it becomes Newton. With
    ``local_hops`` > 0 the flow is first followed on the bubbles near the cause only, then
    certified by Newton on the whole foam (:meth:`_local_relax`)."""

    def __init__(self, pairs: PairList, f0: float, r_in: float, *, ftol: float,
                 max_steps: int, newton_steps: int = 8, reach: float = 0.2,
                 flow_step: float = 0.05, reuse_steps: int = 4, reuse_shift: float = 4.0,
                 flow: str = "implicit", polish_force: float = 1e-3, chunk: int = 50,
                 euler_factor: float = 1.0, local_hops: int = 0):
        self.pairs = pairs
        self.f0 = float(f0)
        self.ftol = float(ftol)
        self.max_steps = int(max_steps)
        self.sigma = self.f0 / r_in  # sigma0: the contact stiffness scale
        self.total_steps = 0  # gradient-flow steps over the run (statistics)
        self.calls = 0
        self.newton_steps = int(newton_steps)
        self.newton_total = 0  # Newton iterations taken over the run
        # weaker negative curvature than ``marginal``: a marginal minimum. Every matrix
        # factored is ``H + (reg + shift) I`` with ``reg = marginal`` (also what holds rattlers
        # and zero modes), and "positive definite" is its Cholesky factorisation succeeding:
        # no eigenvalue of H below ``-marginal``
        self.marginal = 1e-6 * self.sigma
        self.reg = self.marginal
        self.newton_cap = 0.1 * r_in  # Newton steps are scaled to move no bubble further
        self.reach = float(reach) * r_in  # Newton may not move a bubble further than this
        self.flow_dx = float(flow_step) * r_in
        self.reuse_steps = int(reuse_steps)
        self.reuse_shift = float(reuse_shift)
        self.backend = factor_backend()  # PARDISO where available, else the native Cholesky
        self._pat = None  # the Hessian's pattern on the current pair list
        self._kept = None  # the kept factorisation of the Hessian (its solve), its values
        self._kept_data = None
        self._kept_pat = None  # (indptr, indices) of the kept factorisation's pattern
        self._spares = []  # factorisation objects on the current pattern, free for reuse
        self.analyses = 0  # symbolic analyses (pattern changes)
        self._sig = None  # the contact set the kept factorisation was made on
        self._curvature = None  # the most negative pivot Newton met (the flow's first shift)
        self.factorizations = 0
        self.flows = 0  # equilibrations that followed the gradient flow
        if flow not in FLOWS:
            raise ValueError(f"flow must be one of {FLOWS}, got {flow!r}")
        self.flow = flow
        self.polish_force = float(polish_force)  # explicit flow: try Newton below this (F0)
        self.chunk = int(chunk)  # explicit Euler steps per flow step
        self.euler_factor = float(euler_factor)  # explicit step: this / Gershgorin bound
        self.explicit_steps = 0  # explicit Euler steps over the run (statistics)
        # local relaxation (:meth:`_local_relax`): the implicit flow on the bubbles near the
        # rearrangement (seeds and ``local_hops`` contact hops around them), the others held
        # fixed, then one global Newton polish; 0: the flow of the whole foam
        self.local_hops = int(local_hops)
        self.local_flows = 0  # equilibrations relaxed locally, then polished (statistics)
        self.local_fallbacks = 0  # of which the polish failed: the global flow decided
        self.local_grows = 0  # active sets grown during a local flow
        self._mode = None  # the soft mode met by the last bracket (:meth:`_soft_mode`)
        self._free = None  # the bubbles that touch nothing (:meth:`_free_of`)
        self._gave_up = ""  # why the last Newton continuation gave up (:meth:`_newton`)

    def _forces(self, x, rad, box, tilt, f):
        pl = self.pairs
        pl.ensure(x, rad, box, tilt)
        r, d, s = pl.geometry(x, rad, box, tilt)
        f[:] = 0.0
        energy = elastic_forces(r, d, s, pl.pi, pl.pj, self.f0, f)
        return _max_norm(f) / self.f0, energy, (r, d, s)

    def _pattern(self, n, dim):
        """The Hessian's superset pattern on the current pair list (:func:`hessian_pattern`),
        built when the list was rebuilt or a bubble removed."""
        pl = self.pairs
        p = self._pat
        if p is None or p[0] is not pl.pi or p[1] is not pl.pj or p[2] != n:
            indptr, indices, rank = hessian_pattern(pl.pi, pl.pj, n, dim)
            self._pat = (pl.pi, pl.pj, n, indptr, indices, rank)
            for fac in self._spares:
                fac.close()
            self._spares = []
            self.analyses += 1
        return self._pat

    def _matrix(self, x, r, d, s, shift):
        """Upper-triangle values of ``H + (reg + shift) I`` on :meth:`_pattern`."""
        n, dim = x.shape
        pl = self.pairs
        pat = self._pattern(n, dim)
        return _hessian_values(r, d, s, pl.pi, pl.pj, pat[5], pat[3], n, self.f0,
                               self.reg + shift)

    def _try_factor(self, data):
        """Factor values ``data`` (on the current pattern); ``(factor, positive definite)``."""
        pat = self._pat
        fac = self._spares.pop() if self._spares else None
        if fac is None:
            fac = _new_factor(pat[3], pat[4], self.backend)
            fac.tag = pat  # the pattern it was analysed on
        self.factorizations += 1
        return fac, fac.factor(data)

    #: factorisation objects kept for reuse on the current pattern (:meth:`_release`)
    SPARES = 2

    def _release(self, fac) -> None:
        """Hand a factorisation object back (kept as a spare if it is on the current
        pattern: up to :attr:`SPARES`, since dropping the kept factor and refactoring, as
        Newton does on a changed contact set, would otherwise close one object and analyse
        the pattern again for the next; a factorisation depends on the pattern and the values
        only, so a reused object gives the bits of a new one)."""
        if fac is None or fac is self._kept:
            return
        pat = self._pat
        if (len(self._spares) < self.SPARES and pat is not None
                and getattr(fac, "tag", None) is pat):
            self._spares.append(fac)
        else:
            fac.close()

    def _keep(self, fac, data, sig) -> None:
        old = self._kept
        self._kept, self._kept_data = fac, data
        self._kept_pat = (self._pat[3], self._pat[4])
        self._sig = sig
        if old is not fac:
            self._release(old)

    def _drop_kept(self) -> None:
        old = self._kept
        self._kept = self._kept_data = self._kept_pat = None
        self._release(old)

    def _superlu(self, data):
        """SuperLU with diagonal pivots of the matrix with values ``data`` (current pattern),
        for the inertia's detail where Cholesky failed: the most negative pivot and a
        direction of negative curvature (:meth:`_negative_direction`); None if singular."""
        pat = self._pat
        m = pat[3].shape[0] - 1
        up = sp.csr_matrix((data, pat[4], pat[3]), shape=(m, m))
        low = up.T.tocsr()
        low.setdiag(0.0)
        try:
            return spla.splu((up + low).tocsc(), permc_spec="MMD_AT_PLUS_A",
                             diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        except RuntimeError:  # singular factor
            return None

    #: shifts (sigma0) tried by :meth:`_bracket`, each 4x the last
    BRACKET = tuple(2.5e-4 * 4.0 ** k for k in range(5)) + (0.25,)

    def _bracket(self, data) -> float:
        """The most negative curvature of the matrix with values ``data`` (not positive
        definite), to within a factor of 4, as the flow's first shift needs it: the first
        shift ``b`` of :attr:`BRACKET` for which ``data + b sigma0 I`` factors by Cholesky
        puts it in ``(b/4, b]``; returns ``-b/2``, or ``-0.25 sigma0`` beyond the last
        (the flow's first shift, 4x that capped at sigma0, is then sigma0 as from the exact
        curvature). Below ``2.5e-4 sigma0`` the flow starts at its smallest shift anyway.
        Costs one Cholesky factorisation per shift tried (mostly one: most curvatures met
        are small), where SuperLU's inertia cost ~5."""
        diag = self._pat[3][:-1]
        for b in self.BRACKET:
            shifted = data.copy()
            shifted[diag] += b * self.sigma
            fac, ok = self._try_factor(shifted)
            if ok and self.local_hops:
                self._mode = self._soft_mode(fac)
            self._release(fac)
            if ok:
                return -0.5 * b * self.sigma
        return -0.25 * self.sigma

    #: inverse iterations of :meth:`_soft_mode`
    MODE_ITERATIONS = 8

    def _soft_mode(self, fac):
        """Where the most negative curvature lives: a few inverse iterations with the
        bracket's factor of ``H + b I`` (``b`` just above that curvature's size, so its mode
        dominates), from a fixed start vector (the run stays deterministic), the zero modes
        projected out at each (the translations of the whole foam, the bubbles that touch
        nothing: they would spread the vector over the foam). The local flow's seeds
        (:meth:`_local_relax`)."""
        m = self._pat[3].shape[0] - 1
        free = self._free
        v = np.cos(np.arange(m) * 2.399963229728653 + 0.5)
        for _ in range(self.MODE_ITERATIONS):
            v = np.asarray(fac.solve(v), dtype=np.float64).reshape(-1)
            if free is not None and m % free.shape[0] == 0:
                w = v.reshape(free.shape[0], -1)
                w[free] = 0.0
                w -= w.mean(axis=0)
                w[free] = 0.0
            big = float(np.abs(v).max()) if v.size else 0.0
            if not (big > 0.0 and math.isfinite(big)):
                return None
            v /= big
        return v

    def _free_of(self, d, s, n: int) -> None:
        """Which bubbles touch nothing (for :meth:`_soft_mode`)."""
        if not self.local_hops:
            return
        pl = self.pairs
        touch = (d < s) & (pl.pi != pl.pj)
        deg = np.bincount(pl.pi[touch], minlength=n) + np.bincount(pl.pj[touch], minlength=n)
        self._free = deg == 0

    def _factor(self, x, r, d, s, f, inertia: bool = False) -> int:
        """Factor the Hessian at ``x`` (kept for later equilibrations); 1 if positive definite,
        -1 if not (not a minimum: left to the flow; the most negative curvature is bracketed
        for the flow's first shift, :meth:`_bracket`). With ``inertia``, where Cholesky fails
        SuperLU reads the inertia instead: 1 also where the Hessian is indefinite only along
        directions the force ``f`` has no component on (a saddle held by symmetry), 0 if
        singular."""
        data = self._matrix(x, r, d, s, 0.0)
        fac, ok = self._try_factor(data)
        if ok:
            self._keep(fac, data, self._signature(d, s))
            return 1
        self._release(fac)
        self._drop_kept()
        if not inertia:
            self._free_of(d, s, x.shape[0])
            self._curvature = self._bracket(data)
            return -1
        lu = self._superlu(data)
        if lu is None:
            return 0
        if np.array_equal(lu.perm_r, lu.perm_c) and self._negative_direction(lu, f) is None:
            self._keep(_LUSolve(lu), data, self._signature(d, s))
            return 1
        self._curvature = float(lu.U.diagonal().min()) - self.reg
        if self.local_hops:
            self._free_of(d, s, x.shape[0])
            self._bracket(data)  # where the negative curvature lives (the local flow's seeds)
        return -1

    def _signature(self, d, s):
        """The contact set: the touching listed pairs (i, j, image)."""
        pl = self.pairs
        touch = d < s
        return np.concatenate([pl.pi[touch].astype(np.int64), pl.pj[touch].astype(np.int64),
                               pl.m[touch].reshape(-1).astype(np.int64)])

    def _same_contacts(self, d, s) -> bool:
        return self._sig is not None and np.array_equal(self._sig, self._signature(d, s))

    def _negative_direction(self, lu, f):
        """A direction of negative curvature from the factor of an indefinite Hessian
        ``P H P^T = L D L^T`` (U = D L^T): ``z = L^-T e_k`` for the most negative pivot
        ``D_kk`` has ``z^T L D L^T z = D_kk < 0``, scaled to move no bubble more than a fifth
        of ``flow_dx``, its sign the one that lowers the energy to first order. None where
        the force has no component along it (exactly: a saddle held by symmetry, which the
        overdamped flow does not leave either)."""
        u = lu.U.tocsr()
        dg = u.diagonal()
        k = int(np.argmin(dg))
        e = np.zeros(dg.shape[0])
        e[k] = dg[k]
        z = spla.spsolve_triangular(u, e, lower=False)
        w = np.empty_like(z)
        w[lu.perm_c] = z  # Pr H Pc = L U with Pr = Pc^T
        w = w.reshape(f.shape)
        big = float(np.abs(w).max())
        if not (big > 0.0 and math.isfinite(big)):
            return None
        w *= 0.2 * self.flow_dx / big
        slope = float(np.vdot(w, f))
        if slope == 0.0:
            return None  # no force along it (a saddle by symmetry): the flow stays there
        return w if slope > 0.0 else -w

    def _newton(self, x, rad, box, tilt, refresh=False) -> tuple[bool, float, float]:
        """Newton continuation: iterations on the sparse Hessian (regularised by ``1e-9
        sigma0`` for rattlers and zero modes), each step scaled to move no bubble more than
        ``newton_cap`` and halved (up to 12 times) until it passes an Armijo test on the
        energy; returns ``(converged, max force / F0, energy)``. It gives up (for the flow)
        where the Hessian is not positive definite, no descent step is found, or a bubble
        would move further than ``reach`` from where it started.

        The factorisation is kept and reused by later equilibrations (the Hessian changes
        little from one step to the next: a chord iteration, whose first step from the
        previous equilibrium is the tangent predictor ``dx = H^-1 (dF/dR) dR``), and
        refactored at the current point when the kept one fails to give a descent step or to
        divide the largest force by 3. With ``refresh`` (the polish after a local relaxation,
        :meth:`_local_relax`) the first factorisation is not kept as a chord either: it is
        refactored where the contacts changed or the force fell less than 3x. Why it gave up
        is left in ``_gave_up`` ("indefinite", "saddle", "reach", "descent", "iterations")."""
        n, dim = x.shape
        f = np.zeros_like(x)
        fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
        x0 = x.copy()
        x_old = np.empty_like(x)
        fresh = False
        self._gave_up = ""
        # the last equilibrium was a saddle held by symmetry (kept as SuperLU's factor): its
        # factorisations read the inertia too, so that Newton continues along the saddle, as
        # the flow would, while the force has no component along its negative curvature (else
        # the flow's linear convergence, its shift held above that curvature). That is read
        # here, at the start: the kept factor is not used as a chord, and the first iteration
        # refactors (a symmetry broken since, however slightly, is left to the flow; Newton
        # would restore it)
        held = isinstance(self._kept, _LUSolve)
        if held:
            self._drop_kept()
        for _ in range(self.newton_steps + 1):
            if fmax < self.ftol:
                if self._same_contacts(d, s) and not (held and not fresh):
                    return True, fmax, energy
                # converged on a factor made on another contact set (a contact opened or
                # closed since): is this still a minimum (a bubble left with two contacts is
                # a saddle)? Or at the start, on a held saddle: is it still held?
                if self._factor(x, r, d, s, f, inertia=True) <= 0:
                    self._gave_up = "saddle"
                    return False, fmax, energy
                return True, fmax, energy
            if _ == self.newton_steps:
                self._gave_up = "iterations"
                break
            if (self._kept is None or self._kept_pat[0].shape[0] != n * dim + 1
                    or ((not fresh or refresh) and not self._same_contacts(d, s))):
                # no factor, or one made on another contact set: a contact born since has no
                # stiffness in it, and its force would be answered by the regularisation
                # alone (a step of F / 1e-6 sigma0, capped at newton_cap, that throws the
                # pair apart instead of leaving it touching at zero force, as the flow does)
                self._drop_kept()
                if self._factor(x, r, d, s, f, inertia=held) <= 0:
                    self._gave_up = "indefinite"
                    break
                fresh = True
            dx = self._kept.solve(f.reshape(-1)).reshape(n, dim)
            big = float(np.abs(dx).max()) if dx.size else 0.0
            slope = float(np.vdot(dx, f))  # -dE/dalpha at alpha = 0
            if not (math.isfinite(big) and slope > 0.0):
                if fresh:
                    self._gave_up = "descent"
                    break  # not a descent direction: leave it to the flow
                self._drop_kept()  # the kept factor is stale: refactor here
                continue
            alpha = min(1.0, self.newton_cap / big) if big > 0.0 else 1.0
            x_old[:] = x
            self.newton_total += 1
            e_ok = energy + 1e-13 * abs(energy)
            for _ in range(12 if fresh else 1):
                x[:] = x_old + alpha * dx
                fmax_new, energy_new, (r, d, s) = self._forces(x, rad, box, tilt, f)
                # Armijo on the energy, or (where energy differences are round-off) a lower
                # largest force at no higher energy
                if energy_new <= energy - 1e-4 * alpha * slope or (
                        fmax_new < fmax and energy_new <= e_ok):
                    break
                alpha *= 0.5
            else:
                x[:] = x_old
                fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                if fresh:
                    self._gave_up = "descent"
                    break
                self._drop_kept()
                continue
            if float(np.abs(x - x0).max()) > self.reach:
                self._gave_up = "reach"
                break  # moving far: a rearrangement, whose outcome the flow decides
            if (not fresh or refresh) and not fmax_new < fmax / 3.0:
                self._drop_kept()  # slow chord convergence: refactor at the next iteration
            fmax, energy = fmax_new, energy_new
        return fmax < self.ftol, fmax, energy

    def _flow(self, x, rad, box, tilt, budget=None) -> tuple[bool, int, float, float]:
        """Follow the gradient flow ``dx/dtau = F(x)`` at frozen radii from ``x`` to a minimum
        by linearly implicit Euler, ``(H + I/tau) dx = F``: a step is retaken with 4x the
        shift ``1/tau`` if the shifted matrix is not positive definite, if it would move a
        bubble further than ``flow_dx`` or if it raises the energy; after an accepted step the
        shift is halved (quartered after a step below a quarter of ``flow_dx``). Returns
        ``(converged, steps, max force / F0, energy)``."""
        n, dim = x.shape
        f = np.zeros_like(x)
        # the first shift: 4x the negative curvature Newton met (a small rearrangement is
        # then taken in few steps), else sigma0 (about the contact stiffness)
        c = self._curvature
        shift = self.sigma if c is None else min(self.sigma, max(-4.0 * c, 1e-3 * self.sigma))
        self._curvature = None
        self.flows += 1
        steps = 0
        fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
        final = None  # the factorisation at the minimum, and its values
        cur = None  # [factorisation of H + shift I, its shift, steps taken on it]
        done = False
        limit = self.max_steps if budget is None else min(self.max_steps, int(budget))
        while steps < limit:
            steps += 1
            if fmax < self.ftol:
                # stationary: a minimum if the Hessian is positive definite, else a saddle
                # (e.g. a bubble left between two contacts) that the flow leaves along a
                # direction of negative curvature
                if cur is not None:
                    self._release(cur[0])
                    cur = None
                data = self._matrix(x, r, d, s, 0.0)
                fac, ok = self._try_factor(data)
                if ok:
                    final = (fac, data)
                    done = True
                    break
                self._release(fac)
                lu = self._superlu(data)
                if lu is None or not np.array_equal(lu.perm_r, lu.perm_c):
                    done = True  # singular, or no inertia to read: taken as a minimum
                    if lu is not None:
                        final = (_LUSolve(lu), data)
                    break
                w = self._negative_direction(lu, f)
                if w is None:
                    done = True  # a saddle held by symmetry: kept as SuperLU's factor
                    final = (_LUSolve(lu), data)
                    break
                x += w
                fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                shift = max(shift, 1e-3 * self.sigma)
                continue
            # a frozen matrix: the last factorisation serves while its shift is at most
            # ``reuse_shift`` times the one wanted now (a shorter, safe step) and it has
            # served fewer than ``reuse_steps`` steps (a linearly implicit step with a lagged
            # Jacobian); any failure on it refactors at the current point first
            reused = (cur is not None and shift <= cur[1] <= self.reuse_shift * shift
                      and cur[2] < self.reuse_steps)
            if not reused:
                if cur is not None:
                    self._release(cur[0])
                    cur = None
                data = self._matrix(x, r, d, s, shift)
                fac, ok = self._try_factor(data)
                if not ok:
                    self._release(fac)
                    shift = 4.0 * shift + self.sigma * 1e-6
                    continue
                cur = [fac, shift, 0]
            dx = cur[0].solve(f.reshape(-1)).reshape(n, dim)
            big = float(np.abs(dx).max()) if dx.size else 0.0
            if not math.isfinite(big) or big > self.flow_dx:
                if reused:
                    cur[2] = self.reuse_steps  # refactor here
                    continue
                # too long a step: the step shrinks about as 1/shift
                grow = 2.0 * big / self.flow_dx if math.isfinite(big) else 4.0
                shift = min(max(grow, 2.0), 16.0) * shift + self.sigma * 1e-6
                continue
            x_old = x.copy()
            x += dx
            fmax_new, energy_new, (r2, d2, s2) = self._forces(x, rad, box, tilt, f)
            if energy_new > energy + 1e-13 * abs(energy) and not fmax_new < fmax:
                x[:] = x_old
                fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                if reused:
                    cur[2] = self.reuse_steps
                    continue
                shift = 4.0 * shift + self.sigma * 1e-6
                continue
            cur[2] += 1
            # switched evolution relaxation: the shift follows the largest force down (the
            # flow's step grows as it settles; Newton's quadratic convergence at the end)
            ratio = fmax_new / fmax if fmax > 0.0 else 0.0
            fmax, energy, (r, d, s) = fmax_new, energy_new, (r2, d2, s2)
            # and, while the steps stay short of flow_dx, in proportion to their length (the
            # step scales as 1/shift while the shift dominates the curvature), but not so far
            # that the next step would be predicted beyond flow_dx
            cut = min(ratio, 2.0 * big / self.flow_dx)
            shift *= min(1.0, max(cut, 1.25 * big / self.flow_dx, 1e-3))
            if shift < 1e-12 * self.sigma:
                shift = 0.0
        if cur is not None:
            self._release(cur[0])
        if done and final is not None:
            self._keep(final[0], final[1], self._signature(d, s))  # the Hessian at the minimum
        else:
            self._drop_kept()
        self.total_steps += steps
        return done and fmax < self.ftol, steps, fmax, energy

    def _slack(self, x, rad, box, tilt) -> float:
        """How far any bubble may still move before the pair list may miss a contact (its
        validity test, :meth:`PairList.is_valid`, at an unchanged box), less a margin;
        the list is rebuilt here when that is short."""
        pl = self.pairs
        pl.ensure(x, rad, box, tilt)
        for _ in range(2):
            same_box = (pl._x_ref is not None and pl._x_ref.shape == x.shape
                        and tilt == pl._tilt_ref and np.array_equal(box, pl._box_ref))
            if same_box:
                slack = 0.45 * pl.skin - max_shift(x, pl._x_ref, rad, pl._rad_ref)
                if slack > 0.1 * pl.skin:
                    return slack
            pl.build(x, rad, box, tilt)
        return 0.0

    def _explicit_flow(self, x, rad, box, tilt, budget=None) -> tuple[bool, int, float, float]:
        """Follow the gradient flow ``dx/dtau = F(x)`` at frozen radii explicitly (the
        overdamped dynamics itself: :func:`_euler_chunk`, O(N) per step on the pair list,
        no factorisation) in flow steps of ``chunk`` Euler steps each, until a flow step
        opens or closes no contact and ends with the largest force below ``polish_force``
        F0; then Newton (:meth:`_newton`) polishes to ``ftol`` (the soft modes, slow in the
        explicit flow). A polish that gives up (the Hessian is not positive definite there,
        or it would move a bubble further than ``reach``: the flow is still on its way) is
        dropped, and the flow goes on, the next polish waiting for a force 4x lower. After
        ``budget`` (else ``max_relax_steps``) flow steps it stops unconverged. Returns
        ``(converged, flow steps, max force / F0, energy)``."""
        f = np.zeros_like(x)
        self._curvature = None
        self.flows += 1
        pl = self.pairs
        box = np.asarray(box, dtype=np.float64)
        fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
        touch = d < s
        # the list whose pairs ``touch`` follows: a rebuild (the list's version) renumbers
        # the pairs even where their count stays the same
        listed = pl.version
        limit = self.max_steps if budget is None else min(self.max_steps, int(budget))
        steps = 0
        done = False
        while steps < limit:
            steps += 1
            slack = self._slack(x, rad, box, tilt)
            if pl.version != listed:  # the list was rebuilt
                r, d, s = pl.geometry(x, rad, box, tilt)
                touch = d < s
                listed = pl.version
            taken, flips, _ = _euler_chunk(x, rad, pl.pi, pl.pj, pl.m, box, float(tilt),
                                           self.f0, self.euler_factor, self.chunk, slack,
                                           r, d, s, f, touch)
            self.explicit_steps += taken
            fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
            if pl.version == listed:
                flips += int(np.count_nonzero(touch != (d < s)))
            touch = d < s
            listed = pl.version
            if fmax < self.ftol or (flips == 0 and taken == self.chunk
                                    and fmax < self.polish_force):
                x_try = x.copy()
                ok, fm, en = self._newton(x_try, rad, box, tilt)
                if ok:
                    x[:] = x_try
                    fmax, energy = fm, en
                    done = True
                    break
                self._drop_kept()
                # not a minimum nearby (a saddle: the flow leaves it along a soft direction
                # of negative curvature, slow explicitly): the implicit flow from here
                self.total_steps += steps
                self.flows -= 1
                ok, more, fmax, energy = self._flow(x, rad, box, tilt, limit - steps)
                return ok, steps + more, fmax, energy
        self.total_steps += steps
        return done, steps, fmax, energy

    # -- local relaxation --------------------------------------------------------------
    #: seeds of the active set: bubbles whose net force exceeds this fraction of the largest,
    #: or that Newton's failed attempt moved by more than this fraction of its largest move,
    #: or whose share of the soft mode (:meth:`_soft_mode`) exceeds this fraction of its
    #: largest
    SEED_FRACTION = 0.25
    #: after a polish that met negative curvature again, the mode's share that joins the set
    REGROW_FRACTION = 0.05
    #: a bubble outside the active set whose net force changed by more than this (F0) since
    #: the local flow began joins it, with its contact neighbours
    GROW_FORCE = 5e-3
    #: the active set may hold at most this many bubbles and this fraction of the foam (a
    #: larger one is left to the global flow)
    LOCAL_CAP = 200
    LOCAL_FRACTION = 0.6
    #: local flows and polishes tried, the set grown by the polish's soft mode between them,
    #: before the global flow decides
    LOCAL_ROUNDS = 3
    #: where the local relaxation gives up, the flow of the whole foam starts from the
    #: equilibration's start (as without it), not from where the local rounds stopped
    FALLBACK_FROM_START = True
    #: relax saddles locally (else only the polish of a slow Newton continuation)
    LOCAL_SADDLES = True

    def _hops(self, mask, d, s, hops: int):
        """``mask`` widened by ``hops`` rings of the contact graph (touching listed pairs)."""
        pl = self.pairs
        touch = (d < s) & (pl.pi != pl.pj)
        a = pl.pi[touch]
        b = pl.pj[touch]
        out = mask.copy()
        for _ in range(hops):
            new = out.copy()
            new[b[out[a]]] = True
            new[a[out[b]]] = True
            out = new
        return out

    def _cap(self, n: int) -> int:
        return max(1, min(self.LOCAL_CAP, int(self.LOCAL_FRACTION * n)))

    def _local_relax(self, x, x0, rad, box, tilt, budget, moved):
        """Relax where Newton continuation gave up (``x`` where it stopped, ``x0`` where it
        began, ``moved`` how far it moved each bubble) without the flow of the whole foam:
        rounds of the implicit flow of :meth:`_flow` restricted to an active set of bubbles
        (:meth:`_local_flow`: the others held fixed, their forces on active bubbles
        included), each followed by a Newton polish of the whole foam (:meth:`_newton`,
        refactored at every iteration that does not divide the largest force by 3), which
        must reach ``ftol`` everywhere (and a positive definite Hessian).

        - Newton stopped on negative curvature (a saddle, the usual case: a contact born or
          lost): the seeds are the bubbles that carry the soft mode (:meth:`_soft_mode`), the
          set is the seeds and ``local_hops`` rings of contact neighbours, and the local flow
          starts where Newton stopped (the smooth response to the radii's change is relaxed
          there; the flow of the whole foam relaxes it first too, the stiff modes being
          fast). A polish that meets negative curvature again adds its mode's seeds (with
          their hops) and another round follows from where it stopped, up to
          ``LOCAL_ROUNDS``.
        - Newton ran out of iterations without meeting negative curvature (chord steps
          converging slowly after a contact changed): the polish alone, from where it stopped.
        - Newton would have moved a bubble further than ``reach``: the seeds are the bubbles
          carrying a large share of the largest force or of its move, from ``x0``.

        Returns what :meth:`relax` returns, or None where the flow of the whole foam must
        decide (the set outgrew its cap, the local flow did not converge, or the polish gave
        up without negative curvature)."""
        n = x.shape[0]
        f = np.zeros_like(x)
        active = np.zeros(n, dtype=bool)
        if self._gave_up == "reach":
            x[:] = x0
            fmax, _, (r, d, s) = self._forces(x, rad, box, tilt, f)
            fn = np.sqrt((f * f).sum(axis=1)) / self.f0
            seeds = (fn > self.SEED_FRACTION * fmax) | (
                moved > self.SEED_FRACTION * float(moved.max()))
            active = self._hops(seeds, d, s, self.local_hops)
            if int(active.sum()) > self._cap(n):
                return None
        elif self._gave_up not in ("indefinite", "saddle", "iterations") or (
                not self.LOCAL_SADDLES and self._gave_up != "iterations"):
            return None
        steps = 0
        for k in range(self.LOCAL_ROUNDS):
            if self._mode is not None and self._mode.shape[0] == x.size:
                f[:] = 0.0
                _, _, (r, d, s) = self._forces(x, rad, box, tilt, f)
                pl = self.pairs
                w = np.sqrt((self._mode.reshape(x.shape) ** 2).sum(axis=1))
                seeds = w > (self.SEED_FRACTION if k == 0 else self.REGROW_FRACTION) * float(
                    w.max())
                # and the bubbles unstable on their own (their block of the Hessian)
                seeds |= _block_curvature(r, d, s, pl.pi, pl.pj, n, self.f0) < -self.marginal
                grown = active | self._hops(seeds, d, s, self.local_hops)
                if active.any() and np.array_equal(grown, active):
                    # the polish met negative curvature within the set: the mode reaches
                    # beyond it (the fixed bubbles stiffen it); another ring
                    grown = self._hops(active, d, s, 1)
                if int(grown.sum()) > self._cap(n):
                    if k == 0:
                        return None  # too large from the start: the flow of the whole foam
                    break
                self.local_grows += int(active.any())
                active = grown
            if k == 0:
                self.local_flows += 1
            self._mode = None
            if active.any():
                f[:] = 0.0
                self._forces(x, rad, box, tilt, f)
                left = None if budget is None else max(int(budget) - steps, 1)
                ok, more, fmax, energy, exhausted = self._local_flow(x, rad, box, tilt, active,
                                                                     f, left)
                steps += more
                if not ok:
                    if exhausted and budget is not None:
                        return False, steps, fmax, energy  # rejected anyway (an avalanche)
                    break
            ok, fmax, energy = self._newton(x, rad, box, tilt, refresh=True)
            if ok:
                return True, steps, fmax, energy
            self._drop_kept()
            if self._mode is None:
                break  # no negative curvature to follow: the flow of the whole foam decides
        self.local_fallbacks += 1
        return None

    def _local_factor(self, r, d, s, loc, m, shift):
        """A solve with ``H_AA + (reg + shift) I`` on the ``m`` active bubbles (dense
        Cholesky of :func:`_local_hessian`), or None where it is not positive definite."""
        pl = self.pairs
        hm = _local_hessian(r, d, s, pl.pi, pl.pj, loc, m, self.f0, self.reg + shift)
        try:
            cho = sla.cho_factor(hm, lower=True, check_finite=False)
        except sla.LinAlgError:
            return None
        return lambda rhs: sla.cho_solve(cho, rhs, check_finite=False)

    def _local_flow(self, x, rad, box, tilt, active, f_start, budget=None):
        """The implicit gradient flow of :meth:`_flow` on the active bubbles only (``active``,
        a mask, grown in place): ``(H_AA + I/tau) dx_A = F_A`` with the dense block of the
        active rows and columns (:func:`_local_hessian`, Cholesky), the other bubbles fixed;
        at a stationary point of the active set the block's spectrum tells a minimum from a
        saddle, left along its softest eigenvector. A fixed bubble whose net force has
        changed by more than ``GROW_FORCE`` F0 from ``f_start`` (the flow has reached it)
        joins the set with its contact neighbours. Returns ``(converged, steps, largest active
        force / F0, energy, steps exhausted)``."""
        n, dim = x.shape
        pl = self.pairs
        f = np.zeros_like(x)
        c = self._curvature
        shift = self.sigma if c is None else min(self.sigma, max(-4.0 * c, 1e-3 * self.sigma))
        self._curvature = None
        self.flows += 1
        cap = self._cap(n)
        steps = 0
        _, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
        idx = np.flatnonzero(active)
        loc = np.full(n, -1, np.int64)
        loc[idx] = np.arange(idx.size)
        fmax = _max_norm(f[idx]) / self.f0
        cur = None  # [Cholesky of H_AA + shift I, its shift, steps taken on it]
        done = False
        limit = self.max_steps if budget is None else min(self.max_steps, int(budget))
        while steps < limit:
            steps += 1
            m = idx.size
            if fmax < self.ftol:
                hm = _local_hessian(r, d, s, pl.pi, pl.pj, loc, m, self.f0, self.reg)
                try:
                    sla.cho_factor(hm, lower=True, check_finite=False)
                    done = True  # positive definite: a minimum of the active set
                    break
                except sla.LinAlgError:
                    pass
                lam, vec = np.linalg.eigh(hm)
                if lam.size == 0 or lam[0] > 0.0:
                    done = True
                    break
                w = vec[:, 0].reshape(m, dim)
                big = float(np.abs(w).max())
                slope = float(np.vdot(w, f[idx]))
                if not big > 0.0 or slope == 0.0:
                    done = True  # a saddle held by symmetry: the flow stays there too
                    break
                w *= (0.2 * self.flow_dx / big) * (1.0 if slope > 0.0 else -1.0)
                x[idx] += w
                _, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                fmax = _max_norm(f[idx]) / self.f0
                shift = max(shift, 1e-3 * self.sigma)
                cur = None
                continue
            reused = (cur is not None and shift <= cur[1] <= self.reuse_shift * shift
                      and cur[2] < self.reuse_steps)
            if not reused:
                cur = None
                solve = self._local_factor(r, d, s, loc, m, shift)
                if solve is None:
                    shift = 4.0 * shift + self.sigma * 1e-6
                    continue
                cur = [solve, shift, 0]
            dx = cur[0](f[idx].reshape(-1)).reshape(m, dim)
            big = float(np.abs(dx).max()) if dx.size else 0.0
            if not math.isfinite(big) or big > self.flow_dx:
                if reused:
                    cur[2] = self.reuse_steps
                    continue
                grow = 2.0 * big / self.flow_dx if math.isfinite(big) else 4.0
                shift = min(max(grow, 2.0), 16.0) * shift + self.sigma * 1e-6
                continue
            x_old = x[idx].copy()
            x[idx] += dx
            _, energy_new, (r2, d2, s2) = self._forces(x, rad, box, tilt, f)
            fmax_new = _max_norm(f[idx]) / self.f0
            if energy_new > energy + 1e-13 * abs(energy) and not fmax_new < fmax:
                x[idx] = x_old
                _, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                fmax = _max_norm(f[idx]) / self.f0
                if reused:
                    cur[2] = self.reuse_steps
                    continue
                shift = 4.0 * shift + self.sigma * 1e-6
                continue
            cur[2] += 1
            ratio = fmax_new / fmax if fmax > 0.0 else 0.0
            energy, (r, d, s) = energy_new, (r2, d2, s2)
            fmax = fmax_new
            cut = min(ratio, 2.0 * big / self.flow_dx)
            shift *= min(1.0, max(cut, 1.25 * big / self.flow_dx, 1e-3))
            if shift < 1e-12 * self.sigma:
                shift = 0.0
            # has the flow reached a fixed bubble? (its force changed: it would move too)
            reached = ~active & ((((f - f_start) ** 2).sum(axis=1))
                                 > (self.GROW_FORCE * self.f0) ** 2)
            if reached.any():
                active |= self._hops(reached, d, s, 1)
                self.local_grows += 1
                idx = np.flatnonzero(active)
                if idx.size > cap:
                    break
                loc[:] = -1
                loc[idx] = np.arange(idx.size)
                fmax = _max_norm(f[idx]) / self.f0
                cur = None
        self.total_steps += steps
        return done and fmax < self.ftol, steps, fmax, energy, steps >= limit

    def state_dict(self) -> dict:
        """The kept factorisation's matrix (upper-triangle values and pattern; refactored on
        load: the factorisations are deterministic)."""
        counts = {"eq_counts": np.array([self.factorizations, self.flows, self.analyses,
                                         self.explicit_steps, self.local_flows,
                                         self.local_fallbacks, self.local_grows])}
        if self._kept is None:
            return counts
        indptr, indices = self._kept_pat
        out = {**counts, "eq_u_data": self._kept_data, "eq_u_indices": indices,
               "eq_u_indptr": indptr}
        if self._sig is not None:
            out["eq_contacts"] = self._sig
        return out

    def load_state_dict(self, d: dict) -> None:
        self._drop_kept()
        self._sig = None
        self._curvature = None
        if "eq_u_data" in d:
            indptr = np.array(d["eq_u_indptr"], dtype=np.int32)
            indices = np.array(d["eq_u_indices"], dtype=np.int32)
            data = np.array(d["eq_u_data"], dtype=np.float64)
            fac = _new_factor(indptr, indices, self.backend)
            if fac.factor(data):
                self._kept = fac
            else:  # a saddle held by symmetry, kept as SuperLU's factor
                fac.close()
                self._kept = _LUSolve(spla.splu(
                    SymmetricFactor(indptr, indices, indptr.shape[0] - 1, "scipy").full(data),
                    permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True}))
            self._kept_data, self._kept_pat = data, (indptr, indices)
            self._sig = np.array(d["eq_contacts"]) if "eq_contacts" in d else None
        if "eq_counts" in d:
            c = d["eq_counts"]
            self.factorizations, self.flows = int(c[0]), int(c[1])
            self.analyses = int(c[2]) if len(c) > 2 else 0
            self.explicit_steps = int(c[3]) if len(c) > 3 else 0
            if len(c) > 6:
                self.local_flows, self.local_fallbacks = int(c[4]), int(c[5])
                self.local_grows = int(c[6])

    def relax(self, x, rad, box, tilt, budget=None) -> tuple[bool, int, float, float]:
        """Relax ``x`` in place; returns ``(converged, gradient-flow steps, max force / F0,
        energy)``: Newton continuation first (:meth:`_newton`); if it gives up, the gradient
        flow from the starting positions (:meth:`_flow`), for at most ``budget`` steps if
        given (a step that would be rejected beyond them stops there). Raises
        :class:`StateOutOfRange` if the positions leave what the pair list holds."""
        box = np.asarray(box, dtype=np.float64)
        self.calls += 1
        if self.newton_steps:
            x0 = x.copy()
            self._mode = None
            ok, fmax, energy = self._newton(x, rad, box, tilt)
            if ok:
                return True, 0, fmax, energy
            if self.local_hops and self.flow == "implicit":
                curvature = self._curvature
                moved = np.sqrt(((x - x0) ** 2).sum(axis=1))  # where Newton's attempt went
                self._drop_kept()
                out = self._local_relax(x, x0, rad, box, tilt, budget, moved)
                self._mode = None
                if out is not None:
                    return out
                self._curvature = curvature
                if not self.FALLBACK_FROM_START:
                    self._drop_kept()
                    return self._flow(x, rad, box, tilt, budget)
            x[:] = x0  # the flow of the whole foam from the same start
            self._drop_kept()
        if self.flow == "explicit":
            return self._explicit_flow(x, rad, box, tilt, budget)
        return self._flow(x, rad, box, tilt, budget)


class Quasistatic(Integrator):
    """Adaptive AB2/trapezoid integration of the volumes with the positions held at
    mechanical equilibrium (module docstring). Steps in mechanical time ``h = dt*/epsilon``."""

    method = "quasistatic"

    def __init__(self, r_in: float, *, pairs: PairList, f0: float, epsilon: float, cfg):
        super().__init__(r_in)
        eps = float(epsilon)
        self.eps = eps
        self.tol = float(cfg.tol)
        self.h = float(cfg.dt_star_initial) / eps
        self.h_prev = 0.0
        self.dt_min = float(cfg.dt_star_min) / eps
        self.dt_max = float(cfg.dt_star_max) / eps
        self.h_event = float(cfg.dt_star_event) / eps
        self.jump = float(cfg.jump) * r_in
        self.avalanche = int(cfg.avalanche_steps)
        self._flow_used = 0
        self._event_taken = False  # the last attempt took a rearrangement at dt_star_event
        # rearrangements ahead: a step that followed the flow was rejected for its error;
        # until the clock passes that step's end, steps are capped at the size its retry
        # had: [(end, cap)] in mechanical time, one per such rejection still ahead
        self.event_caps = []
        self.ftol = float(cfg.ftol)
        self.f0 = float(f0)
        self.eq = Equilibrium(pairs, f0, r_in, ftol=cfg.ftol, max_steps=cfg.max_relax_steps,
                              newton_steps=cfg.newton_steps, reach=cfg.jump,
                              flow_step=cfg.flow_step,
                              **{k: getattr(cfg, k2) for k, k2 in
                                 (("flow", "flow"), ("polish_force", "polish_force"),
                                  ("chunk", "flow_chunk"), ("local_hops", "local_hops"))
                                 if hasattr(cfg, k2)})
        self.fv_prev = None
        self.fmax = 0.0  # largest net force / F0 of the current state
        self.events = 0  # accepted steps that took a rearrangement (a jump beyond `jump`)

    # -- history -----------------------------------------------------------------------
    def reset(self) -> None:
        super().reset()
        self.fv_prev = None
        self.event_caps = []

    def _reorder_history(self, perm: np.ndarray | None) -> None:
        if perm is None:
            self.fv_prev = None
        elif self.fv_prev is not None:
            self.fv_prev = self.fv_prev[perm]

    _prepare = PC2._prepare  # the same predictor–corrector work arrays

    # -- equilibrium ---------------------------------------------------------------------
    def _equilibrate(self, dyn: StageDynamics, x, rad, box, tilt, h) -> bool:
        """Equilibrate for a step of size ``h``: above ``dt_star_event`` a step whose flows
        exceed ``avalanche_steps`` is rejected anyway ("jump"), so the flow stops there
        instead of following the avalanche to its end."""
        if not dyn.moves_positions:
            return True
        budget = max(self.avalanche + 1 - self._flow_used, 1) if h > self.h_event else None
        ok, steps, _, _ = self.eq.relax(x, rad, box, tilt, budget)
        self._flow_used += steps
        return ok

    def _failed(self, h) -> str:
        return "jump" if self._flow_used > self.avalanche and h > self.h_event else "relax"

    def _ensure_current(self, dyn: StageDynamics, state: State) -> None:
        """At the start of a history (stage start, after a removal): equilibrate the current
        state at its radii, then its rates."""
        if self.fx is not None and self.fx.shape == state.x.shape:
            return
        self.reset()
        self.fx = np.zeros_like(state.x)
        self.fv = np.zeros_like(state.vol)
        self._prepare(state)
        if dyn.moves_positions:
            ok, steps, fmax, _ = self.eq.relax(state.x, state.rad, state.box, state.tilt)
            if not ok:
                raise StepSizeFloor(
                    f"quasistatic: the state at t*-clock t={state.t:.6g} did not reach "
                    f"equilibrium (largest force {fmax:.3g} F0 > ftol "
                    f"{self.ftol:g}) within integrator.quasistatic.max_relax_steps = "
                    f"{self.eq.max_steps}; raise it or loosen integrator.quasistatic.ftol")
        self._refresh(dyn, state)

    def settle(self, dyn: StageDynamics, state: State) -> None:
        """After a removal: forget the history and re-equilibrate now."""
        self.reset()
        self._ensure_current(dyn, state)

    def _refresh(self, dyn: StageDynamics, state: State) -> None:
        super()._refresh(dyn, state)
        self.fmax = _max_norm(self.fx) * dyn.mu0 / self.f0 if dyn.moves_positions else 0.0

    # -- a step --------------------------------------------------------------------------
    def _attempt(self, dyn: StageDynamics, state: State, h: float) -> tuple[float, str]:
        """Predict, equilibrate, correct, equilibrate a step of size ``h`` into the work
        arrays; returns ``(error in <R_in>, why)``; ``why`` is "" or what failed
        ("negative", "relax", "jump")."""
        vol, x = state.vol, state.x
        xp, vp, rp, xc, vc, rc = self._xp, self._vp, self._rp, self._xc, self._vc, self._rc
        self._event_taken = False
        if self.fv_prev is not None:
            r = h / self.h_prev
            a, b = 1.0 + 0.5 * r, -0.5 * r
            fvo = self.fv_prev
        else:
            a, b, fvo = 1.0, 0.0, self.fv
        ab2_predict(vol, self.fv, fvo, h * a, h * b, vp)
        if vp.size and not float(vp.min()) >= 0.0:
            return math.inf, "negative"
        radii_from_volumes(vp, state.dim, rp)
        xp[:] = x
        self._flow_used = 0
        try:
            if not self._equilibrate(dyn, xp, rp, state.box, state.tilt, h):
                return math.inf, self._failed(h)
            dyn.evaluate(state.t + h, xp, rp, state.box, state.tilt, self._fxp, self._fvp)
        except StateOutOfRange:
            return math.inf, "relax"
        if self._flow_used > self.avalanche and h > self.h_event:
            return math.inf, "jump"  # the predictor already followed a rearrangement
        vmin, err = trapezoid_correct_volumes(vol, self.fv, self._fvp, 0.5 * h, rp, vc, rc,
                                              state.dim)
        if vmin < 0.0:
            return math.inf, "negative"
        # the error norm: root mean square over bubbles of |R_p - R_c| / <R_in> (pc2's is the
        # largest one; a contact birth, where one bubble's film flux starts with an infinite
        # slope, would then hold the whole foam's step near 1e-4 t*)
        if rp.size:
            err = _rms_difference(rp, rc) / self.r_in
        else:
            err /= self.r_in
        if math.isnan(err):
            return math.inf, "relax"
        # a rearrangement at a step of at most dt_star_event is taken whatever the error: the
        # estimate then measures the rates' jump, located to within that step by design
        self._event_taken = (dyn.moves_positions and h <= self.h_event
                             and self._flow_used > self.avalanche)
        if err > self.tol and not self._event_taken:
            return err, ""  # rejected anyway: spare the corrector's equilibration
        xc[:] = xp
        try:
            if not self._equilibrate(dyn, xc, rc, state.box, state.tilt, h):
                return math.inf, self._failed(h)
        except StateOutOfRange:
            return math.inf, "relax"
        if dyn.moves_positions and h > self.h_event:
            # a rearrangement: a bubble moved far, or the equilibrations had to follow a
            # rearrangement (the gradient flow, after Newton continuation gave up)
            if (self._flow_used > self.avalanche
                    or float(np.sqrt(((xc - x) ** 2).sum(axis=1)).max()) > self.jump):
                return err, "jump"
        elif dyn.moves_positions:
            self._event_taken = self._flow_used > self.avalanche
        return err, ""

    def _land(self, dyn, state, h, err, v_rm):
        """As :meth:`PC2._land`: retake an accepted step that takes a bubble below ``v_rm``
        so that it ends on the crossing."""
        vol, vc = state.vol, self._vc
        if not vc.size or float(vc.min()) >= v_rm:
            return h, err, None
        theta, idx = _first_crossing(vol, vc, self.fv, self._fvp, h, v_rm, True)
        if not idx.size:
            return h, err, None
        ids = state.ids[idx].copy()
        if theta >= 1.0 - 1e-12:
            return h, err, ids
        bufs = (self._xc, self._vc, self._rc, self._fxp, self._fvp)
        keep = [a.copy() for a in bufs]
        h_land = max(h * theta, 1e-12 * h)
        err_land, why = self._attempt(dyn, state, h_land)
        if err_land <= self.tol and not why:
            return h_land, err_land, ids
        self.stats.rejected += 1
        for dst, src in zip(bufs, keep, strict=True):
            dst[:] = src
        return h, err, None

    def step(self, dyn: StageDynamics, state: State, t_limit: float = math.inf,
             r_remove: float = 0.0) -> float:
        """Advance one accepted step (landed on ``t_limit`` or a removal crossing, as pc2);
        returns its size in mechanical-time units (``dt*/epsilon``)."""
        self._ensure_current(dyn, state)
        self.landed = None
        self.event_caps = [c for c in self.event_caps if state.t < c[0]]
        while True:
            h = min(self.h, self.dt_max)
            for _, cap in self.event_caps:
                h = min(h, cap)
            clipped = False
            if state.t + h >= t_limit:
                h = t_limit - state.t
                clipped = True
            if not clipped and state.t + h == state.t:
                raise StepSizeFloor(
                    f"quasistatic step {h * self.eps:g} (t*) is below the resolution of the "
                    f"clock at t={state.t:.6g}: the run would not advance")
            err, why = self._attempt(dyn, state, h)
            if (err <= self.tol or self._event_taken) and not why:
                break
            self.stats.rejected += 1
            if why in ("relax", "jump", "negative"):
                factor = 0.25
            elif self._flow_used:
                # the equilibration followed the flow (a rearrangement inside the step): the
                # rates jump there, and the estimate is first order in h (h/2 times the jump),
                # not third: shrink in proportion, not by the cube root (which took 3-5
                # retries, each following the rearrangement again)
                factor = max(0.2, 0.9 * self.tol / err)
                # and the steps that follow, up to this one's end, are capped at that size
                # (one of them will cross the rearrangement; growing from a shorter step
                # that stopped before it would cross it too long and be rejected again)
                self.event_caps.append((state.t + h, h * factor))
            else:
                factor = max(0.2, 0.9 * (self.tol / err) ** (1 / 3))
            self.h = h * factor
            if why == "jump":  # the event is taken at a step of dt_star_event
                self.h = min(self.h, self.h_event * (1.0 - 1e-12))
            if self.h < self.dt_min:
                what = {"relax": "the equilibration failed (the gradient flow did not "
                                 "reach ftol within integrator.quasistatic.max_relax_steps)",
                        "negative": "a volume would turn negative",
                        "": f"error {err:.3g} > tol {self.tol:g}"}.get(why, why)
                raise StepSizeFloor(
                    f"quasistatic step fell below dt_star_min="
                    f"{self.dt_min * self.eps:g} (t*) at t*-clock t={state.t:.6g}: {what}; "
                    "loosen integrator.quasistatic.tol or ftol, raise max_relax_steps, or "
                    "lower dt_star_min")
        landed = None
        if r_remove > 0.0:
            v_rm = volume_prefactor(state.dim) * r_remove ** state.dim
            h_full = h
            h, err, landed = self._land(dyn, state, h, err, v_rm)
            if h < h_full:
                self.stats.rejected += 1
                clipped = False
            self.landed = landed
        shortened = landed is not None and h < min(self.h, self.dt_max)
        event = False
        if dyn.moves_positions:
            event = (self._flow_used > self.avalanche or float(np.sqrt(
                ((self._xc - state.x) ** 2).sum(axis=1)).max()) > self.jump)
            self.events += int(event)
            state.x[:] = self._xc
        state.vol[:] = self._vc
        state.rad[:] = self._rc
        state.t = t_limit if clipped else state.t + h
        self.stats.accept(h, clipped or shortened)
        self.h_prev = h
        spare = self.fv_prev if self.fv_prev is not None else np.zeros_like(state.vol)
        self.fv_prev, self.fv = self.fv, spare
        self._refresh(dyn, state)
        if event or self._flow_used:
            self.fv_prev = None  # the rates jumped: restart the history (Euler predictor)
        if not (clipped or shortened):
            self.h = h * (2.0 if err == 0.0 or (self._event_taken and err > self.tol) else
                          min(2.0, max(0.2, 0.9 * (self.tol / err) ** (1 / 3))))
        return h

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        d = super().state_dict()
        d["qs_scalars"] = np.array([self.h, self.h_prev, self.fmax, self.events,
                                    self.eq.total_steps, self.eq.calls, self.eq.newton_total])
        if self.event_caps:
            d["qs_event_caps"] = np.array(self.event_caps, dtype=np.float64)
        if self.fv_prev is not None:
            d["qs_fv_prev"] = self.fv_prev
        d.update(self.eq.state_dict())
        return d

    def load_state_dict(self, d: dict, state: State) -> None:
        super().load_state_dict(d, state)
        a = d["qs_scalars"]
        self.h, self.h_prev, self.fmax = float(a[0]), float(a[1]), float(a[2])
        self.events, self.eq.total_steps, self.eq.calls = int(a[3]), int(a[4]), int(a[5])
        self.eq.newton_total = int(a[6])
        self.event_caps = ([(float(e), float(c)) for e, c in d["qs_event_caps"]]
                           if "qs_event_caps" in d else [])
        self.fv_prev = np.array(d["qs_fv_prev"]) if "qs_fv_prev" in d else None
        self.eq.load_state_dict(d)

    def summary_extra(self) -> dict:
        """The summary's ``integrator.quasistatic``: equilibrations, Newton iterations,
        factorisations, gradient-flow steps, steps that
        took a rearrangement, the current largest force (F0)."""
        return {"quasistatic": {"relaxations": self.eq.calls,
                                "newton_steps": self.eq.newton_total,
                                "factorizations": self.eq.factorizations,
                                "analyses": self.eq.analyses,
                                "flows": self.eq.flows,
                                "flow_steps": self.eq.total_steps,
                                "explicit_steps": self.eq.explicit_steps,
                                "local_flows": self.eq.local_flows,
                                "local_fallbacks": self.eq.local_fallbacks,
                                "events": self.events, "max_force": self.fmax}}
