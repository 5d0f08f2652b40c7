"""The streaming running-sums filter (agents.streaming) for the whole swarm at once.

The reference simulation's copy of what every sensor does, vectorised over links: the same
split and credit functions, link by link in the same order, so the emulator's sensors compute
the same numbers. Because it sees every link at once it can also keep the books the sensors
cannot: mass in flight on live links and mass stranded on links that died.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.edges import Groups
from agents.streaming import credit, split

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class RunningSumSwarm:
    """Mass, running sums and per-link rho/baseline of every sensor."""

    def __init__(self, n: int, n_cells: int) -> None:
        self.n, self.c = n, n_cells
        self.mass = np.zeros((n, n_cells, 2))
        self.sigma = np.zeros((n, n_cells, 2))
        self.injected = np.zeros(2)
        self.scale = np.zeros(2)  # sum of |mass| injected: what relative errors are taken of
        self.stranded = np.zeros(2)
        self.src = np.zeros(0, dtype=np.int64)  # sender j of link j -> i
        self.dst = np.zeros(0, dtype=np.int64)  # receiver i
        # rho of link k: what its receiver has credited so far, starting at the baseline
        self.rho = np.zeros((0, n_cells, 2))
        self.out_degree = np.zeros(n)

    def inject(self, sensor: IntArray, cell: IntArray, value: FloatArray, var: FloatArray) -> None:
        flat, size = sensor * self.c + cell, self.n * self.c
        self.mass[..., 0] += np.bincount(flat, value / var, size).reshape(self.n, self.c)
        self.mass[..., 1] += np.bincount(flat, 1.0 / var, size).reshape(self.n, self.c)
        self.injected += [float(np.sum(value / var)), float(np.sum(1.0 / var))]
        self.scale += [float(np.sum(np.abs(value) / var)), float(np.sum(1.0 / var))]

    def relink(self, heard_src: IntArray, heard_dst: IntArray) -> None:
        """This tick's links: j -> i for every i whose beacon j heard (heard_src -> heard_dst)."""
        new_src, new_dst = heard_dst, heard_src  # j heard i, so j sends to i
        order = np.lexsort((new_src, new_dst))
        new_src, new_dst = new_src[order], new_dst[order]
        old = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(self.src, self.dst, strict=True))}
        rho = np.zeros((len(new_src), self.c, 2))
        kept = set()
        for k, key in enumerate(zip(new_src.tolist(), new_dst.tolist(), strict=True)):
            was = old.get(key)
            if was is None:
                rho[k] = self.sigma[key[0]]  # the baseline: sigma before the first share owed
            else:
                rho[k] = self.rho[was]
                kept.add(was)
        for key, was in old.items():
            if was not in kept:  # died: what it carried and was not credited is stranded
                self.stranded += (self.sigma[key[0]] - self.rho[was]).sum(axis=0)
        self.src, self.dst, self.rho = new_src, new_dst, rho
        self.out_degree = np.bincount(new_src, minlength=self.n).astype(np.float64)

    def round(self, delivered: BoolArray | None) -> None:
        """Every sensor splits and sends; `delivered[k]`: link k's frame arrived (None: all)."""
        kept, share = split(self.mass, self.out_degree)
        self.mass, self.sigma = kept, self.sigma + share
        ok = np.ones(len(self.src), dtype=bool) if delivered is None else delivered
        sigma_src = self.sigma[self.src[ok]]
        self.mass = credit(self.mass, Groups(self.dst[ok], self.n), sigma_src, self.rho[ok])
        self.rho[ok] = sigma_src

    def in_flight(self) -> FloatArray:
        """(y, z) sent on live links and not yet credited."""
        if not len(self.src):
            return np.zeros(2)
        return np.asarray((self.sigma[self.src] - self.rho).sum(axis=(0, 1)), dtype=np.float64)

    def held(self) -> FloatArray:
        return np.asarray(self.mass.sum(axis=(0, 1)), dtype=np.float64)

    def mass_error(self) -> float:
        """|held + in flight + stranded - injected|, relative to the mass injected (y and z)."""
        books = self.held() + self.in_flight() + self.stranded
        scale = np.where(self.scale > 0, self.scale, 1.0)
        return float(np.max(np.abs(books - self.injected) / scale))

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        y, z = self.mass[..., 0], self.mass[..., 1]
        out = np.full(y.shape, np.nan)
        np.divide(y, z, out=out, where=z > 0)
        return out, z.copy()
