"""Contacts of a frozen packing, its rattlers and its rigid clusters, for the G* assembly.

A contact is a pair with centre distance ``d < s = R_i + R_j`` (minimum image, Lees–Edwards
under ``tilt``). Rattlers (docs/model.md §2) are found by the same analysis as the observables'
(:func:`foamlab.engine.observables.rattler_analysis`: repeatedly drop bubbles with fewer than
``dim + 1`` contacts); they carry no load in the linear response (Tighe, PRL 107, 158303
(2011), doi:10.1103/PhysRevLett.107.158303) and are left out of K and B.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from foamlab.engine.neighbors import contact_pairs
from foamlab.engine.observables import rattler_analysis


def find_contacts(positions, radii, box, tilt=0.0):
    """Touching pairs ``(pairs [m, 2] int64 i<j, rij [m, dim] float64)`` with ``d < R_i + R_j``.

    Found with the engine's cell lists (``foamlab.engine.neighbors.contact_pairs``);
    ``rij = x_j - x_i`` in box units.
    """
    pairs, rij = contact_pairs(positions, radii, box, tilt=tilt)
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2), np.asarray(rij, dtype=np.float64)


@dataclass(frozen=True)
class LoadBearingContacts:
    """The contacts among the non-rattlers, indexed over the non-rattlers.

    ``active [n_act]`` original indices of the non-rattlers (ascending); ``i, j [c]`` the two
    bubbles of each contact as indices into ``active``; ``rij [c, dim]`` separations
    ``x_j - x_i``; ``d [c]`` their lengths; ``s [c]`` contact distances ``R_i + R_j``.
    Contacts keep the order of the input list.
    """

    active: np.ndarray
    i: np.ndarray
    j: np.ndarray
    rij: np.ndarray
    d: np.ndarray
    s: np.ndarray

    def cluster_labels(self) -> np.ndarray:
        """``[n_act]`` int64 label of the connected cluster (contact graph) of each bubble."""
        n_act = len(self.active)
        if not n_act:
            return np.zeros(0, dtype=np.int64)
        graph = sp.csr_matrix((np.ones(len(self.i)), (self.i, self.j)), shape=(n_act, n_act))
        _, labels = csgraph.connected_components(graph, directed=False)
        return np.asarray(labels, dtype=np.int64)


def load_bearing_contacts(pairs, rij, radii) -> LoadBearingContacts:
    """Keep the touching pairs (a precomputed list may include a skin), then drop the rattlers.

    ``pairs [m, 2]`` int, ``rij [m, dim]`` separations ``x_j - x_i``, ``radii [n]``.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = len(radii)
    dim = rij.shape[1]
    d = np.sqrt((rij**2).sum(axis=1))
    s = radii[pairs[:, 0]] + radii[pairs[:, 1]]
    touching = d < s
    pairs, rij, d, s = pairs[touching], rij[touching], d[touching], s[touching]
    keep, _, _ = rattler_analysis(n, pairs[:, 0], pairs[:, 1], dim)
    among = keep[pairs[:, 0]] & keep[pairs[:, 1]]
    pairs, rij, d, s = pairs[among], rij[among], d[among], s[among]
    active = np.flatnonzero(keep)
    new_index = np.full(n, -1, dtype=np.int64)
    new_index[active] = np.arange(len(active))
    return LoadBearingContacts(
        active=active, i=new_index[pairs[:, 0]], j=new_index[pairs[:, 1]], rij=rij, d=d, s=s
    )
