"""The link's first flexible mode, which the tip accelerometer sees.

The tip deflection w (m) of the first mode is a damped oscillator excited through the hub's
angular acceleration:

    w'' + 2 zeta omega w' + omega^2 w = -L theta''

and the accelerometer at the tip measures the absolute tangential acceleration

    a_tip = L theta'' + w'' = -omega^2 w - 2 zeta omega w'.

theta'' is taken as the second difference of the hub angle over one sample and held for the
sample (ZOH), and the oscillator is discretised exactly for that input. The defaults describe
a 1 m aluminium link in water (first mode near 2 Hz, water adding damping); they are a
documented choice for simulation, not a measurement of the rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class FlexConfig:
    natural_frequency_hz: float = 2.0
    damping_ratio: float = 0.08
    link_length_m: float = 1.0

    def __post_init__(self) -> None:
        if not self.natural_frequency_hz > 0:
            raise ValueError(f"natural_frequency_hz = {self.natural_frequency_hz!r}: expected > 0")
        if not self.damping_ratio >= 0:
            raise ValueError(f"damping_ratio = {self.damping_ratio!r}: expected >= 0")
        if not self.link_length_m > 0:
            raise ValueError(f"link_length_m = {self.link_length_m!r}: expected > 0")


class FlexCoefficients(NamedTuple):
    """The exact discretisation of the mode for one sampling period."""

    a11: float
    a12: float
    a21: float
    a22: float
    b1: float
    b2: float
    k_w: float
    k_v: float
    inv_ts2: float


def flex_coefficients(config: FlexConfig, ts_s: float) -> FlexCoefficients:
    import scipy.linalg  # here, not at the top: start-up work, kept out of every importer's path

    omega = 2.0 * math.pi * config.natural_frequency_hz
    zeta = config.damping_ratio
    aug = np.zeros((3, 3))
    aug[:2, :2] = [[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]]
    aug[:2, 2] = [0.0, -config.link_length_m]
    phi = scipy.linalg.expm(aug * ts_s)
    (a11, a12), (a21, a22) = phi[:2, :2].tolist()
    b1, b2 = phi[:2, 2].tolist()
    return FlexCoefficients(a11, a12, a21, a22, b1, b2, -omega * omega, -2.0 * zeta * omega, 1.0 / (ts_s * ts_s))


def flex_step(
    c: FlexCoefficients, w: float, v: float, theta: float, theta1: float, theta2: float
) -> tuple[float, float, float]:
    """One sample: the new deflection and its rate from the hub angles theta(k), theta(k-1),
    theta(k-2), and the tip acceleration. Plain arithmetic, so that the tuner compiles it."""
    theta_dd = (theta - 2.0 * theta1 + theta2) * c.inv_ts2
    w_next = c.a11 * w + c.a12 * v + c.b1 * theta_dd
    v_next = c.a21 * w + c.a22 * v + c.b2 * theta_dd
    return w_next, v_next, c.k_w * w_next + c.k_v * v_next


class FlexibleMode:
    def __init__(self, config: FlexConfig, ts_s: float) -> None:
        self.coefficients = flex_coefficients(config, ts_s)
        self.reset()

    def reset(self) -> None:
        self._w = 0.0
        self._v = 0.0
        self._theta1 = 0.0
        self._theta2 = 0.0

    def step(self, theta_rad: float) -> float:
        """Advance by one sample whose hub angle is `theta_rad`; return a_tip (m/s^2)."""
        self._w, self._v, accel = flex_step(self.coefficients, self._w, self._v, theta_rad, self._theta1, self._theta2)
        self._theta2, self._theta1 = self._theta1, theta_rad
        return accel
