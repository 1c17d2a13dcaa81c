"""Method ``file``: the pose stored with the pair, e.g. GeoTransformer's own LGR result (``estimated_transform``
of its test outputs), so that ``bench --methods qreg,file`` compares Q-REG with the matcher's estimator on the same
matches (the paper's Table 1: GeoTr + LGR vs GeoTr + Q-REG).  It estimates nothing: it reports the given pose, and
``qreg3d.register`` then counts its inliers and assesses it like any other pose."""
from __future__ import annotations

from dataclasses import dataclass

from ..checks import transform
from .base import Estimate, Problem


@dataclass
class FilePoseOptions:
    """Options of ``file``.

    Attributes:
        transformation: (4, 4) source -> target pose to report.  ``bench`` passes the one its dataset stores with
            each pair (``pair.info["method_options"]["file"]``, e.g. ``--dataset geotransformer-output``).
    """

    transformation: object = None


class FilePose:
    Options = FilePoseOptions
    min_correspondences = 3  # the pose is given, but register's inlier count and trust assessment need matches
    name = "file"
    # no default: the pose comes with each pair (bench computes it per pair), so `qreg3d register` does not offer it
    required_options = ("transformation",)

    def estimate(self, problem: Problem, options: FilePoseOptions) -> Estimate:
        if options.transformation is None:
            raise ValueError("method 'file' reports the pose stored with each pair, and this pair has none "
                             "(datasets that store one: geotransformer-output)")
        T = transform(options.transformation, "method 'file': transformation")
        return Estimate(T[:3, :3].copy(), T[:3, 3].copy(), num_hypotheses=1)  # the one pose it reports

__all__ = ["FilePose", "FilePoseOptions"]
