"""What the study published, for the demo to set its own results beside: its two models with
their MSEs (its Table 35.1 and 35.2, as printed) and its gain sets (its Table 35.3's rows)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

from ufmd.arx import PAPER_CSA3, PAPER_FPA2, ArxModel, check_model
from ufmd.pid import HEURISTIC_GAINS, PAPER_FPA_GAINS, PidGains


@dataclass(frozen=True)
class PublishedModel:
    method: str
    model: ArxModel
    modelling_mse: float
    validation_mse: float


PUBLISHED_MODELS = (
    PublishedModel("fpa", PAPER_FPA2, 1.24723e-4, 1.82754e-4),
    PublishedModel("csa", PAPER_CSA3, 1.24101e-4, 1.82360e-4),
)
PUBLISHED_GAINS: dict[str, PidGains] = {"heuristic": HEURISTIC_GAINS, "FPA": PAPER_FPA_GAINS}


def model_warnings(model: ArxModel) -> list[str]:
    """What loading the model says about it (unstable, stability hanging on rounding)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_model(model, f"preset '{model.name}'")
    return [str(w.message) for w in caught]
