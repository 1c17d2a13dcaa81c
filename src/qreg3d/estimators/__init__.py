"""Estimator registry: ``qreg3d.register(..., method=NAME)`` looks NAME up here.

Adding an estimator is one module (a class with ``Options``, ``min_correspondences`` and
``estimate(problem, options)``, see :mod:`.base`) plus one line in ``_REGISTRY`` below (name, instance, description).
"""
from __future__ import annotations

from ..checks import one_of
from .base import Estimate, Hypotheses, Problem
from .classic import ICP, WeightedKabsch
from .file_pose import FilePose
from .kiss_matcher import KISSMatcherEstimator
from .lgr import LGR
from .open3d_feature_ransac import Open3DFeatureRANSAC
from .open3d_ransac import Open3DRANSAC
from .qreg import QReg
from .ransac import RANSAC, RL
from .sc2pcr import SC2PCR

_REGISTRY = [  # (name, estimator, the one line `qreg3d methods` prints)
    ("qreg", QReg("qreg", local_optimisation=True), "the paper's QL: a pose per quadric match + local optimisation"),
    ("q", QReg("q", local_optimisation=False), "the paper's Q: a pose per quadric match, no local optimisation"),
    ("qreg-pca", QReg("qreg-pca", local_optimisation=True, frames="pca"), "ablation (v): qreg, PCA frames"),
    ("qreg-pcd", QReg("qreg-pcd", local_optimisation=True, frames="pcd"), "ablation (vi): qreg, curvature directions"),
    ("lgr", LGR(), "GeoTransformer's local-to-global registration, from patch-grouped matches"),
    ("ransac", RANSAC("ransac", default_iterations=50_000), "3-point RANSAC + Kabsch, 50k iterations"),
    ("ransac-1k", RANSAC("ransac-1k", default_iterations=1000), "3-point RANSAC + Kabsch, 1k iterations"),
    ("ransac-50k", RANSAC("ransac-50k", default_iterations=50_000), "3-point RANSAC + Kabsch, 50k iterations"),
    ("rl", RL("rl"), "the paper's RL: RANSAC-50K + qreg's local optimisation"),
    ("open3d-ransac", Open3DRANSAC("open3d-ransac"),
     "Open3D's correspondence RANSAC, its tutorial's recipe (checkers), 50k iterations (open3d extra)"),
    ("open3d-ransac-1k", Open3DRANSAC("open3d-ransac-1k", default_iterations=1000),
     "Open3D's correspondence RANSAC, its tutorial's recipe (checkers), 1k iterations (open3d extra)"),
    ("open3d-ransac-50k", Open3DRANSAC("open3d-ransac-50k", default_iterations=50_000),
     "Open3D's correspondence RANSAC, its tutorial's recipe (checkers), 50k iterations (open3d extra)"),
    ("open3d-feature-ransac", Open3DFeatureRANSAC(),
     "Open3D's FPFH feature-matching RANSAC, its tutorial's recipe, on raw scans (open3d extra)"),
    ("kiss-matcher", KISSMatcherEstimator("kiss-matcher"),
     "KISS-Matcher's prune_and_solve: ROBIN max-core pruning + GNC-TLS (kiss extra)"),
    ("wk", WeightedKabsch("wk"), "the paper's estimator (i): weighted Kabsch on all matches"),
    ("icp", ICP("icp"), "the paper's estimator (ii): RANSAC-50K + point-to-point ICP"),
    ("sc2pcr", SC2PCR(), "SC2-PCR (Chen et al., CVPR 2022): second-order compatibility seeds + local Kabsch"),
    ("file", FilePose(), "the pose stored with the pair, e.g. GeoTransformer's LGR (geotransformer-output)"),
]
ESTIMATORS = {name: estimator for name, estimator, _ in _REGISTRY}
DESCRIPTIONS = {name: text for name, _, text in _REGISTRY}


def get_estimator(name: str):
    """The registered estimator called ``name``; ValueError listing the choices otherwise."""
    return ESTIMATORS[one_of("method", name, sorted(ESTIMATORS))]


def methods() -> list[str]:
    """Names of all registered estimators."""
    return sorted(ESTIMATORS)


def describe(name: str) -> str:
    """One line on method ``name``: its registry description, else its class docstring's first line."""
    if name in DESCRIPTIONS:
        return DESCRIPTIONS[name]
    doc = (type(get_estimator(name)).__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


def required_options(name: str) -> tuple[str, ...]:
    """Options (``register(..., **options)``) that method ``name`` needs and has no default for: the estimator's
    ``required_options`` attribute.  The command line cannot give them, so it does not offer such methods."""
    return tuple(getattr(get_estimator(name), "required_options", ()))


def cli_methods() -> list[str]:
    """The registered methods the command line can run (not those that need options it cannot give)."""
    return [m for m in methods() if not required_options(m)]


def check_method(name: str) -> str:
    """``name`` if the command line can run it; ValueError saying why not (unknown, or Python API only)."""
    one_of("method", name, methods())
    need = required_options(name)
    if need:
        given = ", ".join(f"{o}=..." for o in need)
        raise ValueError(f"method {name!r} needs {given} (see qreg3d.estimators.ESTIMATORS[{name!r}].Options), "
                         f"which the command line cannot give: call qreg3d.register(..., method={name!r}, {given}) "
                         f"from Python, or use another method: {', '.join(cli_methods())}")
    get_estimator(name)
    return name


__all__ = ["DESCRIPTIONS", "ESTIMATORS", "Estimate", "Hypotheses", "Problem", "check_method", "cli_methods",
           "describe", "get_estimator", "methods", "required_options"]
