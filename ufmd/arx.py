"""ARX models of hub angle from motor voltage.

One convention for the whole project, MATLAB's: A(q) y(k) = B(q) u(k - nk) + e(k), so

    y(k) = -a1 y(k-1) - ... - a_na y(k-na) + b1 u(k-nk) + ... + b_nb u(k-nk-nb+1) + e(k).

The sampling period is part of every model: a model is only meaningful at its own rate, and
`resampled` is the one correct way (zero-order hold) to run it at another.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ufmd.textfile import read_text, toml_tables
from ufmd.typed import ConfigError, number, shown


class ModelError(ValueError):
    """A model file or preset is malformed, or an operation is undefined for this model."""


class ModelWarning(UserWarning):
    """A model loaded fine but is unstable, or its stability hangs on rounding."""


#: The longest input delay a model may have (a file's `nk`; the delay's zeros are allocated).
MAX_DELAY_SAMPLES = 10_000

#: Relative perturbation used to judge whether a stability verdict survives rounding of the
#: printed coefficients (four significant digits, as in the paper).
ROUNDING_RELATIVE = 1e-4


@dataclass(frozen=True)
class ArxModel:
    a: tuple[float, ...]
    b: tuple[float, ...]
    nk: int = 1
    ts_s: float = 0.01
    name: str = ""
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _finite_tuple(self.a, "a"))
        object.__setattr__(self, "b", _finite_tuple(self.b, "b"))
        if len(self.b) == 0:
            raise ModelError("b: an ARX model needs at least one input coefficient")
        if not isinstance(self.nk, int) or isinstance(self.nk, bool) or not 0 <= self.nk <= MAX_DELAY_SAMPLES:
            raise ModelError(f"nk = {shown(self.nk)}: expected an integer delay of 0 .. {MAX_DELAY_SAMPLES} samples")
        try:
            ts_s = number(self.ts_s, "ts_s")
        except ConfigError:  # not a finite number: refused below with the value
            ts_s = math.nan
        if not ts_s > 0:
            raise ModelError(f"ts_s = {shown(self.ts_s)}: expected a sampling period > 0 in seconds")
        object.__setattr__(self, "ts_s", ts_s)

    @property
    def na(self) -> int:
        return len(self.a)

    @property
    def nb(self) -> int:
        return len(self.b)

    @property
    def denominator(self) -> np.ndarray:
        """A(q) as coefficients of 1, q^-1, q^-2, ... (the form `scipy.signal.lfilter` takes)."""
        return np.concatenate(([1.0], self.a))

    @property
    def numerator(self) -> np.ndarray:
        """q^-nk B(q) as coefficients of 1, q^-1, q^-2, ..."""
        return np.concatenate((np.zeros(self.nk), self.b))

    @property
    def parameters(self) -> np.ndarray:
        """theta = [a1..a_na, b1..b_nb], the vector the regression of `regressors` multiplies."""
        return np.concatenate((self.a, self.b))

    @classmethod
    def from_parameters(
        cls, theta: np.ndarray, na: int, nk: int = 1, ts_s: float = 0.01, name: str = "", source: str = ""
    ) -> ArxModel:
        """The model whose `parameters` are theta = [a1..a_na, b1..b_nb] (nb = len(theta) - na)."""
        theta = np.asarray(theta, dtype=float)
        if theta.ndim != 1 or not 0 <= na < len(theta):
            raise ModelError(f"theta of shape {theta.shape} cannot hold na = {na} a- and at least one b-coefficient")
        return cls(tuple(theta[:na]), tuple(theta[na:]), nk, ts_s, name, source)

    def with_parameters(self, theta: np.ndarray, name: str = "") -> ArxModel:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.na + self.nb,):
            raise ModelError(f"theta has shape {theta.shape}, expected ({self.na + self.nb},)")
        return ArxModel(tuple(theta[: self.na]), tuple(theta[self.na :]), self.nk, self.ts_s, name)

    # -- behaviour ---------------------------------------------------------------------------

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Free-run output from rest (noise-free): what the plant does with input `u`, as
        `scipy.signal.lfilter(numerator, denominator, u)` gives it."""
        u = np.asarray(u, dtype=float)
        if u.ndim != 1:
            raise ModelError(f"u has shape {u.shape}: a free run takes one input signal")
        return _all_pole_response(np.asarray(self.a), np.convolve(u, self.numerator)[: len(u)])

    def predict(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One-step-ahead prediction from measured past outputs (zero before the record starts)."""
        return regressors(u, y, self.na, self.nb, self.nk) @ self.parameters

    def poles(self) -> np.ndarray:
        return np.roots(self.denominator) if self.na else np.zeros(0, dtype=complex)

    def zeros(self) -> np.ndarray:
        b = np.trim_zeros(np.asarray(self.b), "f")
        return np.roots(b) if len(b) > 1 else np.zeros(0, dtype=complex)

    def max_pole_magnitude(self) -> float:
        poles = self.poles()
        return float(np.max(np.abs(poles))) if len(poles) else 0.0

    def is_stable(self) -> bool:
        return self.max_pole_magnitude() < 1.0

    def dc_gain(self) -> float:
        """Steady-state gain in rad/V; infinite for an exact integrator."""
        den = float(np.sum(self.denominator))
        return math.inf if den == 0.0 else float(np.sum(self.b)) / den

    def stability_hangs_on_rounding(self, relative: float = ROUNDING_RELATIVE) -> bool:
        """True when perturbing each a_i by `relative`·|a_i| can move a pole across |z| = 1."""
        if self.na == 0:
            return False
        rng = np.random.default_rng(0)
        base = np.asarray(self.a)
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * self.na)).reshape(self.na, -1).T
        if len(signs) > 64:
            signs = rng.choice([-1.0, 1.0], size=(64, self.na))
        stable = self.is_stable()
        for s in signs:
            a = base * (1.0 + relative * s)
            if (np.max(np.abs(np.roots(np.concatenate(([1.0], a))))) < 1.0) != stable:
                return True
        return False

    def stability_text(self) -> str:
        mags = ", ".join(f"{abs(p):.4f}" for p in self.poles())
        verdict = "stable" if self.is_stable() else "UNSTABLE"
        return f"{verdict}: pole magnitudes {mags or 'none'}"

    def resampled(self, ts_s: float) -> ArxModel:
        """The same plant seen through a zero-order hold at period `ts_s`.

        Goes through the continuous-time equivalent (matrix logarithm of the augmented
        state-space matrix), so it is exact for a plant driven by a ZOH, and refuses models that
        have no continuous-time equivalent (poles on the negative real axis or at zero).
        """
        if math.isclose(ts_s, self.ts_s, rel_tol=1e-12):
            return self
        if not (math.isfinite(ts_s) and ts_s > 0):
            raise ModelError(f"ts_s = {ts_s!r}: expected a period > 0 in seconds")
        if self.nk < 1:
            raise ModelError("a model with direct feedthrough (nk = 0) cannot be resampled by ZOH")
        extra_delay_s = (self.nk - 1) * self.ts_s
        new_delay = extra_delay_s / ts_s
        if not math.isclose(new_delay, round(new_delay), abs_tol=1e-9):
            raise ModelError(
                f"the model's dead time {extra_delay_s:g} s is not a whole number of periods of {ts_s:g} s"
            )
        if self.nb > self.na:
            raise ModelError(
                f"ARX({self.na},{self.nb}) has poles at z = 0 (nb > na) and no continuous-time "
                "equivalent: identify it at the loop's period instead"
            )
        import scipy.linalg  # here, not at the top: only a run at another period pays for it

        n = self.na
        phi = np.zeros((n + 1, n + 1))  # the ZOH-augmented state transition of the companion form
        phi[0, :n] = -np.asarray(self.a)
        phi[1:n, : n - 1] = np.eye(n - 1)
        phi[0, n] = 1.0
        phi[n, n] = 1.0
        c_row = np.zeros(n)
        c_row[: self.nb] = self.b
        log_phi = scipy.linalg.logm(phi)
        if np.max(np.abs(np.imag(log_phi))) > 1e-9 or not np.all(np.isfinite(log_phi)):
            raise ModelError(
                f"poles {np.round(self.poles(), 4).tolist()} have no real continuous-time "
                "equivalent, so ZOH resampling is undefined for this model"
            )
        phi_new = scipy.linalg.expm(np.real(log_phi) * (ts_s / self.ts_s))
        den_new, num_new = _transfer_function(phi_new[:n, :n], phi_new[:n, n], c_row)
        return ArxModel(
            a=tuple(den_new[1:] / den_new[0]),
            b=tuple(num_new[1:] / den_new[0]),
            nk=1 + int(round(new_delay)),
            ts_s=ts_s,
            name=f"{self.name}@{ts_s:g}s" if self.name else "",
            source=f"ZOH resampling of {self.name or 'a model'} from {self.ts_s:g} s",
        )

    # -- files -------------------------------------------------------------------------------

    def to_toml(self) -> str:
        lines = [
            "# ufmd ARX model: A(q) y(k) = B(q) u(k - nk) + e(k)",
            "# y(k) = -a1 y(k-1) - ... + b1 u(k-nk) + ...; y: hub angle (rad), u: motor voltage (V)",
            f"name = {_toml_str(self.name)}",
        ]
        if self.source:
            lines.append(f"source = {_toml_str(self.source)}")
        lines += [
            f"ts_s = {self.ts_s!r}",
            f"nk = {self.nk}",
            "a = [" + ", ".join(repr(float(x)) for x in self.a) + "]",
            "b = [" + ", ".join(repr(float(x)) for x in self.b) + "]",
        ]
        return "\n".join(lines) + "\n"

    def save(self, path: Path) -> None:
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_toml())
        tmp.replace(path)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str) -> ArxModel:
        allowed = {"name", "source", "ts_s", "nk", "a", "b"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ModelError(f"{where}: unknown key(s) {unknown}; expected {sorted(allowed)}")
        for key in ("a", "b", "ts_s"):
            if key not in data:
                raise ModelError(f"{where}: missing key '{key}'")
        for key in ("a", "b"):
            if not isinstance(data[key], list):
                raise ModelError(f"{where}: {key} = {shown(data[key])}: expected a list of numbers")
        try:
            return cls(
                a=tuple(data["a"]),
                b=tuple(data["b"]),
                nk=data.get("nk", 1),
                ts_s=data["ts_s"],
                name=str(data.get("name", "")),
                source=str(data.get("source", "")),
            )
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None

    @classmethod
    def from_toml(cls, text: str, where: str = "<model>") -> ArxModel:
        return cls.from_mapping(toml_tables(text, where, ModelError), where)


def _transfer_function(a_mat: np.ndarray, b_col: np.ndarray, c_row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Denominator and numerator (in q^-1, the numerator leading with its ZOH zero) of the
    single-input single-output system x+ = A x + b u, y = c x: det(zI - A) and
    det(zI - A + b c) - det(zI - A), as scipy.signal.ss2tf computes them."""
    den = np.poly(a_mat)
    num = np.poly(a_mat - np.outer(b_col, c_row)) - den
    return den, num


def regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> np.ndarray:
    """The ARX regression matrix Phi, so that y(k) = Phi[k] @ theta + e(k).

    Row k holds [-y(k-1) .. -y(k-na), u(k-nk) .. u(k-nk-nb+1)], with samples before the record
    taken as zero (the convention of `predict`; identification drops the first rows itself).
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"u and y must be 1-D and of equal length, got {u.shape} and {y.shape}")
    n = len(y)
    phi = np.zeros((n, na + nb))
    for i in range(1, na + 1):
        phi[i:, i - 1] = -y[: n - i]
    for j in range(nb):
        lag = nk + j
        if lag < n:
            phi[lag:, na + j] = u[: n - lag]
    return phi


def regression_start(na: int, nb: int, nk: int) -> int:
    """The first row of `regressors` whose lagged samples all lie inside the record."""
    return max(na, nk + nb - 1, 0)


def measured_rows(y: np.ndarray, na: int, nb: int, nk: int) -> np.ndarray:
    """The rows of `regressors` that can be used: from `regression_start` on, with y(k) and its
    na lags all measured (a NaN output is a sample the rig did not measure; the input is always
    known, the DAC holding its last value through a missed cycle)."""
    measured = np.isfinite(np.asarray(y, dtype=float))
    rows = measured.copy()
    for i in range(1, na + 1):
        rows[i:] &= measured[:-i]
    rows[: min(regression_start(na, nb, nk), len(rows))] = False
    return rows


#: Samples per block of `_blocked_response`: long enough that the blocks' sequential part is
#: short, short enough that the block matrix (its square) stays small.
FREE_RUN_BLOCK_SAMPLES = 128

#: How far a free run may miss its difference equation, in units of the rounding of the
#: equation's own terms (eps * (|x(k)| + |y(k)| + sum |a_i y(k-i)|)); the sample-by-sample
#: recursion misses it by less than one such unit.
RESIDUAL_ROUNDING_UNITS = 2.0

#: An output beyond this has no use but to say the model is unstable; a free run may overflow
#: (become inf or nan) once its outputs have passed it, whichever way it is computed.
OVERFLOWING_OUTPUT = 1e250


def _all_pole_response(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """y(k) = x(k) - a1 y(k-1) - ... - a_na y(k-na) from rest, to the accuracy of the
    sample-by-sample recursion scipy.signal.lfilter runs (done here because importing
    scipy.signal costs the identify command about a second).

    The blocked solve is fast but its rounding grows with the block's response to its starting
    state, which for clustered poles near or beyond the unit circle is large. One step of
    iterative refinement brings it back to the recursion's accuracy for every model whose block
    responses are not hopeless; the residual then says whether it did, and the plain recursion
    answers the rest.
    """
    na, n = len(a), len(x)
    if na == 0 or n == 0:
        return x.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        y = _blocked_response(a, x)
        y += _blocked_response(a, _residual(a, x, y))
        if _solves_to_rounding(a, x, y):
            return y
    return _sample_recursion(a, x)


def _residual(a: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x(k) - (y(k) + a1 y(k-1) + ... + a_na y(k-na)): how far y misses the equation."""
    return x - np.convolve(np.concatenate(([1.0], a)), y)[: len(x)]


def _solves_to_rounding(a: np.ndarray, x: np.ndarray, y: np.ndarray) -> bool:
    """Whether y meets its equation to rounding at every sample before the first that
    overflowed, and overflowed only beyond `OVERFLOWING_OUTPUT`."""
    finite = np.isfinite(y)
    end = len(y) if finite.all() else int(np.argmin(finite))
    if end < len(y) and not np.max(np.abs(y[:end]), initial=0.0) > OVERFLOWING_OUTPUT:
        return False
    x, y = x[:end], y[:end]
    terms = np.abs(x) + np.convolve(np.concatenate(([1.0], np.abs(a))), np.abs(y))[:end]
    allowed = RESIDUAL_ROUNDING_UNITS * np.finfo(float).eps * terms
    return bool(np.all(np.abs(_residual(a, x, y)) <= allowed))


def _sample_recursion(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    na = len(a)
    reversed_a = [float(v) for v in a[::-1]]
    y = [0.0] * (na + len(x))
    for k, x_k in enumerate(x.tolist()):
        total = x_k
        for a_i, y_past in zip(reversed_a, y[k : k + na]):
            total -= a_i * y_past
        y[na + k] = total
    return np.array(y[na:])


def _blocked_response(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The all-pole response one block of K samples at a time.

    Within a block, y = T x + G s: T is the lower-triangular Toeplitz matrix of the impulse
    response over K samples, G the response to the block's starting state s (the last na outputs
    before it). So the whole record's zero-state parts are one matrix product and only the
    states go block by block.
    """
    na, n = len(a), len(x)
    k = max(FREE_RUN_BLOCK_SAMPLES, na)
    impulse, from_state = _block_responses(a, k)
    offsets = np.subtract.outer(np.arange(k), np.arange(k))
    toeplitz = np.where(offsets >= 0, impulse[np.maximum(offsets, 0)], 0.0)
    blocks = -(-n // k)
    padded = np.zeros(blocks * k)
    padded[:n] = x
    y = padded.reshape(blocks, k) @ toeplitz.T
    for j in range(1, blocks):
        y[j] += from_state @ y[j - 1, ::-1][:na]
    return y.reshape(-1)[:n]


def _block_responses(a: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Over k samples of y(j) = x(j) - sum a_i y(j-i): the response to a unit impulse at j = 0,
    and (column m-1) the response to y(-m) = 1 with no input."""
    na = len(a)
    history = np.zeros((na + k, na + 1))  # rows: y(-na) .. y(-1), then y(0) .. y(k-1)
    history[na - np.arange(1, na + 1), np.arange(1, na + 1)] = 1.0
    reversed_a = a[::-1]
    for j in range(k):
        history[na + j] = -(reversed_a @ history[j : na + j])
        if j == 0:
            history[na, 0] += 1.0
    return history[na:, 0], history[na:, 1:]


def _finite_tuple(values: Any, key: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer too large for a float
        raise ModelError(f"{key} = {shown(values)}: expected a list of finite numbers") from None
    if not all(math.isfinite(v) for v in out):
        raise ModelError(f"{key} = {list(out)}: coefficients must be finite")
    return out


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


# -- the paper's models --------------------------------------------------------------------------

PAPER_FPA2 = ArxModel(
    a=(-1.925, 0.9251),
    b=(0.0003741, 0.0007799),
    nk=1,
    ts_s=0.01,
    name="paper-fpa2",
    source="FPA ARX(2) of the study, as printed; Ts not stated there, 0.01 s assumed",
)

#: Kept to show what the study printed, not to run: as printed its poles lie outside the unit
#: circle (magnitudes 1.357, 1.357, 0.151), although the study calls the model stable; loading it
#: warns so. Four printed digits are not enough to pin down a near-integrator.
PAPER_CSA3 = ArxModel(
    a=(-2.206, 1.484, 0.2782),
    b=(0.0005882, 0.0003957, 1.537e-5),
    nk=1,
    ts_s=0.01,
    name="paper-csa3",
    source="CSA ARX(3) of the study, as printed (unstable as printed); Ts not stated there, 0.01 s assumed",
)

PRESETS: Mapping[str, ArxModel] = {model.name: model for model in (PAPER_FPA2, PAPER_CSA3)}


def check_model(model: ArxModel, where: str) -> None:
    """Warn (ModelWarning) about what a user must know before trusting a model."""
    if not model.is_stable():
        warnings.warn(f"{where}: model is {model.stability_text()}", ModelWarning, stacklevel=2)
    elif model.stability_hangs_on_rounding():
        warnings.warn(
            f"{where}: {model.stability_text()}, but a relative change of {ROUNDING_RELATIVE:g} in "
            "its a-coefficients can move a pole across the unit circle: printed digits are not "
            "enough to decide its stability",
            ModelWarning,
            stacklevel=2,
        )


def load_model(spec: str | Path) -> ArxModel:
    """A preset by name, or a model file by path; warns as `check_model` does."""
    spec_text = str(spec)
    if spec_text in PRESETS:
        model = PRESETS[spec_text]
        check_model(model, f"preset '{spec_text}'")
        return model
    path = Path(spec)
    if not path.exists():
        raise ModelError(
            f"{spec_text}: neither a preset ({', '.join(sorted(PRESETS))}) nor an existing file"
        )
    model = ArxModel.from_toml(read_text(path, ModelError), str(path))
    check_model(model, str(path))
    return model
