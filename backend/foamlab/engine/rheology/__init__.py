"""Linear-response complex shear modulus G*(omega) of a frozen bubble packing (docs/model.md §4).

After B. P. Tighe, "Relaxations and rheology near jamming", Phys. Rev. Lett. 107, 158303
(2011), doi:10.1103/PhysRevLett.107.158303, as used in Khakalo et al., PRE 98, 012607 (2018).

Degrees of freedom ``q = (u_1 .. u_N, gamma)``: non-affine bubble displacements and the shear
strain of the cell. With the stiffness ``K`` and the damping ``B`` (:mod:`.matrices`) the
response is (Tighe 2011, Eq. 1 of Khakalo et al.) ``(K + i omega B) q = sigma V e_gamma``; with
``A = K + i omega B`` the modulus is the Schur complement (``A`` is complex *symmetric*, so
``A_gp = A_pg^T``, no conjugation)::

    G*(omega) = (A_gg - A_gp A_pp^-1 A_pg) / V = 1 / (V [A^-1]_gg).

Rattlers are removed first (docs/model.md §2: repeatedly drop bubbles with fewer than ``dim + 1``
contacts; the observables' analysis, :func:`foamlab.engine.observables.rattler_analysis`).
A rigid translation of one connected cluster, ``t``, has ``J_c t = 0`` for every contact, so
``K t = B t = 0`` (contact damping): it is removed exactly by fixing the displacement of one
bubble per cluster (the strain component of the solution does not depend on that choice). For
mean-field damping the translation block is ``i omega b I``, decoupled from the strain;
``A_pp`` is then invertible for ``omega > 0`` and nothing is removed. The static modulus ``G0``
uses the fixed-bubble reduction of ``K_pp``; the finite limit is taken if ``K_pp`` has further
zero modes (floppy modes decouple from the strain when ``K`` is positive semidefinite).

Units: lengths in box units, ``f0`` a force (``F0 = sigma0 <R_in>``), ``mu0`` a drag
coefficient (force per velocity); moduli in ``f0 / length^(dim-1)`` (energy per box volume),
``omega`` in ``1/t`` with ``t`` in ``mu0/sigma0`` (mechanical time).

Modules: :mod:`.contacts` (contacts, rattlers), :mod:`.matrices` (K and B),
:mod:`.pencil` (reduction and LU of ``A_pp``), :mod:`.solvers` and :mod:`.krylov` (the
solvers), :mod:`.spectrum` (``gstar_spectrum`` and its result), :mod:`.oscillatory` (G', G''
from a simulated oscillatory-shear stress signal), :mod:`.blas` (BLAS threads).
"""

from .contacts import LoadBearingContacts, find_contacts, load_bearing_contacts
from .matrices import DAMPING_MODELS, ResponseMatrices, response_matrices
from .oscillatory import fit_oscillatory_moduli
from .solvers import complex_modulus
from .spectrum import G0_ZERO, GStarSpectrum, crossing_time, genuine_crossing_time, gstar_spectrum

__all__ = [
    "DAMPING_MODELS",
    "G0_ZERO",
    "GStarSpectrum",
    "LoadBearingContacts",
    "ResponseMatrices",
    "complex_modulus",
    "crossing_time",
    "find_contacts",
    "fit_oscillatory_moduli",
    "genuine_crossing_time",
    "gstar_spectrum",
    "load_bearing_contacts",
    "response_matrices",
]
