"""The interface every estimator implements: a :class:`Problem` in, an :class:`Estimate` out.

An estimator is a class with a ``name``, an ``Options`` dataclass of its own keyword arguments (with
documented defaults), ``min_correspondences``, and ``estimate(problem, options) -> Estimate``.
``qreg3d.register`` validates the input, builds the Problem, checks the options against
``Options`` and turns the Estimate into a :class:`~qreg3d.api.RegistrationResult`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..surface import neighbourhoods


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
        :meth:`neighbours` gives the k-neighbourhoods of the matched points, also computed once.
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

    def neighbours(self, side: str) -> np.ndarray:
        """(K, k) int64 indices of the k nearest points of the cloud around each p (``side="source"``) or q
        (``"target"``); computed once per registration and shared by the estimator and the trust assessment."""
        if side not in self._neighbours:
            cloud, tree, centres = ((self.source, self.source_tree, self.p) if side == "source"
                                    else (self.target, self.target_tree, self.q))
            self._neighbours[side] = neighbourhoods(cloud, centres, self.k, tree)[0]
        return self._neighbours[side]


@dataclass
class Estimate:
    """What an estimator returns: a pose source -> target and how it got there.

    Attributes:
        R: (3, 3) rotation, t: (3,) translation, with ``x_target = R x_source + t``.
        num_hypotheses: hypotheses actually scored.
        timings: stage name -> seconds.
        diagnostics: estimator-specific counts (filters, iterations, ...), JSON-serialisable.
        message: why the pose cannot be trusted, or "" when the estimator has no such concern.
        support: the pose's support in the estimator's own units (count or weighted count); None if unknown.
        runner_up: the best support of a hypothesis that disagrees with the pose
            (:func:`qreg3d.confidence.runner_up_support`); None when the estimator has no competing hypotheses.
    """

    R: np.ndarray
    t: np.ndarray
    num_hypotheses: int
    timings: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    message: str = ""
    support: float | None = None
    runner_up: float | None = None
