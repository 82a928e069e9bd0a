"""Contacts of a frozen packing and its rattlers, for the G* assembly (SPEC §2, §4).

A contact is a pair with centre distance ``d < s = R_i + R_j`` (minimum image, Lees–Edwards
under ``tilt``). Rattlers (SPEC §2): bubbles with fewer than ``dim + 1`` contacts, removed
repeatedly until none is left; they carry no load in the linear response.
"""

from __future__ import annotations

import numpy as np

from foamlab.engine.neighbors import contact_pairs


def find_contacts(positions, radii, box, tilt=0.0):
    """Touching pairs ``(pairs [m, 2] int64 i<j, rij [m, dim] float64)`` with ``d < R_i + R_j``.

    Found with the engine's cell lists (``foamlab.engine.neighbors.contact_pairs``);
    ``rij = x_j - x_i`` in box units.
    """
    pairs, rij = contact_pairs(positions, radii, box, tilt=tilt)
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2), np.asarray(rij, dtype=np.float64)


def remove_rattlers(pairs, n, dim):
    """Iteratively drop bubbles with fewer than ``dim + 1`` contacts (SPEC §2).

    Parameters: ``pairs [m, 2]`` contact list, ``n`` bubbles, ``dim`` dimension.
    Returns ``(keep [n] bool, contact_keep [m] bool)``: the non-rattlers and the contacts among
    them.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    keep = np.ones(n, dtype=bool)
    ckeep = np.ones(len(pairs), dtype=bool)
    while True:
        z = np.bincount(pairs[ckeep].ravel(), minlength=n)
        drop = keep & (z < dim + 1)
        if not drop.any():
            return keep, ckeep
        keep &= ~drop
        ckeep &= keep[pairs[:, 0]] & keep[pairs[:, 1]]
