"""Accuracy and cost of the MPS Laplacian's r_e in 3D (issue 25: the 3D radii).

    python benchmarks/radii_3d.py --cells 30 --jitter 0 0.05 0.1

On a cubic lattice of ``--cells``^3 particles (l0 = 1 cm), each displaced by a uniform
random jitter of up to +-``jitter`` l0 per axis, the MPS Laplacian (equations.md
section 3, with the ideal lattice's n0 and lambda) of phi = sin(kx) cos(ky) z^2
(wavelength 15 l0) is compared with the exact -2k^2 sin(kx) cos(ky) z^2 +
2 sin(kx) cos(ky) on the particles more than 5 l0 inside the lattice. For each r_e
it prints the mean neighbour count, the RMS error relative to the RMS of the exact
value, the operator's time per particle and the time of a neighbour search at
r_e + 0.5 l0 (the Verlet skin) per particle; one thread is the fair unit
(NUMBA_NUM_THREADS=1).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpsflow import operators
from mpsflow.neighbors import find_pairs

SPACING: float = 0.01
WAVELENGTH: float = 15 * SPACING


def lattice(cells: int, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """The jittered cubic lattice (cells^3 x 3)."""
    g = np.arange(cells) * SPACING
    ideal = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    return ideal + rng.uniform(-jitter, jitter, ideal.shape) * SPACING


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=30)
    parser.add_argument("--jitter", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    parser.add_argument("--radii", type=float, nargs="+", default=[2.1, 2.6, 3.1, 4.0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    k = 2.0 * np.pi / WAVELENGTH
    for jitter in args.jitter:
        pos = lattice(args.cells, jitter, rng)
        x, y, z = pos.T
        phi = np.zeros_like(pos)
        phi[:, 0] = np.sin(k * x) * np.cos(k * y) * z**2
        exact = (2.0 - 2.0 * k * k * z**2) * np.sin(k * x) * np.cos(k * y)
        centre = 0.5 * (args.cells - 1) * SPACING
        inner = np.all(np.abs(pos - centre) < centre - 5 * SPACING, axis=1)
        kind = np.zeros(len(pos), dtype=np.int8)
        for re_l0 in args.radii:
            re = re_l0 * SPACING
            indptr, indices = find_pairs(pos, re)
            n0, lam = operators.lattice_constants(SPACING, re, 3)
            lap = operators.mps_laplacian(pos, phi, kind, indptr, indices, re, n0, lam)
            start = time.perf_counter()
            for _ in range(args.repeat):
                operators.mps_laplacian(pos, phi, kind, indptr, indices, re, n0, lam)
            op_ns = 1e9 * (time.perf_counter() - start) / args.repeat / len(pos)
            start = time.perf_counter()
            find_pairs(pos, re + 0.5 * SPACING)
            search_ns = 1e9 * (time.perf_counter() - start) / len(pos)
            error = lap[inner, 0] - exact[inner]
            rel = np.sqrt(np.mean(error**2) / np.mean(exact[inner] ** 2))
            print(f"jitter {jitter:.2f} l0, r_e {re_l0} l0: {indices.size / len(pos):6.1f} "
                  f"neighbours, RMS error {100 * rel:6.2f} %, Laplacian {op_ns:5.0f} ns, "
                  f"search {search_ns:6.0f} ns per particle")


if __name__ == "__main__":
    main()
