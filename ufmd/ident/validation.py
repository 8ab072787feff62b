"""Judging one model on one record: both phases' MSE, fits, criteria, residual tests, poles.

- The phases: one record split at a sample (the study: 400) or at a fraction of its length,
  estimated on [first full regression row, split) and validated on [split, end), the one-step
  predictions of the validation phase using the measured outputs before it, as a predictor
  running on the rig would; or a whole record for estimation and a whole other one for
  validation (`--validate FILE`), simulated from rest.
- Fits are NRMSE in percent, 100 (1 - ||y - yhat|| / ||y - mean(y)||), MATLAB's `compare`
  measure: "one-step" from the one-step predictor, "free-run" from a simulation from rest,
  input only (what the tuner and the simulated rig will do with the model). The simulation of
  a split record runs over the whole record and is scored after the split. A simulation that
  overflows has a fit of -inf.
- Criteria on the estimation phase, with V its MSE, N its rows and d the parameters, in the
  normalised forms of Ljung (MATLAB's 'nAIC', `fpe`): AIC = ln V + 2d/N,
  FPE = V (1 + d/N) / (1 - d/N), MDL = ln V + d ln(N) / N.
- Residual correlation tests on the validation phase (ufmd.ident.residuals).
- Stability: a pole on or outside the unit circle is unstable; a stable pole beyond
  `near_unit_radius` (0.995) is "near-unit": a near-integrator whose stability may hang on the
  last digit of its coefficients and whose free run drifts for thousands of samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ufmd.arx import ArxModel, measured_rows, regression_start
from ufmd.ident.data import IoRecord
from ufmd.ident.residuals import CorrelationOptions, CorrelationTest, correlation_test
from ufmd.metrics import mse

DEFAULT_SPLIT_SAMPLE = 400
NEAR_UNIT_RADIUS = 0.995


@dataclass(frozen=True)
class Split:
    """Where validation starts in a single record: at a sample index, or at a fraction of it."""

    sample: int | None = DEFAULT_SPLIT_SAMPLE
    fraction: float | None = None

    def __post_init__(self) -> None:
        if (self.sample is None) == (self.fraction is None):
            raise ValueError("a split is a sample index or a fraction of the record, one of them")
        if self.fraction is not None and not 0.0 < self.fraction < 1.0:
            raise ValueError(
                f"split {self.fraction!r}: a fraction of the record, in (0, 1); to split at a sample, use --split-at"
            )
        if self.sample is not None and self.sample < 1:
            raise ValueError(f"split at sample {self.sample}: expected >= 1")

    @classmethod
    def at_fraction(cls, text: str) -> Split:
        """`--split 0.7`: validation from 70 % of the record (1.0 is not a fraction: it is refused)."""
        expected = f"split '{text}': expected a fraction of the record in (0, 1), as 0.7"
        return cls(sample=None, fraction=_parsed(float, text, expected))

    @classmethod
    def at_sample(cls, text: str) -> Split:
        """`--split-at 700`: validation from sample 700 (0-based)."""
        return cls(sample=_parsed(int, text, f"split-at '{text}': expected a sample index, as 700"))

    def index(self, samples: int) -> int:
        at = round(self.fraction * samples) if self.fraction is not None else int(self.sample or 0)
        if not 0 < at < samples:
            raise ValueError(f"split at sample {at} leaves no validation data in a record of {samples} samples")
        return at

    def describe(self) -> str:
        return f"{100 * self.fraction:g} % of the record" if self.fraction is not None else f"sample {self.sample}"


def _parsed(kind: type, text: str, message: str) -> Any:
    try:
        return kind(text)
    except ValueError:
        raise ValueError(message) from None


@dataclass(frozen=True)
class Phases:
    """The data a model is estimated on and judged on: one record split at `split`, or the
    whole estimation record (`split` = its length) and a separate validation record."""

    estimation: IoRecord
    validation: IoRecord | None
    split: int

    @classmethod
    def of(cls, estimation: IoRecord, validation: IoRecord | None, split: Split) -> Phases:
        if validation is None:
            return cls(estimation, None, split.index(estimation.samples))
        if not math.isclose(validation.ts_s, estimation.ts_s, rel_tol=1e-9):
            raise ValueError(
                f"{validation.source}: Ts = {validation.ts_s:g} s, but the estimation record's is "
                f"{estimation.ts_s:g} s: a model is only valid at its own rate"
            )
        return cls(estimation, validation, estimation.samples)

    @property
    def shown(self) -> IoRecord:
        """The record that holds the validation phase."""
        return self.validation if self.validation is not None else self.estimation

    @property
    def validation_from(self) -> int:
        """The first validation sample of `shown`."""
        return self.split if self.validation is None else 0

    def describe(self) -> str:
        e = self.estimation
        if self.validation is None:
            return (f"estimation samples up to {self.split - 1} ({100 * self.split / e.samples:.0f} %), "
                    f"validation from {self.split}")
        return f"estimation on all of it, validation on {self.validation.source} ({self.validation.samples} samples)"


@dataclass(frozen=True)
class Outputs:
    """A model's outputs over `phases.shown`: one-step predictions (meaningful from `start`)
    and the free run from rest."""

    one_step: np.ndarray
    free_run: np.ndarray
    start: int


def outputs(model: ArxModel, record: IoRecord) -> Outputs:
    with np.errstate(all="ignore"):
        free_run = model.simulate(record.u)
    return Outputs(model.predict(record.u, record.y), free_run, regression_start(model.na, model.nb, model.nk))


@dataclass(frozen=True)
class Validation:
    split: int
    start: int
    modelling_mse: float
    validation_mse: float
    one_step_fit_percent: float
    free_run_fit_percent: float
    modelling_one_step_fit_percent: float
    modelling_free_run_fit_percent: float
    aic: float
    fpe: float
    mdl: float
    correlation: CorrelationTest
    poles: np.ndarray
    zeros: np.ndarray
    near_unit_radius: float = NEAR_UNIT_RADIUS

    @property
    def max_pole_magnitude(self) -> float:
        return float(np.max(np.abs(self.poles))) if len(self.poles) else 0.0

    @property
    def stable(self) -> bool:
        return self.max_pole_magnitude < 1.0

    @property
    def near_unit(self) -> bool:
        return self.stable and self.max_pole_magnitude > self.near_unit_radius

    @property
    def stability(self) -> str:
        return "unstable" if not self.stable else "near-unit" if self.near_unit else "stable"


#: Fits below this are shown as "diverges" (the numbers themselves are kept in the JSON).
LOWEST_SHOWN_FIT_PERCENT = -999.0


def fit_text(value: float) -> str:
    return "diverges" if not math.isfinite(value) or value < LOWEST_SHOWN_FIT_PERCENT else f"{value:.2f}"


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    y, y_hat = np.asarray(y, dtype=float), np.asarray(y_hat, dtype=float)
    if not np.all(np.isfinite(y_hat)):
        return -math.inf
    spread = float(np.linalg.norm(y - np.mean(y)))
    with np.errstate(over="ignore", invalid="ignore"):
        error = float(np.linalg.norm(y - y_hat))
    if not math.isfinite(error):
        return -math.inf
    if spread == 0.0:
        return 100.0 if error == 0.0 else -math.inf
    return 100.0 * (1.0 - error / spread)


def criteria(loss: float, rows: int, parameters: int) -> tuple[float, float, float]:
    """(AIC, FPE, MDL) in Ljung's normalised forms; see the module docstring."""
    ratio = parameters / rows
    log_loss = math.log(loss) if loss > 0 else -math.inf
    fpe = loss * (1.0 + ratio) / (1.0 - ratio) if ratio < 1.0 else math.inf
    return log_loss + 2.0 * ratio, fpe, log_loss + parameters * math.log(rows) / rows


def _one_step_span(phases: Phases, start: int) -> slice:
    """The validation samples whose one-step prediction has every regressor inside the record."""
    return slice(max(phases.validation_from, start), phases.shown.samples)


def _measured(record: IoRecord, model: ArxModel) -> np.ndarray:
    """The samples whose one-step prediction and measurement exist (ufmd.arx.measured_rows)."""
    return measured_rows(record.y, model.na, model.nb, model.nk)


def validation_residuals(model: ArxModel, phases: Phases) -> tuple[np.ndarray, np.ndarray]:
    """(u, one-step residuals) over the validation phase, as the correlation tests see them: a
    residual that needs an output the rig did not measure is NaN, so that the lags stay in time."""
    return _residuals(phases, outputs(model, phases.shown), _measured(phases.shown, model))


def _residuals(phases: Phases, found: Outputs, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    record = phases.shown
    span = _one_step_span(phases, found.start)
    residuals = np.where(measured, record.y - found.one_step, np.nan)
    return record.u[span], residuals[span]


def _scored(y: np.ndarray, y_hat: np.ndarray, where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return y[where], y_hat[where]


def validate(
    model: ArxModel,
    phases: Phases,
    correlation: CorrelationOptions = CorrelationOptions(),
    near_unit_radius: float = NEAR_UNIT_RADIUS,
) -> Validation:
    """Every score on the measured samples only; the free runs go on through the others (their
    input is known)."""
    estimation = outputs(model, phases.estimation)
    y, start, split = phases.estimation.y, estimation.start, phases.split
    before_split = np.arange(len(y)) < split
    measured = _measured(phases.estimation, model)
    modelling = _scored(y, estimation.one_step, measured & before_split)
    loss = mse(*modelling)
    aic, fpe, mdl = criteria(loss, len(modelling[0]), model.na + model.nb)
    shown = estimation if phases.validation is None else outputs(model, phases.validation)
    record = phases.shown
    shown_measured = measured if phases.validation is None else _measured(record, model)
    after_split = np.arange(record.samples) >= phases.validation_from
    one_step = _scored(record.y, shown.one_step, shown_measured & after_split)
    free_run = _scored(record.y, shown.free_run, np.isfinite(record.y) & after_split)
    u, residuals = _residuals(phases, shown, shown_measured)
    return Validation(
        split=split,
        start=start,
        modelling_mse=loss,
        validation_mse=mse(*one_step),
        one_step_fit_percent=fit_percent(*one_step),
        free_run_fit_percent=fit_percent(*free_run),
        modelling_one_step_fit_percent=fit_percent(*modelling),
        modelling_free_run_fit_percent=fit_percent(*_scored(y, estimation.free_run, np.isfinite(y) & before_split)),
        aic=aic,
        fpe=fpe,
        mdl=mdl,
        correlation=correlation_test(u, residuals, correlation),
        poles=model.poles(),
        zeros=model.zeros(),
        near_unit_radius=near_unit_radius,
    )
