"""Local surface patches: neighbourhoods, quadric fits and local frames (paper section 3.1).

Every function below except the neighbour search (:func:`neighbourhoods`, :func:`unique_rows`) is written against
the Python array API (``array_api_compat``), so the same code runs on numpy (inference) and torch (gradients, GPU).

Conventions
-----------
A patch is centred on its point ``p`` and scaled by its RMS radius ``s``: ``y = (x - p) / s``.
In these coordinates the quadric through ``p`` has ``J = 0`` and reads

    y^T P y + 2 g^T y = 0,   trace(P) = -3,

with ``P`` the 3x3 quadratic part of the paper's ``Q`` (eq. 5) and ``g = (G, H, I)``.
The trace normalisation is the paper's linear parameterisation (eq. 6: ``k^T w = d``), whose unknowns
``A', B'`` force ``A + B + C = -3``.  The paper divides ``P`` by ``J`` (eq. 8), but ``J`` is the
quadric's value at the centre of coordinates, so it is 0 once the fit is constrained to pass through
``p`` in centred coordinates, and it is not translation invariant otherwise.  The trace already fixes
the quadric's overall scale, and it is invariant to rotation, translation and (since ``P`` does not
change when ``y`` is scaled) to uniform scaling; so we use the trace-normalised ``P`` directly.
See docs/design.md, "Quadric normalisation".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from array_api_compat import array_namespace, device
from scipy.spatial import cKDTree


TIE_RTOL = 1e-9  # distances this close (relative) count as tied: far above the rounding of a moved cloud (~1e-15)


def neighbourhoods(cloud: np.ndarray, centres: np.ndarray, k: int, tree: cKDTree | None = None):
    """k nearest neighbours of each centre in ``cloud``, the same set however the cloud is moved, rotated or scaled.

    Where the k-th and (k+1)-th nearest points are equally far (grid-like clouds, e.g. 3DMatch fragments at
    2.5 cm, have many exact ties: 61 of 4394 patches on 3DMatch 4-5), ``cKDTree`` keeps whichever its traversal
    meets first, and a rotated copy of the cloud breaks the tie by rounding instead, which moved poses
    (docs/speed.md, "Invariance").  Here the points tied with the k-th (within ``TIE_RTOL`` relative distance)
    are taken by ascending index, which moves with the cloud.  Rows without such a tie are ``cKDTree``'s answer.

    Args:
        cloud: (N, 3) float array, the full point cloud.
        centres: (K, 3) float array, query points (usually points of ``cloud``).
        k: number of neighbours, ``k <= N``.
        tree: optional prebuilt ``cKDTree(cloud)``.
    Returns:
        (idx (K, k) int64, dist (K, k) float64): neighbour indices into ``cloud`` and distances, ascending distance
        (tied points in index order where a tie crosses the k-th place).
    """
    tree = cKDTree(cloud) if tree is None else tree
    centres = np.asarray(centres, dtype=np.float64)
    n, m = len(centres), min(k + 1, len(cloud))
    dist, idx = tree.query(centres, k=m, workers=-1)
    dist, idx = dist.reshape(n, m), idx.reshape(n, m).astype(np.int64)
    if m > k:
        tied = np.nonzero(dist[:, k] <= dist[:, k - 1] * (1 + TIE_RTOL))[0]
        if len(tied):
            idx[tied, :k], dist[tied, :k] = _untie(tree, centres[tied], k, len(cloud))
    return idx[:, :k], dist[:, :k]


def _untie(tree: cKDTree, centres: np.ndarray, k: int, size: int):
    """(idx, dist) (T, k) for centres whose k-th neighbour is tied with the next: query until every row's tie group
    is complete, keep the points strictly nearer than the tie, then the tied ones by ascending index."""
    idx_out, dist_out = np.empty((len(centres), k), np.int64), np.empty((len(centres), k))
    for r, c in enumerate(centres):
        m = k + 1
        while True:
            m = min(2 * m, size)
            d, i = tree.query(c, k=m)
            edge = d[k - 1] * (1 + TIE_RTOL)
            if d[-1] > edge or m == size:
                break
        near = d < d[k - 1] * (1 - TIE_RTOL)
        group = np.nonzero(~near & (d <= edge))[0]
        pick = group[np.argsort(i[group], kind="stable")[:k - near.sum()]]
        keep = np.concatenate([np.nonzero(near)[0], pick])
        idx_out[r], dist_out[r] = i[keep], d[keep]
    return idx_out, dist_out


def unique_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first (U,), inverse (K,)) int64 for the distinct rows of x (K, d): ``x[first][inverse] == x``; ``first``
    in lexicographic order of the rows.  A point matched several times is then queried and fitted once."""
    order = np.lexsort(x.T[::-1])
    xs = x[order]
    new = np.empty(len(x), dtype=bool)
    new[:1] = True
    np.any(xs[1:] != xs[:-1], axis=1, out=new[1:])
    inverse = np.empty(len(x), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return order[new].astype(np.int64), inverse


# Constant maps from the 9 patch moments m = (x x, y y, z z, x y, x z, y z, x, y, z) of a point to the row k_i
# of eq. 6 without the J column (J = 0 through the centre): unknowns w = (A', B', D, E, F, G, H, I), rows
# (xx + yy - 2 zz, xx + zz - 2 yy, 2 xy, 2 xz, 2 yz, 2 x, 2 y, 2 z); and to the right-hand side d = |y|^2.
_ROWS = np.zeros((8, 9))
_ROWS[0, :3], _ROWS[1, :3] = (1, 1, -2), (1, -2, 1)
_ROWS[[2, 3, 4, 5, 6, 7], [3, 4, 5, 6, 7, 8]] = 2
_RHS = np.zeros(9)
_RHS[:3] = 1


FIT_BLOCK = 1024  # patches per block: the (block, 12, k) moments stay in cache (2/3 of the time of 4096, docs/speed.md)


def _stop_gradient(x):
    """x without its autograd history (torch), unchanged otherwise.  Used for the patch basis of
    :func:`fit_local_quadrics`: the fit is equivariant, so its result does not depend on which orthonormal basis
    it is computed in and the exact gradient flows through the patch coordinates alone."""
    return x.detach() if hasattr(x, "detach") else x


def patch_basis(y, second=None):
    """(K, 3, 3) orthonormal bases: eigenvectors (columns, ascending eigenvalues, sign LAPACK's) of the second
    moments of the centred patches y (K, k, 3) about their centre (``second``: (K, 3, 3) ``y^T y`` if already
    computed); column 0 is the normal of a surface patch."""
    xp = array_namespace(y)
    second = xp.matmul(xp.matrix_transpose(y), y) if second is None else second
    return _stop_gradient(xp.linalg.eigh(second)[1])


@dataclass
class Quadrics:
    """Local quadrics ``y^T P y + 2 g^T y = 0`` around K points, ``y`` in patch coordinates.

    Attributes:
        P: (K, 3, 3) symmetric quadratic parts, trace -3 (frame of the cloud, scale free).
        g: (K, 3) linear parts in the units of the points (the quadric's gradient at the point is ``2 g``).
        residual: (K,) RMS algebraic residual of the fit in patch units (0 for exact quadrics).
        P_local: (K, 3, 3) the same quadratic parts in the patch bases, ``P = basis P_local basis^T``, or None.
        basis: (K, 3, 3) orthonormal patch bases the fit was computed in (:func:`patch_basis`), or None.
    """

    P: object
    g: object
    residual: object
    P_local: object = None
    basis: object = None


def fit_local_quadrics(patches, centres, ridge: float = 1e-14) -> Quadrics:
    """Least-squares quadric through each centre, fitted to its neighbourhood (eq. 4-7).

    Each patch is fitted in its own basis (:func:`patch_basis`: the principal axes of the patch about its centre),
    which rotates with the cloud, so the fit sees the same numbers however the cloud is placed, rotated or scaled
    (up to the rounding of that basis, ~1e-16 relative); fitted in the cloud's axes, the rounding of the weakly
    determined curvature terms depended on the orientation and moved poses under rotation (docs/speed.md).  In
    that basis the normal is one coordinate, so the symmetric Jacobi scaling below separates the small normal
    terms from the in-plane ones.

    Args:
        patches: (K, k, 3) float array, the neighbours of each centre (may include the centre).
        centres: (K, 3) float array, the points the quadrics must pass through.
        ridge: Tikhonov weight (patch units) that keeps the system solvable for exactly planar or
            linear patches, where some coefficients are free.
    Returns:
        Quadrics with P (K, 3, 3), g (K, 3), residual (K,), P_local, basis (K, 3, 3), same namespace/dtype as
        ``patches``.
    """
    xp = array_namespace(patches, centres)
    n = patches.shape[0]
    if n <= FIT_BLOCK:
        return _fit_block(xp, patches, centres, ridge)
    # Every fit depends on its own patch only, so blocks give the same numbers as one batch (tests/test_surface.py)
    blocks = [_fit_block(xp, patches[a:a + FIT_BLOCK], centres[a:a + FIT_BLOCK], ridge) for a in range(0, n, FIT_BLOCK)]
    return Quadrics(*(xp.concat([getattr(b, f) for b in blocks], axis=0)
                      for f in ("P", "g", "residual", "P_local", "basis")))


def _fit_block(xp, patches, centres, ridge):
    y = patches - centres[:, None, :]  # (K, k, 3)
    second = xp.matmul(xp.matrix_transpose(y), y)  # (K, 3, 3) second moments about the centre
    basis = patch_basis(y, second)
    yt = xp.matmul(xp.matrix_transpose(basis), xp.matrix_transpose(y))  # (K, 3, k): coordinate rows in the basis
    k = yt.shape[2]
    # RMS radius (K,) from the trace of the second moments (a rotation does not change it); reductions are
    # written as matrix products throughout: numpy's sum over a middle axis was ~10x slower (docs/speed.md)
    scale = xp.sqrt((second[:, 0, 0] + second[:, 1, 1] + second[:, 2, 2]) / k)
    scale = xp.where(scale > 0, scale, xp.ones_like(scale))
    yt = yt / scale[:, None, None]
    # The 9 moments of each point (the 6 distinct y_i y_j, then y) and their (K, 9, 9) Gram matrix: every entry
    # of the normal equations (eq. 7) is a fixed combination of these sums, so the (K, 8, k) design is never built.
    a, b, c = yt[:, 0, :], yt[:, 1, :], yt[:, 2, :]
    m = xp.stack([a * a, b * b, c * c, a * b, a * c, b * c, a, b, c], axis=1)
    gram = xp.matmul(m, xp.matrix_transpose(m))
    rows = xp.asarray(_ROWS, dtype=patches.dtype, device=device(patches))
    sel = xp.asarray(_RHS, dtype=patches.dtype, device=device(patches))
    rows_gram = xp.matmul(rows, gram)  # (K, 8, 9)
    normal = xp.matmul(rows_gram, xp.matrix_transpose(rows))  # (K, 8, 8)
    rhs = xp.matmul(rows_gram, sel[:, None])  # (K, 8, 1)
    # Symmetric Jacobi scaling: the in-plane curvature of a small patch is a weak signal, so columns differ in
    # scale by orders of magnitude.  Scaling, then a tiny ridge for exactly planar patches (where some coefficients
    # are free), keeps the fit exact on exact quadrics (benchmarks/quadric_fit_numerics.py: eigenvalue error 2e-6
    # at ridge 1e-14, 0.7 at 1e-8; docs/design.md).
    col = xp.sqrt(xp.linalg.diagonal(normal) + 1e-30)  # inside the sqrt: finite gradients for zero columns
    scaled = normal / (col[:, :, None] * col[:, None, :])
    eye = xp.eye(8, dtype=normal.dtype, device=device(normal))  # same device as the data (CUDA)
    w = xp.linalg.solve(scaled + ridge * eye, rhs / col[:, :, None])[..., 0] / col
    A1, B1, D, E, F = w[:, 0], w[:, 1], w[:, 2], w[:, 3], w[:, 4]
    A, B, C = A1 + B1 - 1, A1 - 2 * B1 - 1, -2 * A1 + B1 - 1  # inverse of A', B' in eq. 6
    P_local = xp.stack([xp.stack([A, D, E], axis=-1), xp.stack([D, B, F], axis=-1),
                        xp.stack([E, F, C], axis=-1)], axis=-2)
    # |k_i^T w - d_i|^2 summed over the patch, from the same sums: w^T N w - 2 w^T b + d^T d (clamped: rounding)
    dd = xp.sum(xp.matmul(gram, sel[:, None])[..., 0] * sel, axis=-1)
    ss = xp.sum(w * xp.matmul(normal, w[..., None])[..., 0], axis=-1) - 2 * xp.sum(w * rhs[..., 0], axis=-1) + dd
    residual = xp.sqrt(xp.where(ss > 0, ss, xp.zeros_like(ss)) / k)
    P = xp.matmul(xp.matmul(basis, P_local), xp.matrix_transpose(basis))
    g = xp.matmul(basis, (w[:, 5:8] * scale[:, None])[..., None])[..., 0]  # cloud frame and units
    return Quadrics(P=P, g=g, residual=residual, P_local=P_local, basis=basis)


@dataclass
class Frames:
    """Local frames of K quadrics.

    Attributes:
        eigenvalues: (K, 3) ascending eigenvalues of P (sum -3; invariant to rigid motion); for the PCA and
            curvature variants below, their own rigid- and scale-invariant spectra.
        axes: (K, 3, 3) proper rotations (det +1); column j is the eigenvector of eigenvalue j,
            expressed in the cloud's frame.  Column signs are arbitrary unless oriented.
        normals: (K, 3) unit normals of the fitted quadric at the point (direction of ``g``; sign arbitrary).
        gap: (K,) relative eigenvalue gap min(l2 - l1, l3 - l2) / max|l| (section 3.2's distinctness test).
    """

    eigenvalues: object
    axes: object
    normals: object
    gap: object


def local_frames(quadrics: Quadrics, eigh=None) -> Frames:
    """Eigen-decomposition of the quadratic part into a local frame (eq. 8, section 3.2).

    Axes are ordered by eigenvalue, which rotation and translation leave unchanged, so frames of two
    corresponding patches are matched axis by axis.  The third axis is flipped where needed so that
    every frame is a proper rotation.  ``eigh``: optional replacement for ``xp.linalg.eigh`` (same
    signature and output), e.g. :func:`qreg3d.core.torch_solver.stable_eigh` for finite gradients at degeneracy.
    """
    xp = array_namespace(quadrics.P)
    eigh = xp.linalg.eigh if eigh is None else eigh
    if quadrics.basis is None:
        lam, V = eigh(quadrics.P)
    else:  # in the patch bases (rotation-free numbers, see fit_local_quadrics), then back to the cloud's axes
        lam, W = eigh(quadrics.P_local)
        V = xp.matmul(quadrics.basis, W)
    V = _proper(xp, V)
    spread = xp.max(xp.abs(lam), axis=-1)
    gap = xp.minimum(lam[:, 1] - lam[:, 0], lam[:, 2] - lam[:, 1]) / spread
    gnorm = xp.linalg.vector_norm(quadrics.g, axis=-1, keepdims=True)
    normals = quadrics.g / xp.where(gnorm > 0, gnorm, xp.ones_like(gnorm))
    return Frames(eigenvalues=lam, axes=V, normals=normals, gap=gap)


def orient_axes_by_moments(axes, patches, centres):
    """Orient frame axes by the sign of the third moment of the patch along each axis.

    A quantity that moves with the cloud: under a rigid motion both the axes and the neighbourhood
    rotate together, so the sign of ``sum((y . v)^3)`` follows the axis.  Where the patch is nearly
    symmetric along an axis the sign is noise; section "Sign handling" of docs/design.md measures it.
    The least confident axis is flipped where needed to keep det = +1.

    Args:
        axes: (K, 3, 3) frames (columns are axes).  patches: (K, k, 3).  centres: (K, 3).
    Returns:
        (K, 3, 3) oriented proper frames.
    """
    xp = array_namespace(axes, patches)
    y = patches - centres[:, None, :]
    proj = xp.matmul(y, axes)  # (K, k, 3) coordinates along each axis
    m3 = xp.sum(proj ** 3, axis=1)
    m2 = xp.sum(proj ** 2, axis=1)
    sign = xp.where(m3 < 0, -xp.ones_like(m3), xp.ones_like(m3))
    oriented = axes * sign[:, None, :]
    conf = xp.abs(m3) / (m2 ** 1.5 + 1e-30)
    det = xp.linalg.det(oriented)
    weakest = xp.argmin(conf, axis=-1)
    fix = xp.where((det < 0)[:, None] & (xp.arange(3, device=device(weakest))[None, :] == weakest[:, None]),
                   -xp.ones_like(sign), xp.ones_like(sign))
    return oriented * fix[:, None, :]


def _proper(xp, V):
    """Flip the third column where needed so that every frame has det +1.  V (K, 3, 3)."""
    det = xp.linalg.det(V)
    flip = xp.where(det < 0, -xp.ones_like(det), xp.ones_like(det))
    return xp.concat([V[..., :2], V[..., 2:] * flip[:, None, None]], axis=-1)


def _covariance_frames(patches):
    xp = array_namespace(patches)
    ones = xp.ones((1, patches.shape[1]), dtype=patches.dtype, device=device(patches))
    y = patches - xp.matmul(ones, patches) / patches.shape[1]  # the mean as a product: ~10x numpy's mean(axis=1)
    cov = xp.matmul(xp.matrix_transpose(y), y) / patches.shape[1]
    lam, V = xp.linalg.eigh(cov)  # ascending: column 0 is the normal
    return xp, lam, _proper(xp, V)


def pca_frames(patches, centres) -> Frames:
    """Local frames from PCA of each neighbourhood (the paper's ablation (v), instead of quadrics).

    Axes: covariance eigenvectors in ascending eigenvalue order (normal first).  ``eigenvalues`` are the
    covariance eigenvalues divided by their sum (rigid and scale invariant); ``gap`` is
    ``min(l2 - l1, l3 - l2) / l3``.  patches (K, k, 3), centres (K, 3) (unused: PCA centres on the mean).
    """
    xp, lam, V = _covariance_frames(patches)
    total = xp.sum(lam, axis=-1, keepdims=True)
    total = xp.where(total > 0, total, xp.ones_like(total))
    gap = xp.minimum(lam[:, 1] - lam[:, 0], lam[:, 2] - lam[:, 1]) / xp.where(lam[:, 2] > 0, lam[:, 2], 1.0)
    return Frames(eigenvalues=lam / total, axes=V, normals=V[..., 0], gap=gap)


def curvature_frames(patches, centres) -> Frames:
    """Local frames from principal curvature directions (the paper's ablation (vi)).

    A quadratic height field ``z = a x^2 + b x y + c y^2 + d x + e y`` through the centre is fitted in the
    PCA tangent frame (x, y tangent, z along the PCA normal); the eigenvectors of its Hessian
    ``[[2a, b], [b, 2c]]`` are the principal directions (small-slope approximation: the PCA plane is the
    least-squares tangent plane, so d, e ~ 0).  Axes: (direction of the smaller |curvature|, of the larger,
    normal), made proper.  ``eigenvalues``: (|k_a| s, |k_b| s, k_a k_b s^2), s the patch RMS radius (invariant
    to the normal's sign and to scale); ``gap``: ``(|k_b| - |k_a|) / |k_b|`` (0 at umbilics, where the
    directions are undefined, and at symmetric saddles, where |k| cannot order them).
    """
    xp, _, V = _covariance_frames(patches)
    y = xp.matmul(patches - centres[:, None, :], V)  # (K, k, 3) in (normal, t1, t2) coordinates
    z, u, v = y[..., 0], y[..., 1], y[..., 2]
    scale = xp.sqrt(xp.mean(u * u + v * v, axis=-1))
    scale = xp.where(scale > 0, scale, xp.ones_like(scale))
    u, v, z = u / scale[:, None], v / scale[:, None], z / scale[:, None]
    design_t = xp.stack([u * u, u * v, v * v, u, v], axis=1)  # (K, 5, k)
    normal = xp.matmul(design_t, xp.matrix_transpose(design_t)) + 1e-12 * xp.eye(5, dtype=u.dtype, device=device(u))
    w = xp.linalg.solve(normal, xp.matmul(design_t, z[..., None]))[..., 0]
    hess = xp.stack([xp.stack([2 * w[:, 0], w[:, 1]], axis=-1), xp.stack([w[:, 1], 2 * w[:, 2]], axis=-1)], axis=-2)
    kappa, E = xp.linalg.eigh(hess)  # curvatures in patch units (times s)
    # The PCA normal's sign is arbitrary and flipping it maps (k1, k2) to (-k2, -k1), so order the
    # directions by |k| (invariant) rather than by k.
    swap = xp.abs(kappa[:, 0]) > xp.abs(kappa[:, 1])
    E = xp.where(swap[:, None, None], xp.flip(E, axis=-1), E)
    kappa = xp.where(swap[:, None], xp.flip(kappa, axis=-1), kappa)
    tangent = V[..., 1:]  # (K, 3, 2)
    d = xp.matmul(tangent, E)  # principal directions in the cloud frame
    axes = _proper(xp, xp.concat([d, V[..., :1]], axis=-1))
    ka, kb = xp.abs(kappa[:, 0]), xp.abs(kappa[:, 1])
    gap = (kb - ka) / xp.where(kb > 0, kb, xp.ones_like(kb))
    spectrum = xp.stack([ka, kb, kappa[:, 0] * kappa[:, 1]], axis=-1)
    return Frames(eigenvalues=spectrum, axes=axes, normals=V[..., 0], gap=gap)


__all__ = ["FIT_BLOCK", "Frames", "Quadrics", "TIE_RTOL", "curvature_frames", "fit_local_quadrics", "local_frames",
           "neighbourhoods", "orient_axes_by_moments", "patch_basis", "pca_frames", "unique_rows"]
