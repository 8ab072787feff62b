"""Correlation tests of one-step residuals: is anything left that the model should have explained?

For an unbiased model the residuals e are white and uncorrelated with the input u at every lag
(Billings & Voon; Ljung, ch. 16). With N samples, a normalised sample correlation of white
noise has standard deviation about 1/sqrt(N), hence the band +-z/sqrt(N) for the confidence
level (z = 1.96 for 95 %). Counting single lags outside the band is not a verdict: at 95 %, a
white residual leaves about one lag in twenty outside. The verdict is therefore the
portmanteau test of the same level over all lags of each function (Box-Pierce:
N·sum(r^2) against the chi-square quantile with as many degrees of freedom as lags), and the
model is unbiased when both the autocorrelation and the cross-correlation tests pass.

  autocorrelation   r_ee(tau) for tau = 1..M, normalised by r_ee(0);
  cross-correlation r_ue(tau) = mean(u(k) e(k + tau)) for tau = -M..M, normalised by
                    sqrt(r_uu(0) r_ee(0)); negative lags reveal feedback from e to u.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.special


@dataclass(frozen=True)
class CorrelationOptions:
    """The study's defaults: 20 lags and a 95 % band."""

    lags: int = 20
    level: float = 0.95

    def __post_init__(self) -> None:
        if self.lags < 1:
            raise ValueError(f"lags = {self.lags}: expected >= 1")
        if not 0.0 < self.level < 1.0:
            raise ValueError(f"level = {self.level!r}: expected a confidence level in (0, 1)")


@dataclass(frozen=True)
class CorrelationTest:
    samples: int
    level: float
    auto_lags: np.ndarray
    auto: np.ndarray
    cross_lags: np.ndarray
    cross: np.ndarray
    band: float
    auto_statistic: float
    auto_threshold: float
    cross_statistic: float
    cross_threshold: float

    @property
    def auto_outside(self) -> int:
        return int(np.sum(np.abs(self.auto) > self.band))

    @property
    def cross_outside(self) -> int:
        return int(np.sum(np.abs(self.cross) > self.band))

    @property
    def auto_white(self) -> bool:
        return self.auto_statistic <= self.auto_threshold

    @property
    def cross_uncorrelated(self) -> bool:
        return self.cross_statistic <= self.cross_threshold

    @property
    def unbiased(self) -> bool:
        return self.auto_white and self.cross_uncorrelated

    @property
    def feedback_statistic(self) -> float:
        """Box-Pierce over the negative lags alone: the input's correlation with earlier residuals."""
        return float(self.samples * np.sum(self.cross[self.cross_lags < 0] ** 2))

    @property
    def verdict(self) -> str:
        return "unbiased" if self.unbiased else "biased"

    def describe(self) -> str:
        return (
            f"{self.verdict}: autocorrelation Q = {self.auto_statistic:.1f} vs {self.auto_threshold:.1f} "
            f"({self.auto_outside}/{len(self.auto)} lags outside +-{self.band:.3f}), cross-correlation "
            f"Q = {self.cross_statistic:.1f} vs {self.cross_threshold:.1f} ({self.cross_outside}/{len(self.cross)} "
            f"lags outside), at {100 * self.level:g} %"
        )


def centred(x: np.ndarray) -> tuple[np.ndarray, int]:
    """x less its mean, with a missing (NaN) sample as 0, and how many samples are not missing:
    a lagged product with a missing sample then adds nothing, and the sums are divided by the
    samples there are."""
    x = np.asarray(x, dtype=float)
    measured = np.isfinite(x)
    count = int(np.count_nonzero(measured))
    if count == len(x):
        return x - np.mean(x), count
    return np.where(measured, x - (np.mean(x[measured]) if count else 0.0), 0.0), count


def correlation_test(u: np.ndarray, e: np.ndarray, options: CorrelationOptions = CorrelationOptions()) -> CorrelationTest:
    """`e` may miss samples (NaN: residuals of outputs the rig did not measure); see `centred`."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    e, n = centred(e)
    if len(u) != len(e) or n <= options.lags + 1:
        raise ValueError(f"correlation test over {options.lags} lags needs more than {options.lags + 1} samples, got {n}")
    lags = np.arange(1, options.lags + 1)
    cross_lags = np.arange(-options.lags, options.lags + 1)
    length = len(e)
    r_ee0, r_uu0 = float(e @ e) / n, float(u @ u) / length
    auto = np.array([e[: length - t] @ e[t:] for t in lags]) / n
    cross = np.array([u[: length - t] @ e[t:] if t >= 0 else u[-t:] @ e[: length + t] for t in cross_lags]) / n
    auto = auto / r_ee0 if r_ee0 > 0 else np.zeros_like(auto)
    scale = np.sqrt(r_uu0 * r_ee0)
    cross = cross / scale if scale > 0 else np.zeros_like(cross)
    z = float(scipy.special.ndtri(0.5 + options.level / 2.0))
    return CorrelationTest(
        samples=n,
        level=options.level,
        auto_lags=lags,
        auto=auto,
        cross_lags=cross_lags,
        cross=cross,
        band=z / np.sqrt(n),
        auto_statistic=float(n * np.sum(auto**2)),
        auto_threshold=chi2_quantile(options.level, len(lags)),
        cross_statistic=float(n * np.sum(cross**2)),
        cross_threshold=chi2_quantile(options.level, len(cross_lags)),
    )


def chi2_quantile(level: float, degrees: int) -> float:
    """The chi-square quantile (scipy.special's, not scipy.stats's: a second less to import)."""
    return float(scipy.special.chdtri(degrees, 1.0 - level))
