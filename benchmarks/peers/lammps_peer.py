"""LAMMPS (one process, one thread) on the peers' workload (common.py):
usage ``python lammps_peer.py N STEPS [hooke|exact]``.

``fix brownian`` with gamma_t = mu0 and no noise (``rng none``) is overdamped explicit Euler.
``hooke``: ``pair_style gran/hooke`` with a constant stiffness k = F0 / (2 <R>), the engine's
F0/s at s = 2 <R> (LAMMPS's fastest comparable pair style: the same pair loop, a constant in
place of 1/s; no damping, no tangential force). ``exact``: the engine's law F0 (1 - d/s) as a
``pair_style lepton/sphere`` expression (interpreted, slower). Neighbour list: bins, skin
0.2 <R>, checked every step. Needs MPICH's library as ``libmpi.so.12`` on LD_LIBRARY_PATH.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lammps  # noqa: E402
from common import DT, F0, MU0, RMEAN, SKIN, report, workload  # noqa: E402

WARM = 100


def setup(n: int, style: str, folder: str):
    rad, side, x0 = workload(n)
    x0 = x0.tolist()
    rad = [float(r) for r in rad]
    data = os.path.join(folder, "disks.data")
    with open(data, "w") as fh:
        fh.write(f"disks\n\n{n} atoms\n1 atom types\n\n0 {side!r} xlo xhi\n0 {side!r} ylo yhi\n"
                 "-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n")
        for k in range(n):
            fh.write(f"{k + 1} 1 {2 * rad[k]!r} 1.0 {x0[k][0]!r} {x0[k][1]!r} 0.0\n")
    cmds = ["units lj", "dimension 2", "atom_style sphere", "boundary p p p",
            "comm_modify vel yes", f"read_data {data}", f"neighbor {SKIN!r} bin",
            "neigh_modify delay 0 every 1 check yes"]
    if style == "hooke":
        cmds += [f"pair_style gran/hooke {F0 / (2 * RMEAN)!r} 0.0 0.0 0.0 0.0 0", "pair_coeff * *"]
    elif style == "exact":
        cut = 2 * max(rad) * (1 + 1e-9)
        cmds += [f"pair_style lepton/sphere {cut!r}",
                 f'pair_coeff * * "F0/(2*(radi+radj))*(radi+radj-r)^2*step(radi+radj-r); '
                 f'F0={F0!r}"']
    else:
        raise SystemExit(f"style: hooke or exact, got {style!r}")
    cmds += [f"timestep {DT!r}", f"fix ode all brownian 1.0 12345 gamma_t {MU0!r} rng none",
             "thermo 0"]
    lmp = lammps.lammps(cmdargs=["-log", os.path.join(folder, "log.lammps"), "-screen", "none",
                                 "-nocite"])
    lmp.commands_list(cmds)
    return lmp


def main(n: int, steps: int, style: str) -> None:
    with tempfile.TemporaryDirectory(prefix="lammps_peer_") as folder:
        lmp = setup(n, style, folder)
        lmp.command(f"run {WARM}")
        t = time.perf_counter()
        lmp.command(f"run {steps}")
        wall = time.perf_counter() - t
        version = lmp.version()
        lmp.close()
    report(f"lammps-{version}-{style}", n, steps, wall)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3000,
         int(sys.argv[2]) if len(sys.argv) > 2 else 2000,
         sys.argv[3] if len(sys.argv) > 3 else "hooke")
