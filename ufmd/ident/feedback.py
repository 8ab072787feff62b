"""Was the record taken in closed loop? Two witnesses, and a warning when either says so.

With feedback, the input depends on the noise that came before it, which biases an ARX fit
unless the model holds the true plant and its noise exactly, and makes free-run fits on such a
record say little about the plant (the tracking run of the README identified an ARX(3) with a
free-run fit of -47.7 %). ufmd cannot prove a record open-loop, but it can tell:

- the record's own word: its metadata `loop = closed` (ufmd.ident.metadata), or a ufmd
  recording with a running reference (the PID closed the loop);
- the data: in open loop the input does not depend on earlier residuals, so the
  cross-correlation of u(k) with e(k - tau), tau = 1..M, of a rich model's one-step residuals
  stays within chance. The test fits least squares ARX(10) (rich enough that its residuals are
  close to the noise: a poorer model leaves plant dynamics in them, which a coloured input
  correlates with) and applies Box-Pierce over those M negative lags at 99.9 %. Residuals and
  input that are both autocorrelated make a cross-correlation vary more than 1/N (Bartlett:
  by 1 + 2 sum_j r_uu(j) r_ee(j)), so Q is divided by that factor (summed over 50 lags; never
  by less than 1). On the README's tracking run of the simulated rig Q is 120 to 220 against
  45.3, whatever the split; on open-loop PRBS, white-noise and DaISy records, under 40. Feedback
  that acts only on a small white measurement noise leaves little trace in the data (and
  little bias in the estimates): the test misses it, the record's own word does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufmd.arx import ArxModel
from ufmd.ident.objective import ArxStructure, OneStepCost
from ufmd.ident.residuals import CorrelationOptions, centred, chi2_quantile, correlation_test
from ufmd.ident.validation import Phases, validation_residuals

TEST_ORDER = 10
TEST_LEVEL = 0.999
BARTLETT_LAGS = 50


@dataclass(frozen=True)
class FeedbackTest:
    statistic: float  # Box-Pierce over the negative lags, divided by Bartlett's factor
    threshold: float
    lags: int
    bartlett_factor: float

    @property
    def feedback(self) -> bool:
        return self.statistic > self.threshold

    def describe(self) -> str:
        return (f"input vs earlier residuals of least squares ARX({TEST_ORDER}), lags -1..-{self.lags}: "
                f"Q = {self.statistic:.1f} (Bartlett factor {self.bartlett_factor:.2f}) against "
                f"{self.threshold:.1f} at {100 * TEST_LEVEL:g} %")


def feedback_test(phases: Phases, nk: int, lags: int) -> FeedbackTest | None:
    """None when the estimation phase is too short for the test's model."""
    record = phases.estimation
    try:
        cost = OneStepCost.build(record.u, record.y, ArxStructure.of_order(TEST_ORDER, nk), phases.split)
        model = ArxModel.from_parameters(cost.least_squares_theta, TEST_ORDER, nk, record.ts_s)
        u, e = validation_residuals(model, phases)
        correlation = correlation_test(u, e, CorrelationOptions(lags, TEST_LEVEL))
    except ValueError:  # too few rows for ARX(10), or for the lags of the test
        return None
    factor = max(1.0, 1.0 + 2.0 * float(np.sum(_autocorrelation(u) * _autocorrelation(e))))
    return FeedbackTest(correlation.feedback_statistic / factor, chi2_quantile(TEST_LEVEL, lags), lags, factor)


def _autocorrelation(x: np.ndarray) -> np.ndarray:
    """Lags 1..BARTLETT_LAGS, normalised by lag 0 (zeros for a constant signal)."""
    x, _ = centred(x)
    energy = float(x @ x)
    lags = min(BARTLETT_LAGS, len(x) - 1)
    if energy == 0.0:
        return np.zeros(lags)
    return np.array([x[: len(x) - j] @ x[j:] for j in range(1, lags + 1)]) / energy


def closed_loop_warnings(phases: Phases, test: FeedbackTest | None) -> tuple[str, ...]:
    """One warning with every witness that says the data are closed-loop; none when neither does."""
    evidence = [f"{record.source}: {record.loop_origin}" for record in filter(None, (phases.estimation, phases.validation))
                if record.loop == "closed"]
    if test is not None and test.feedback:
        said = ", although the record says it is open-loop" if phases.estimation.loop == "open" else ""
        evidence.append(f"the input depends on earlier noise ({test.describe()}){said}")
    return (f"closed-loop data ({'; '.join(evidence)}): {_CONSEQUENCE}",) if evidence else ()


_CONSEQUENCE = (
    "feedback correlates the input with the noise, which biases ARX estimates and makes free-run fits "
    "unreliable; identify from an open-loop excitation run (or one with an external excitation) if you can"
)
