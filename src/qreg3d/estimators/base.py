"""The interface every estimator implements: a :class:`Problem` in, an :class:`Estimate` out.

An estimator is a class with a ``name``, an ``Options`` dataclass of its own keyword arguments (with
documented defaults), ``min_correspondences``, and ``estimate(problem, options) -> Estimate``.
``qreg3d.register`` validates the input, builds the Problem, checks the options against
``Options`` and turns the Estimate into a :class:`~qreg3d.api.RegistrationResult`.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..checks import as_points, at_least
from ..core.scoring import Residuals, residuals_of
from ..core.surface import neighbourhoods, unique_rows


@dataclass
class Problem:
    """Validated registration input, float64 numpy, all in the clouds' own frames.

    Attributes:
        source: (N, 3) source cloud.  target: (M, 3) target cloud.
        p: (K, 3) source side of each correspondence.  q: (K, 3) target side.
        scores: (K,) match confidences or None.
        threshold: inlier distance (units of the clouds).
        k: neighbourhood size for local surface fits.  seed: seed of any randomised step.
        source_tree, target_tree: kd-trees of the clouds, built once per registration.
        :meth:`neighbours` gives the k-neighbourhoods of the matched points, also computed once, and
        :meth:`patches` their points.
    """

    source: np.ndarray
    target: np.ndarray
    p: np.ndarray
    q: np.ndarray
    scores: np.ndarray | None
    threshold: float
    k: int
    seed: int
    source_tree: cKDTree
    target_tree: cKDTree
    _neighbours: dict = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:  # the arrays and trees would fill the screen
        return (f"Problem(K={len(self.p)}, source={len(self.source)} points, target={len(self.target)} points, "
                f"threshold={self.threshold:.4g}, k={self.k}, seed={self.seed}, "
                f"scores={'given' if self.scores is not None else 'none'})")

    def unique(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(first (U,), inverse (K,)) int64: the matched points of a side (p for ``"source"``, q for ``"target"``)
        without repeats, ``centres[first][inverse] == centres``; a point matched several times (large K on a
        small cloud) then gets one neighbourhood query and one surface fit."""
        key = "unique " + side
        if key not in self._neighbours:
            self._neighbours[key] = unique_rows(self.p if side == "source" else self.q)
        return self._neighbours[key]

    def neighbours(self, side: str, unique: bool = False) -> np.ndarray:
        """(K, k) int64 indices of the k nearest points of the cloud around each p (``side="source"``) or q
        (``"target"``); computed once per registration (one query per distinct point) and shared by the estimator
        and the trust assessment.  ``unique=True``: the (U, k) rows of the distinct points of :meth:`unique`."""
        if side not in self._neighbours:
            cloud, tree, centres = ((self.source, self.source_tree, self.p) if side == "source"
                                    else (self.target, self.target_tree, self.q))
            self._neighbours[side] = neighbourhoods(cloud, centres[self.unique(side)[0]], self.k, tree)[0]
        return self._neighbours[side] if unique else self._neighbours[side][self.unique(side)[1]]

    def patches(self, side: str) -> np.ndarray:
        """(U, k, 3) float64 neighbourhood points of the distinct matched points of a side (the rows of
        :meth:`neighbours` with ``unique=True``), gathered once and shared by the surface fits and the trust
        assessment's normals."""
        key = "patches " + side
        if key not in self._neighbours:
            cloud = self.source if side == "source" else self.target
            self._neighbours[key] = cloud[self.neighbours(side, unique=True)]
        return self._neighbours[key]

    def weights(self, use_scores: bool = True) -> np.ndarray | None:
        """The (K,) inlier weights of an estimator with a ``use_scores`` option: the match scores when asked for
        and given, else None (every inlier counts 1)."""
        return self.scores if (use_scores and self.scores is not None) else None


@contextmanager
def timed(timings: dict, stage: str):
    """``with timed(timings, "scoring"): ...`` stores the block's wall time in seconds as ``timings[stage]``."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = time.perf_counter() - t0


@dataclass(frozen=True)
class Hypotheses:
    """The scored hypotheses an estimator competed its pose against, for the trust step's runner-up
    (:func:`qreg3d.core.confidence.support_and_runner_up`).

    Attributes:
        R: (H, 3, 3), t: (H, 3) hypotheses source -> target.  support: (H,) their support.
        weights: (K,) the inlier weights behind ``support`` (match scores), or None: every inlier counts 1.
    """

    R: np.ndarray
    t: np.ndarray
    support: np.ndarray
    weights: np.ndarray | None = None


@dataclass
class Estimate:
    """What an estimator returns: a pose source -> target and how it got there; judging it is left to the trust
    step (:func:`qreg3d.core.verdict.judge`), which needs only what this carries.

    Attributes:
        R: (3, 3) rotation, t: (3,) translation, with ``x_target = R x_source + t``.
        num_hypotheses: hypotheses actually scored.
        timings: stage name -> seconds.
        diagnostics: estimator-specific counts (filters, iterations, ...), JSON-serialisable.
        message: why the pose cannot be trusted, or "" when the estimator has no such concern.
        hypotheses: the competing :class:`Hypotheses` (for the runner-up support); None when the estimator has none.
        residuals: the pose's :class:`~qreg3d.core.scoring.Residuals` on the matches, given by the estimator
            when it has them, else filled once by :meth:`with_residuals` (``qreg3d.register``).
    """

    R: np.ndarray
    t: np.ndarray
    num_hypotheses: int
    timings: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    message: str = ""
    hypotheses: Hypotheses | None = None
    residuals: Residuals | None = None

    def __repr__(self) -> str:
        return (f"Estimate(num_hypotheses={self.num_hypotheses}, "
                f"hypotheses={'none' if self.hypotheses is None else len(self.hypotheses.R)}, "
                f"residuals={'none' if self.residuals is None else 'given'}, message={self.message!r})")

    def with_residuals(self, problem: Problem) -> Residuals:
        """The pose's residuals on ``problem``'s matches, computed on the first call only (the one computation of
        a registration: the result's inliers and the trust step share it)."""
        if self.residuals is None:
            self.residuals = residuals_of(self.R, self.t, problem.p, problem.q)
        return self.residuals


@dataclass
class RawScanResult:
    """What a peer's own raw-scan pipeline (an estimator's ``register_clouds(source, target, voxel, options)``,
    run by ``qreg3d bench --correspondences raw``) returns: the fields of :class:`~qreg3d.api.RegistrationResult`
    a scan-to-scan peer has (same names and meanings).

    Attributes:
        transformation: (4, 4) float64 source -> target.  timings: stage -> seconds (incl. "total").
        method: the estimator's name.  reliable: the peer's own success flag; ``message`` says why when False.
        diagnostics: the peer's counts and settings.
    """

    transformation: np.ndarray
    timings: dict
    method: str
    reliable: bool = True
    message: str = ""
    diagnostics: dict = field(default_factory=dict)


def raw_scan_points(x, side: str, dtype=np.float64) -> np.ndarray:
    """(N, 3) contiguous ``dtype`` array of finite points, N >= 1, for a peer's raw-scan pipeline (its entry
    point); ValueError naming ``side`` otherwise (:func:`qreg3d.checks.as_points`)."""
    x = as_points(x, side)
    at_least(side, len(x), 1, "points")
    return np.ascontiguousarray(x, dtype=dtype)


def options_with_defaults(options_cls, **defaults):
    """A subclass of the ``Options`` dataclass ``options_cls`` whose fields ``defaults`` have other default values
    (e.g. one RANSAC class registered as ``ransac-1k`` and ``ransac-50k``: only the iteration cap differs); an
    explicit keyword still overrides them."""
    fields = [(name, type(value), field(default=value)) for name, value in defaults.items()]
    import dataclasses

    cls = dataclasses.make_dataclass(options_cls.__name__, fields, bases=(options_cls,))
    cls.__doc__ = options_cls.__doc__
    return cls

__all__ = ["Estimate", "Hypotheses", "Problem", "RawScanResult", "options_with_defaults", "raw_scan_points", "timed"]
