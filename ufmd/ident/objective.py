"""The one-step-ahead prediction MSE of ARX parameter vectors, the cost every method minimises.

For the estimation rows, ||y - Phi theta||^2 = ||z - R theta||^2 + ||y - Q z||^2 with
Phi = Q R (reduced QR) and z = Q^T y: the cost of a whole population is one (N x d) by (d x d)
product, independent of the record length, and exact to rounding even where the minimum is
tiny (the second term is computed from the residual itself, not by subtraction). Least squares
is the minimiser of the same cost, which makes it the reference every search is held against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufmd.arx import measured_rows, regression_start, regressors


@dataclass(frozen=True)
class ArxStructure:
    """na, nb and the delay nk; the study's ARX(n) has na = nb = n, nk = 1."""

    na: int
    nb: int
    nk: int = 1

    def __post_init__(self) -> None:
        if self.na < 0 or self.nb < 1 or self.nk < 0:
            raise ValueError(f"ARX structure na={self.na}, nb={self.nb}, nk={self.nk}: need na >= 0, nb >= 1, nk >= 0")

    @classmethod
    def of_order(cls, order: int, nk: int = 1) -> ArxStructure:
        return cls(order, order, nk)

    @property
    def dimension(self) -> int:
        return self.na + self.nb

    @property
    def start(self) -> int:
        return regression_start(self.na, self.nb, self.nk)

    @property
    def label(self) -> str:
        if self.na == self.nb and self.nk == 1:
            return f"ARX({self.na})"
        return f"ARX({self.na},{self.nb},{self.nk})"


@dataclass(frozen=True)
class OneStepCost:
    """The one-step MSE over the measured estimation rows in [structure.start, stop), as a population cost."""

    structure: ArxStructure
    rows: int
    r_transposed: np.ndarray
    z: np.ndarray
    residual_floor: float
    least_squares_theta: np.ndarray

    @classmethod
    def build(cls, u: np.ndarray, y: np.ndarray, structure: ArxStructure, stop: int) -> OneStepCost:
        """Over the measured rows before `stop` (ufmd.arx.measured_rows): a row that needs an
        output the rig did not measure is left out, not filled in."""
        start = structure.start
        rows = measured_rows(y, structure.na, structure.nb, structure.nk)
        rows[max(stop, 0):] = False
        count = int(np.count_nonzero(rows))
        if count <= structure.dimension:
            raise ValueError(
                f"{structure.label} has {structure.dimension} parameters but only {count} "
                f"estimation rows (samples {start}..{stop - 1}): use a later split or a lower order"
            )
        phi = regressors(u, y, structure.na, structure.nb, structure.nk)[rows]
        target = np.asarray(y, dtype=float)[rows]
        q, r = np.linalg.qr(phi)
        z = q.T @ target
        orthogonal = target - q @ z
        theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
        return cls(structure, count, r.T.copy(), z, float(orthogonal @ orthogonal), theta)

    def __call__(self, thetas: np.ndarray) -> np.ndarray:
        deviation = thetas @ self.r_transposed - self.z
        return (np.einsum("ij,ij->i", deviation, deviation) + self.residual_floor) / self.rows

    @property
    def least_squares_mse(self) -> float:
        return float(self(self.least_squares_theta[None, :])[0])

    def bounded_least_squares(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """The exact minimiser inside the box: what a bounded search could reach at best."""
        import scipy.optimize  # here: only a sweep whose least-squares optimum leaves the box pays for it

        upper_t = self.r_transposed.T
        return scipy.optimize.lsq_linear(upper_t, self.z, bounds=(lower, upper), method="bvls").x
