"""The order sweep: every method at every order on one record, and the choice of the best.

Each (method, order) search has its own seed, derived from the sweep's seed, the order and
the method, so that a row can be reproduced alone and adding a method changes no other row.

The best model of a method is chosen on the validation data for what the tuner and the
simulated rig will do with it, a simulation, not for its one-step MSE (the study's criterion:
the measured outputs hold a one-step predictor on track, so an unstable or poor model can
predict one step ahead very well):

1. candidates: the stable models (an unstable one diverges in simulation), or every model with
   `allow_unstable` (for a plant that is itself unstable, whose models are judged on their
   one-step fit, since no free run of them stays bounded);
2. the score: the free-run fit on validation (the one-step fit with `allow_unstable`);
3. parsimony: every candidate within `parsimony_percent` points of the best score is as good;
4. among those, one whose residuals pass the correlation tests comes first, then the lowest
   order.

The choice says why, which models were excluded, whether the study's criterion (lowest
one-step validation MSE) would have picked another, and flags a near-unit pole.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from ufmd.ident.data import IoRecord
from ufmd.ident.estimate import METHODS, Estimate, EstimationOptions, estimate
from ufmd.ident.feedback import FeedbackTest, closed_loop_warnings, feedback_test
from ufmd.ident.objective import ArxStructure, OneStepCost
from ufmd.ident.residuals import CorrelationOptions
from ufmd.ident.validation import NEAR_UNIT_RADIUS, Phases, Split, Validation, fit_text, validate
from ufmd.progress import Progress


@dataclass(frozen=True)
class SweepOptions:
    orders: tuple[int, ...] = tuple(range(2, 11))
    methods: tuple[str, ...] = METHODS
    nk: int = 1
    split: Split = field(default_factory=Split)
    estimation: EstimationOptions = field(default_factory=EstimationOptions)
    correlation: CorrelationOptions = field(default_factory=CorrelationOptions)
    seed: int = 0
    #: An unstable model whose one-step validation fit reaches this is flagged in the report.
    high_fit_percent: float = 90.0
    allow_unstable: bool = False
    near_unit_radius: float = NEAR_UNIT_RADIUS
    #: Models whose validation fit is within this many points of the best are as good: the lowest order wins.
    parsimony_percent: float = 0.5

    def __post_init__(self) -> None:
        if not self.orders or min(self.orders) < 1:
            raise ValueError(f"orders {self.orders}: expected one or more orders >= 1")
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ValueError(f"methods {list(self.methods)}: expected some of {', '.join(METHODS)}")
        if not 0.0 < self.near_unit_radius < 1.0:
            raise ValueError(f"near-unit radius {self.near_unit_radius!r}: expected a pole magnitude in (0, 1)")
        if not self.parsimony_percent >= 0.0:
            raise ValueError(f"parsimony {self.parsimony_percent!r}: expected a number of fit points >= 0")


@dataclass(frozen=True)
class SweepRow:
    method: str
    structure: ArxStructure
    estimate: Estimate
    validation: Validation
    seed: int | None
    elapsed_s: float
    notes: tuple[str, ...]

    @property
    def order(self) -> int:
        return self.structure.na


@dataclass(frozen=True)
class Choice:
    method: str
    row: SweepRow | None
    reason: str


@dataclass(frozen=True)
class SweepResult:
    phases: Phases
    options: SweepOptions
    rows: tuple[SweepRow, ...]
    choices: tuple[Choice, ...]
    feedback: FeedbackTest | None
    warnings: tuple[str, ...]

    @property
    def record(self) -> IoRecord:
        return self.phases.estimation

    @property
    def split(self) -> int:
        return self.phases.split

    def rows_of(self, method: str) -> tuple[SweepRow, ...]:
        return tuple(r for r in self.rows if r.method == method)


def search_seed(seed: int, order: int, method: str) -> int:
    return int(np.random.SeedSequence([seed, order, METHODS.index(method)]).generate_state(1)[0])


def run_sweep(
    record: IoRecord,
    options: SweepOptions = SweepOptions(),
    progress: Progress | None = None,
    validation: IoRecord | None = None,
) -> SweepResult:
    """`record` is split at `options.split`, unless a separate `validation` record is given.

    BLAS runs on one thread: the sweep's linear algebra is small matrices and long vectors, where
    more threads gain nothing and, on a busy machine, spin against each other (a dot product of
    two 80,000-sample vectors took 20 ms instead of 0.02 on this 2-core machine under load).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _sweep(record, options, progress, validation)


def _sweep(record: IoRecord, options: SweepOptions, progress: Progress | None, validation: IoRecord | None) -> SweepResult:
    phases = Phases.of(record, validation, options.split)
    total = len(options.orders) * len(options.methods)
    rows: list[SweepRow] = []
    for order in options.orders:
        structure = ArxStructure.of_order(order, options.nk)
        cost = OneStepCost.build(record.u, record.y, structure, phases.split)
        for method in options.methods:
            seed = None if method == "ls" else search_seed(options.seed, order, method)
            started = time.perf_counter()
            found = estimate(method, cost, options.estimation, seed, record.ts_s, record.source)
            elapsed = time.perf_counter() - started
            checked = validate(found.model, phases, options.correlation, options.near_unit_radius)
            rows.append(SweepRow(method, structure, found, checked, seed, elapsed, _notes(found, checked, options)))
            if progress:
                progress(len(rows), total, f"{structure.label} {method}")
    choices = tuple(choose_best(tuple(r for r in rows if r.method == m), m, options) for m in options.methods)
    test = feedback_test(phases, options.nk, options.correlation.lags)
    return SweepResult(phases, options, tuple(rows), choices, test, closed_loop_warnings(phases, test))


def _notes(found: Estimate, checked: Validation, options: SweepOptions) -> tuple[str, ...]:
    notes = []
    if not checked.stable and checked.one_step_fit_percent >= options.high_fit_percent:
        notes.append(
            f"UNSTABLE although its one-step fit is {checked.one_step_fit_percent:.1f} %: "
            f"pole at |z| = {checked.max_pole_magnitude:.4f}, free-run fit {fit_text(checked.free_run_fit_percent)}"
        )
    elif not checked.stable:
        notes.append(f"unstable: pole at |z| = {checked.max_pole_magnitude:.4f}")
    if found.search is not None and not found.least_squares_in_box:
        notes.append(
            f"the least-squares optimum lies outside the search box ({options.estimation.bounds.describe()}); "
            f"the best MSE inside it is {found.box_optimum_mse:.4g}"
        )
    return tuple(notes)


def choose_best(rows: tuple[SweepRow, ...], method: str, options: SweepOptions = SweepOptions()) -> Choice:
    """The best model of one method's rows, and why (see the module docstring)."""
    unstable = sorted(r.order for r in rows if not r.validation.stable)
    pool = list(rows) if options.allow_unstable else [r for r in rows if r.validation.stable]
    score_name = "one-step" if options.allow_unstable else "free-run"
    pool = [r for r in pool if math.isfinite(_score(r, options))]
    if not pool:
        what = "model with a finite fit" if options.allow_unstable else "stable model"
        hint = "" if options.allow_unstable else " (--allow-unstable keeps unstable ones, for an unstable plant)"
        return Choice(method, None, f"no {what} at any order ({', '.join(str(r.order) for r in rows)}): none "
                                    f"chosen{hint}")
    top = max(pool, key=lambda r: (_score(r, options), -r.order))
    near = [r for r in pool if _score(r, options) >= _score(top, options) - options.parsimony_percent]
    unbiased = [r for r in near if r.validation.correlation.unbiased]
    best = min(unbiased or near, key=lambda r: (r.order, -_score(r, options)))
    return Choice(method, best, _reason(best, top, near, unbiased, unstable, rows, score_name, options))


def _score(row: SweepRow, options: SweepOptions) -> float:
    v = row.validation
    return v.one_step_fit_percent if options.allow_unstable else v.free_run_fit_percent


def _reason(
    best: SweepRow,
    top: SweepRow,
    near: list[SweepRow],
    unbiased: list[SweepRow],
    unstable: list[int],
    rows: tuple[SweepRow, ...],
    score_name: str,
    options: SweepOptions,
) -> str:
    v = best.validation
    parts = [f"{best.structure.label}: {score_name} fit {_score(best, options):.2f} % on validation"]
    if best is top:
        parts.append("the best")
    else:
        parts.append(f"within {options.parsimony_percent:g} points of the best ({top.structure.label}, "
                     f"{_score(top, options):.2f} %) at a lower order")
    if unbiased:
        parts.append("residuals pass the correlation tests")
    elif len(near) > 1:
        parts.append(f"none of the {len(near)} models as good passes the correlation tests")
    else:
        parts.append("its residuals fail the correlation tests")
    parts.append(f"{v.stability}, max |p| = {v.max_pole_magnitude:.4f}")
    if v.near_unit:
        parts.append(f"a near-unit pole (> {v.near_unit_radius:g}): check its drift before trusting a long simulation")
    if unstable:
        kept = "kept as asked (--allow-unstable)" if options.allow_unstable else "excluded as unstable"
        parts.append(f"{kept}: order{'s' if len(unstable) > 1 else ''} {', '.join(map(str, unstable))}")
    study = min(rows, key=lambda r: (r.validation.validation_mse, r.order))
    if study is not best:
        parts.append(f"the study's criterion, the lowest one-step validation MSE, would pick {study.structure.label}"
                     f" ({study.validation.stability}, free-run fit {fit_text(study.validation.free_run_fit_percent)} %)")
    return "; ".join(parts)
