"""Records kept as variables: MATLAB .mat files of every version (v4 to v7 through scipy.io,
v7.3, which is HDF5, through h5py) and NumPy .npz archives.

Signals are the columns of one matrix (`--var`, or the only one), or one vector variable each;
scalar and text variables are the record's metadata (ufmd.ident.metadata). A v7.3 file holds
each variable as a dataset transposed (HDF5 is row-major, MATLAB column-major) and tagged with
its MATLAB class; cells and structs are references and groups, which are not signals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ufmd.ident.metadata import DataError, Metadata, metadata_of, period_key
from ufmd.ident.tables import ArrayColumn, Table

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: Where an HDF5 file may start: after a user block of 512 bytes (MATLAB's) or a larger power of two.
HDF5_OFFSETS = (0, 512, 1024, 2048)
NUMERIC_KINDS = "fiu"


def read_mat(path: Path, variable: str | None, named: list[str]) -> Table:
    if _is_hdf5(path):
        return _table(path, _mat73_variables(path), variable, named)
    import scipy.io  # here: only a .mat file pays for it

    try:
        variables = {k: v for k, v in scipy.io.loadmat(path, squeeze_me=False).items() if not k.startswith("__")}
    except Exception as exc:  # a damaged file raises anything from ValueError to struct.error
        raise DataError(f"{path}: not a MATLAB file scipy can read (v4 to v7): {type(exc).__name__}: {exc}") from None
    return _table(path, variables, variable, named)


def read_npz(path: Path, variable: str | None, named: list[str]) -> Table:
    try:
        with np.load(path, allow_pickle=False) as archive:
            variables = {k: archive[k] for k in archive.files}
    except Exception as exc:  # a damaged archive raises zipfile, OS, value and EOF errors alike
        raise DataError(f"{path}: not a NumPy .npz archive: {type(exc).__name__}: {exc}") from None
    return _table(path, variables, variable, named)


def _is_hdf5(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(HDF5_OFFSETS[-1] + len(HDF5_SIGNATURE))
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror}") from None
    return any(head[o : o + len(HDF5_SIGNATURE)] == HDF5_SIGNATURE for o in HDF5_OFFSETS)


def _mat73_variables(path: Path) -> dict[str, np.ndarray]:
    import h5py  # here: only a v7.3 file pays for it

    try:
        with h5py.File(path, "r") as f:
            return {name: _mat73_value(item) for name, item in f.items() if not name.startswith("#")}
    except Exception as exc:  # h5py raises OS, key, type and value errors on a damaged file
        raise DataError(f"{path}: not a MATLAB v7.3 (HDF5) file h5py can read: {type(exc).__name__}: {exc}") from None


def _mat73_value(item: Any) -> np.ndarray:
    """A v7.3 variable in MATLAB's shape; an object array for a cell, struct or object."""
    shape = getattr(item, "shape", None)
    if shape is None:  # a group: a struct or an object
        return np.array(None, dtype=object)
    kind = item.attrs.get("MATLAB_class", b"")
    kind = kind.decode("ascii", "replace") if isinstance(kind, bytes) else str(kind)
    if item.attrs.get("MATLAB_empty", 0):
        return np.zeros((0, 0))
    value = np.asarray(item[()])
    if kind == "char" and value.dtype.kind in "ui":
        return np.array("".join(chr(c) for c in value.ravel()))
    if value.dtype.kind not in NUMERIC_KINDS:
        return np.array(None, dtype=object)
    return value.T


def _table(path: Path, variables: Mapping[str, np.ndarray], variable: str | None, named: list[str]) -> Table:
    """Columns of one matrix (`variable`, or the only one), or one vector variable per signal."""
    numeric = {k: v for k, v in variables.items() if isinstance(v, np.ndarray) and v.dtype.kind in NUMERIC_KINDS}
    metadata = _metadata(path, variables, numeric)
    vectors = {k: v.ravel().astype(float) for k, v in numeric.items() if v.size > 1 and v.size == max(v.shape)}
    matrices = [k for k, v in numeric.items() if v.ndim == 2 and min(v.shape) > 1]
    named = named + [n for n in (metadata.input, metadata.output) if n and variable is None]
    if variable is not None:
        return Table(_matrix_columns(path, variables, variable), metadata)
    if named or (not matrices and len(vectors) >= 2):
        missing = [name for name in named if name not in vectors]
        if missing:
            raise DataError(f"{path}: no vector variable(s) {missing}; the file holds {_describe(variables)}")
        return Table(tuple(ArrayColumn(k, v) for k, v in vectors.items()), metadata)
    if len(matrices) == 1:
        return Table(_matrix_columns(path, variables, matrices[0]), metadata)
    raise DataError(
        f"{path}: choose the matrix with --var (and its columns with --input/--output), or vector variables by "
        f"name; the file holds {_describe(variables)}"
    )


def _metadata(path: Path, variables: Mapping[str, np.ndarray], numeric: Mapping[str, np.ndarray]) -> Metadata:
    pairs = [(k, str(v.ravel()[0]), f"variable '{k}'") for k, v in variables.items()
             if isinstance(v, np.ndarray) and v.dtype.kind == "U" and v.size == 1]
    pairs += [(k, repr(float(v.ravel()[0])), f"variable '{k}'") for k, v in numeric.items()
              if v.size == 1 and period_key(k) is not None]
    return metadata_of(path, pairs)


def _describe(variables: Mapping[str, object]) -> str:
    return ", ".join(f"'{k}' {np.shape(v)}" for k, v in variables.items()) or "nothing"


def _matrix_columns(path: Path, variables: Mapping[str, np.ndarray], name: str) -> tuple[ArrayColumn, ...]:
    if name not in variables:
        raise DataError(f"{path}: no variable '{name}'; the file holds {_describe(variables)}")
    value = variables[name]
    if not isinstance(value, np.ndarray) or value.dtype.kind not in NUMERIC_KINDS or value.ndim != 2:
        kind = getattr(getattr(value, "dtype", None), "kind", "")
        what = "a MATLAB object, cell or struct" if kind in ("O", "V") else f"of shape {np.shape(value)}"
        raise DataError(f"{path}: variable '{name}' is not a numeric matrix: it is {what}; save u and y as plain numbers")
    matrix = value.astype(float)
    if matrix.shape[0] < matrix.shape[1]:
        matrix = matrix.T
    return tuple(ArrayColumn(f"{name}[:, {i}]", matrix[:, i].copy()) for i in range(matrix.shape[1]))
