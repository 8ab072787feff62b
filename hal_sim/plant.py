"""The ARX plant stepped one sample at a time, in plain floats (the hot path of the simulated
rig: for orders 2..10 a Python loop over lists beats numpy's per-call overhead).

At sample k the plant holds y(k); `step(u)` applies u(k) for one period and returns y(k+1). The
step is ufmd.rig_model.arx_step, the one the tuner compiles; it gives exactly
`ArxModel.simulate` (scipy.signal.lfilter's recursion) for the same input.
"""

from __future__ import annotations

from ufmd.arx import ArxModel
from ufmd.rig_model import arx_coefficients, arx_history_lengths, arx_step


class ArxPlant:
    def __init__(self, model: ArxModel) -> None:
        self.model = model
        self._coefficients = arx_coefficients(model)
        y_length, u_length = arx_history_lengths(model)
        self._y = [0.0] * y_length  # y(k), y(k-1), ...
        self._u = [0.0] * u_length  # u(k), u(k-1), ...
        self.y = 0.0

    def step(self, u_volts: float) -> float:
        self.y = arx_step(self._coefficients, self._y, self._u, u_volts)
        return self.y

    def reset(self) -> None:
        for history in (self._y, self._u):
            for i in range(len(history)):
                history[i] = 0.0
        self.y = 0.0
