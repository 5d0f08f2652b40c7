"""The scalar field (eqs 1-2) and the cell grid it is mapped on."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.scenario import FieldSpec, GridSpec, Scenario

FloatArray = NDArray[np.float64]


def cell_centres(grid: GridSpec) -> FloatArray:
    """Centres q_c^k of all cells, shape (C, 2); cell k = iy * cells_x + ix (x varies fastest)."""
    xs = np.linspace(grid.x_min, grid.x_max, grid.cells_x)
    ys = np.linspace(grid.y_min, grid.y_max, grid.cells_y)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def gaussian_density(z: FloatArray, mean: FloatArray, cov: FloatArray) -> FloatArray:
    """Bivariate normal density 1/(2 pi sqrt(det C)) exp(-1/2 (z-mu)^T C^-1 (z-mu)).

    This is the standard form of the paper's phi_j (eq 2), whose typeset exponent is garbled
    (DESIGN.md §2.1).
    """
    diff = z - mean
    inv = np.linalg.inv(cov)
    quad = np.einsum("ni,ij,nj->n", diff, inv, diff)
    dens = np.exp(-0.5 * quad) / (2.0 * np.pi * np.sqrt(np.linalg.det(cov)))
    return np.asarray(dens, dtype=np.float64)


def field_values(spec: FieldSpec, z: FloatArray) -> FloatArray:
    """F(z) = sum_j theta_j phi_j(z) (eq 2) at points z of shape (N, 2)."""
    out = np.zeros(len(z))
    for comp in spec.components:
        out += comp.weight * gaussian_density(z, np.asarray(comp.mean), np.asarray(comp.cov))
    return out


def truth(scenario: Scenario) -> FloatArray:
    """The true field at every cell centre of the scenario's grid, shape (C,)."""
    return field_values(scenario.field, cell_centres(scenario.grid))
