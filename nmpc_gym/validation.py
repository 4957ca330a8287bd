"""Argument validators shared by params, envs, agents and the harness.

Every check raises ``ValueError`` naming the argument, the bad value and what would be valid. Real
numbers are Python or numpy reals (``np.float32(0.02)`` is fine); bools, complex numbers, strings and
non-finite values are not.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any

import numpy as np

REAL_KINDS = "iuf"  # numpy dtype kinds of real numbers (bool, complex, str, bytes, object, datetime are not)


def real(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    """A finite real number as a float."""
    if not isinstance(value, numbers.Real) or isinstance(value, (bool, np.bool_)) or not np.isfinite(value):  # type: ignore[call-overload]
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return float(value)


def integer(name: str, value: Any, *, minimum: int | None = None) -> int:
    """An integer (Python or numpy, not bool), optionally >= minimum."""
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def boolean(name: str, value: Any) -> bool:
    """A bool (Python or numpy); strings such as "no" are refused rather than read as True."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, valid: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise ValueError(f"{name} must be one of {list(valid)}, got {value!r}")
    return value


def real_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A finite float64 array from real numbers; complex, string, bytes, object or datetime data raise."""
    arr = np.asarray(value)
    if arr.dtype.kind not in REAL_KINDS:
        raise ValueError(f"{name} must hold real numbers, got dtype {arr.dtype} ({np.array2string(arr, threshold=8)})")
    arr = arr.astype(np.float64, copy=False)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist() if arr.size <= 16 else 'non-finite values'}")
    return arr


def vector(name: str, value: Any, n: int, *, positive: bool = False, nonneg: bool = False) -> np.ndarray:
    """A finite float vector of length n from a real number (broadcast) or n real numbers."""
    try:
        arr = real_array(name, value)
    except ValueError:
        raise ValueError(f"{name} must be a finite real number or {n} finite real numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a number or have shape ({n},), got shape {arr.shape}")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0, got {arr.tolist()}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got {arr.tolist()}")
    return arr.copy()


def parts(config: Any) -> None:
    """Each tuning a config composes (a dataclass field whose default is a dataclass) has that type."""
    for f in dataclasses.fields(config):
        default = f.default
        if dataclasses.is_dataclass(default) and not isinstance(getattr(config, f.name), type(default)):
            raise ValueError(f"{f.name} must be a {type(default).__name__}, got {getattr(config, f.name)!r}")
