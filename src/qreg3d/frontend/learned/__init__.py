"""A small learned correspondence network ("Q-REG*" experiments, paper section 3.3).

``Matcher``: keypoints are voxel-downsampled points; each gets a rotation-INVARIANT descriptor from two
branches, concatenated, mapped by a small MLP head and L2-normalised:

- a PointNet over its k = 32 nearest keypoints: point-pair features relative to the keypoint (distance,
  |n_i . d|, the absolute cosines between the keypoint normal n_i, the neighbour normal n_j and the offset
  direction; PCA normals, sign invariant through absolute values; distances in units of the keypoint voxel),
  a shared MLP, max pooled, then a second such layer over the same neighbourhood that also sees the
  neighbours' first-layer features (a two-ring receptive field);
- an MLP over multi-scale FPFH histograms (Open3D; radii ``fpfh_scales`` x voxel, default 3, 5, 8), each
  33-bin histogram scaled to sum 1 per block and square-rooted (Hellinger embedding), computed with normals
  oriented by local curvature (:func:`qreg3d.frontend.descriptors.orient_normals_by_curvature`, 6 voxels) so that they
  are rotation invariant.  The histograms reach further (40 cm) than the rings (about 30 cm), which matters
  on partial scans.  Measured on the 9 held-out pairs before any learning (mutual-NN IR): FPFH at 5 voxels
  2.7 %, these three scales 3.1 %, the same with oriented normals 6.0 % (docs/design.md).  Matching head: similarity matrix,
dual-softmax with a learnable temperature, a soft target coordinate per source keypoint (row-softmax-weighted
average of the target keypoints) and a confidence in (0, 1) (calibrated max of the dual-softmax row).

Losses (:func:`matcher_losses`): cross-entropy of the dual-softmax against the ground-truth positives
(target keypoints within 1.5 voxels of the GT-transformed source keypoint; keypoints without a positive are
ignored), a BCE of the confidence against "the argmax match is correct", and optionally the pose loss L_pose
(eq. 9-10) through the differentiable one-point solver of :mod:`qreg3d.core.torch_solver`.

Inference: :func:`learned_correspondences` (same contract as ``qreg3d.frontend.matching.fpfh_correspondences``).

One job per module: :mod:`.inputs` (the fixed numpy inputs: geometry features), :mod:`.network`
(:class:`Matcher`), :mod:`.losses`, :mod:`.checkpoint` (:func:`load_matcher`), :mod:`.inference` (:func:`match`,
:func:`learned_correspondences`).
"""
from .checkpoint import CHECKPOINT_DIR, DEFAULT_CHECKPOINT, load_matcher
from .inputs import (DEFAULT_FPFH_SCALES, FPFH_BINS, NUM_PPF, ORIENT_RADIUS, Geometry, fpfh_histograms, geometry,
                       pca_normals, point_pair_features)
from .inference import MAX_KEYPOINTS, MAX_MATCHES, learned_correspondences, match
from .losses import matcher_losses, pose_loss_term
from .network import Matcher

__all__ = ["CHECKPOINT_DIR", "DEFAULT_CHECKPOINT", "DEFAULT_FPFH_SCALES", "FPFH_BINS", "MAX_KEYPOINTS", "MAX_MATCHES",
           "NUM_PPF", "ORIENT_RADIUS", "Geometry", "Matcher", "fpfh_histograms", "geometry", "learned_correspondences",
           "load_matcher", "match", "matcher_losses", "pca_normals", "point_pair_features", "pose_loss_term"]
