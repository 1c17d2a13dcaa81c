"""Checks of user-given settings shared by the API, the command line and ``bench``: one vocabulary of ranges
(:class:`Bounds`), choices (:func:`one_of`), shapes (:func:`as_points`, :func:`transform`), counts
(:func:`at_least`) and option dataclasses checked field by field when built (:class:`Checked`).  Validation
happens once, at the entry points (``register``, the readers, the command line, the config parsers, an
estimator's ``Options``); the code behind them trusts its callers.  It imports nothing from the package (the
ground floor)."""
from __future__ import annotations

import argparse
import math
import os

import numpy as np

__all__ = ["Bounds", "Checked", "NEIGHBOURS", "NON_NEGATIVE", "NON_NEGATIVE_INT", "NUM_CORRESPONDENCES", "POSITIVE",
           "POSITIVE_INT", "RATIO", "as_points", "at_least", "check_fields", "check_scores", "check_threshold",
           "correspondence_points", "integer", "one_of", "only_with", "point_indices", "real_number", "string",
           "transform"]


class Bounds:
    """The allowed values of a numeric option: an argparse ``type=`` and a plain check, written once.

    ``Bounds(int, 1)``: integers >= 1; ``Bounds(float, 0, open_low=True, high=1)``: numbers in (0, 1];
    ``high=math.inf`` admits inf itself (e.g. "always"); :meth:`or_none` admits None too.
    """

    def __init__(self, cast, low, *, open_low: bool = False, high=None, open_high: bool = False):
        self.cast, self.low, self.open_low, self.high, self.open_high = cast, low, open_low, high, open_high
        self.none = False

    def or_none(self) -> "Bounds":
        """The same range, None allowed (an option whose None means "the default rule")."""
        other = Bounds(self.cast, self.low, open_low=self.open_low, high=self.high, open_high=self.open_high)
        other.none = True
        return other

    def describe(self) -> str:
        kind = "an integer" if self.cast is int else "a number"
        if self.high is not None:
            return (f"{kind} in {'(' if self.open_low else '['}{self.low:g}, "
                    f"{self.high:g}{')' if self.open_high else ']'}")
        return f"{kind} {'>' if self.open_low else '>='} {self.low:g}"

    def contains(self, value) -> bool:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            return False
        if self.cast is int and not isinstance(value, (int, np.integer)):
            return False
        if math.isnan(value) or (math.isinf(value) and not (value > 0 and self.high == math.inf)):
            return False
        if value < self.low or (self.open_low and value == self.low):
            return False
        return self.high is None or value < self.high or (value == self.high and not self.open_high)

    def check(self, name: str, value, *, optional: bool = False):
        """``value`` if allowed (``optional``: None too), else ValueError naming ``name`` and the range."""
        optional = optional or self.none
        if not (self.contains(value) or (optional and value is None)):
            raise ValueError(f"{name} must be {self.describe()}{' or None' if optional else ''}, got {value!r}")
        return value

    def __call__(self, text: str):  # argparse: "argument --K: must be an integer >= 3, got '0'"
        try:
            value = self.cast(text)
        except ValueError:
            value = None
        if value is None or not self.contains(value):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}")
        return value


POSITIVE_INT = Bounds(int, 1)  # counts: pairs, workers, steps, limit
NON_NEGATIVE_INT = Bounds(int, 0)  # seeds (numpy's generators take no negative seed), picture counts
POSITIVE = Bounds(float, 0, open_low=True)  # thresholds, voxel sizes
NON_NEGATIVE = Bounds(float, 0)  # a loader's voxel size (0: keep every point)
RATIO = Bounds(float, 0, open_low=True, high=1)  # shares of true matches
NUM_CORRESPONDENCES = Bounds(int, 3)  # every estimator needs at least 3 matches
NEIGHBOURS = Bounds(int, 9)  # neighbours per local quadric (api.register: 8 coefficients + 1)


def one_of(name: str, value, choices):
    """``value`` if it is one of ``choices``, else ValueError naming ``name`` and listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; available: {', '.join(map(str, choices))}")
    return value


def at_least(name: str, count: int, need: int, what: str) -> int:
    """``count`` if it is >= ``need``, else ValueError ``"<name>: <count> <what>, too few (at least <need>)"``
    (too few points in a cloud, matches for a method, clouds for a registration).

    Example:
        >>> at_least("source", 12, 9, "points for k=9 neighbours")
        12
    """
    if count < need:
        raise ValueError(f"{name}: {count} {what}, too few (at least {need})")
    return count


def check_fields(options, spec: dict):
    """``options`` if each field named in ``spec`` is allowed: a :class:`Bounds` (the field's range) or a tuple
    of strings (its choices, :func:`one_of`); else ValueError naming the first field outside."""
    for name, allowed in spec.items():
        value = getattr(options, name)
        if isinstance(allowed, Bounds):
            allowed.check(name, value)
        else:
            one_of(name, value, allowed)
    return options


class Checked:
    """Mixin of an options dataclass: the ``CHECKS`` of its class and of its bases (field -> :class:`Bounds` or
    choices) are verified by :func:`check_fields` when an instance is built, so code given one trusts it."""

    CHECKS = {}

    def __post_init__(self):
        spec = {}
        for cls in reversed(type(self).__mro__):
            spec.update(cls.__dict__.get("CHECKS", {}))
        check_fields(self, spec)


def only_with(option: str, given: bool, allowed: bool, context: str) -> None:
    """ValueError ``"<option>: only with <context>"`` when an option is given where it has no effect."""
    if given and not allowed:
        raise ValueError(f"{option}: only with {context}")


def real_number(x, name: str) -> float:
    """float(x) for a real number (not a string or bool), else TypeError naming ``name``."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(x).__name__} {x!r}")
    return float(x)


def integer(x, name: str) -> int:
    """int(x) for an integer (not a bool or float), else TypeError naming ``name``."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(x).__name__} {x!r}")
    return int(x)


def string(x, name: str) -> str:
    """``x`` if it is a str, else TypeError naming ``name`` (e.g. a path field of untrusted metadata)."""
    if not isinstance(x, str):
        raise TypeError(f"{name} must be a string, got {type(x).__name__} {x!r}")
    return x


def as_points(x, name: str) -> np.ndarray:
    """(N, 3) float64 array from a numpy array, torch tensor or open3d PointCloud (imported lazily)."""
    if isinstance(x, (str, os.PathLike)):  # a common first try; say what works instead of "dtype <U10"
        raise TypeError(f"{name}: got the path {str(x)!r}, not points; read the file first: qreg3d.read_points(path)")
    module = type(x).__module__
    if module.startswith("open3d"):
        x = np.asarray(x.points)
    elif module.startswith("torch"):
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x)
    except Exception as e:  # ragged lists and the like
        raise TypeError(f"{name}: cannot convert {type(x).__name__} to an array ({e})") from None
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name}: expected a real-valued (N, 3) array, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():  # the row test only when needed: .all(axis=1) on (N, 3) costs ~15x as much
        bad = ~np.isfinite(a).all(axis=1)
        raise ValueError(f"{name}: {bad.sum()} point(s) contain NaN or inf (first at row {np.argmax(bad)})")
    if a.size and max(a.max(), -a.min()) > MAX_COORDINATE:
        big = np.abs(a).max(axis=1) > MAX_COORDINATE
        raise ValueError(f"{name}: {big.sum()} point(s) have coordinates too large (first at row {np.argmax(big)}: "
                         f"{np.abs(a[np.argmax(big)]).max():.3g}, more than {MAX_COORDINATE:g}): their squared "
                         "distances cannot be carried through the float32 scoring; rescale the clouds (e.g. to metres)")
    return a


def point_indices(x, n: int, name: str, *, length: int | None = None) -> np.ndarray:
    """(m,) int64 rows of a cloud of ``n`` points (m = ``length`` when given); ValueError naming ``name`` for another
    shape, a non-integer dtype or an index outside [0, n) (Open3D, for one, warns and drops an out-of-range index)."""
    a = np.asarray(x)
    if a.ndim != 1 or not (a.dtype.kind in "iu" or a.size == 0) or length not in (None, a.size):
        want = "a 1-D array" if length is None else f"{length} (one per row)"
        raise ValueError(f"{name} must be {want} of integer point indices, got shape {a.shape} dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= n):
        raise ValueError(f"{name} must lie in [0, {n}) ({n} points), got {a.min()} .. {a.max()}")
    return a.astype(np.int64)


def transform(x, name: str) -> np.ndarray:
    """(4, 4) float64 copy of a finite matrix (a pose, source -> target), else ValueError naming ``name``."""
    try:
        T = np.array(x, dtype=np.float64)
    except (TypeError, ValueError):
        T = None
    if T is None or T.shape != (4, 4) or not np.isfinite(T).all():
        got = (f"{type(x).__name__} {x!r}"[:80] if T is None else f"shape {T.shape}" if T.shape != (4, 4)
               else "NaN or inf")
        raise ValueError(f"{name}: expected a finite (4, 4) matrix, got {got}")
    return T


def correspondence_points(correspondences, source: np.ndarray, target: np.ndarray):
    """(p, q) coordinates (K, 3) float64 from (K, 2) int (source index, target index) rows or a pair
    ``(source_points (K, 3), target_points (K, 3))``; ``source`` (N, 3), ``target`` (M, 3) already checked."""
    if isinstance(correspondences, (tuple, list)) and len(correspondences) == 2:
        p = as_points(correspondences[0], "correspondences[0] (source points)")
        q = as_points(correspondences[1], "correspondences[1] (target points)")
        if len(p) != len(q):
            raise ValueError(f"correspondences: {len(p)} source points but {len(q)} target points")
        return p, q
    c = np.asarray(correspondences.detach().cpu().numpy() if type(correspondences).__module__.startswith("torch")
                   else correspondences)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"correspondences: expected (K, 2) index pairs or a (source_points, target_points) "
                         f"pair, got an array of shape {c.shape}")
    if c.dtype.kind not in "iu":
        raise TypeError(f"correspondences: index pairs must be integers, got dtype {c.dtype}; "
                        f"pass (source_points, target_points) for coordinates")
    for col, cloud, side in ((0, source, "source"), (1, target, "target")):
        out = (c[:, col] < 0) | (c[:, col] >= len(cloud))
        if out.any():
            i = int(np.argmax(out))
            raise ValueError(f"correspondences: {out.sum()} {side} index(es) out of range [0, {len(cloud)}), "
                             f"first at row {i}: {c[i, col]}")
    return source[c[:, 0]], target[c[:, 1]]


# Scoring sums the match weights in float32 (max 3.4e38) and squares thresholds (float64 max 1.8e308, float32
# 3.4e38 for tau^2): inputs outside these ranges would overflow inside the scoring instead of being refused here.
MAX_SCORE_SUM = 1e30
THRESHOLD_RANGE = (1e-15, 1e15)
MAX_COORDINATE = 1e15  # |coordinate| (the threshold's bound): differences squared stay under float32's 3.4e38


def check_threshold(x, name: str = "inlier_threshold") -> float:
    """A positive finite distance inside ``THRESHOLD_RANGE`` (its square must survive float32), else ValueError.

    Example:
        >>> check_threshold(0.05)
        0.05
    """
    x = real_number(x, name)
    low, high = THRESHOLD_RANGE
    if not np.isfinite(x) or x <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    if not low <= x <= high:
        raise ValueError(f"{name}={x:g} is outside [{low:g}, {high:g}]: its square cannot be carried through the "
                         "float32 scoring; rescale the clouds (e.g. to metres)")
    return x


def check_scores(scores, num: int) -> np.ndarray | None:
    """(num,) float64 non-negative finite match confidences, or None; ValueError naming the problem.

    Their sum may not exceed ``MAX_SCORE_SUM`` (the scoring adds them up in float32)."""
    if scores is None:
        return None
    scores = np.asarray(scores, dtype=np.float64).reshape(-1) if np.ndim(scores) else None
    if scores is None or len(scores) != num:
        raise ValueError(f"scores: expected shape ({num},), got {np.shape(scores)}")
    if not np.isfinite(scores).all() or (scores < 0).any():
        raise ValueError("scores: must be finite and non-negative")
    if scores.sum() > MAX_SCORE_SUM:
        raise ValueError(f"scores: their sum {scores.sum():.3g} exceeds {MAX_SCORE_SUM:g}, more than the float32 "
                         "scoring can add up; divide them by their maximum (only their ratios matter)")
    return scores

