"""The numba kernels against their array-API references (core/kernels; issue 21): <= 1e-9 relative in float64 on
random and real inputs, bit-identical across thread counts, and a JIT cache where the package is read-only."""
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import DATA

import qreg3d
from qreg3d.core import kernels
from qreg3d.core.refine import ANCHOR_ANGLES, NORMAL_AGREEMENT, anchored_refinement, point_to_plane_step
from qreg3d.core.scoring import squared_residuals
from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods, pca_frames
from qreg3d.geometry import so3_exp

SRC = str(Path(kernels.__file__).resolve().parents[3])
RTOL = 1e-9


def close(a, b, what):
    scale = max(float(np.max(np.abs(b))), 1e-300)
    err = float(np.max(np.abs(a - b))) / scale
    assert err <= RTOL, f"{what}: relative error {err:.3g}"


def check_against_reference(cloud, centres, k=50):
    idx, _ = neighbourhoods(cloud, centres, k)
    fr = kernels.quadric_frames(cloud, idx, centres)
    q = fit_local_quadrics(cloud[idx], centres)
    ref = local_frames(q)
    for name, a, b in (("P", fr.P, q.P), ("g", fr.g, q.g), ("residual", fr.residual, q.residual),
                       ("eigenvalues", fr.eigenvalues, ref.eigenvalues), ("gap", fr.gap, ref.gap),
                       ("normals", fr.normals, ref.normals)):
        close(a, b, name)
    np.testing.assert_allclose(np.linalg.det(fr.axes), 1.0, atol=1e-12)
    # Axes: the same up to each column's sign (signs are conventions: LAPACK's are arbitrary, the kernel's its own)
    # where the spectrum is distinct (an eigenvector moves by ~eps / gap); those rows are what section 3.2 uses.
    ok = ref.gap > 1e-5
    dots = np.einsum("kij,kij->kj", fr.axes[ok], ref.axes[ok])
    assert np.max(np.abs(np.abs(dots) - 1)) <= RTOL
    aligned = fr.axes[ok] * np.sign(dots)[:, None, :]
    close(aligned, ref.axes[ok], "axes")
    return fr


def random_surface(rng, n, kind):
    xy = rng.uniform(-1, 1, (n, 2))
    if kind == "quadric":
        z = 0.4 * xy[:, 0] ** 2 - 0.3 * xy[:, 1] ** 2 + 0.2 * xy[:, 0] * xy[:, 1] + 1e-3 * rng.normal(size=n)
    elif kind == "plane":  # exactly planar: the ridge keeps the fit solvable
        z = 0.3 * xy[:, 0] - 0.1 * xy[:, 1]
    else:  # a blob: no surface at all
        return rng.normal(size=(n, 3)) * [1.0, 2.0, 0.5]
    return np.c_[xy, z]


@pytest.mark.parametrize("kind", ["quadric", "blob"])
def test_quadric_frames_match_the_reference_on_random_clouds(kind):
    rng = np.random.default_rng(3)
    cloud = random_surface(rng, 6000, kind)
    # moved far away and rotated: the kernel works in the patch basis as the reference does
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    cloud = cloud @ R.T + [1000.0, -50.0, 3.0]
    check_against_reference(cloud, cloud[rng.choice(len(cloud), 700, replace=False)])


def test_quadric_frames_on_exact_planes_agree_where_the_fit_is_defined():
    # On an exactly planar patch only the normal (g's direction) is determined: P and |g| are set by the rounding
    # of a singular system (the reference's own P moves by ~6000x its size when the cloud is rotated), so they
    # are held to the reference's own sensitivity to that rotation instead of 1e-9.
    rng = np.random.default_rng(3)
    plane = random_surface(rng, 6000, "plane")
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    cloud = plane @ R.T + [1000.0, -50.0, 3.0]
    idx, _ = neighbourhoods(cloud, cloud[:300], 50)
    fr, ref = kernels.quadric_frames(cloud, idx, cloud[:300]), fit_local_quadrics(cloud[idx], cloud[:300])
    normal = R @ np.array([-0.3, 0.1, 1.0]) / np.linalg.norm([-0.3, 0.1, 1.0])
    assert np.max(np.abs(np.abs(fr.normals @ normal) - 1)) <= RTOL
    close(fr.normals, local_frames(ref).normals, "normals")
    assert np.max(fr.residual) < 1e-6
    unrotated = fit_local_quadrics(plane[idx], plane[:300])
    own = np.abs(R @ unrotated.P @ R.T - ref.P).max()
    assert np.abs(fr.P - ref.P).max() <= 10 * own


def test_quadric_frames_match_the_reference_on_a_real_fragment(shared_data):
    from qreg3d.data.threedmatch import load_fragment_pairs
    pr = load_fragment_pairs(shared_data / "3dmatch", voxel_size=0.025)[0]
    rng = np.random.default_rng(0)
    check_against_reference(pr.source, pr.source[rng.choice(len(pr.source), 2000, replace=False)])


def test_quadric_frames_is_blocked_consistently():
    # every point depends on its own patch only, so a subset gives the same bits as the full batch
    rng = np.random.default_rng(1)
    cloud = random_surface(rng, 3000, "quadric")
    idx, _ = neighbourhoods(cloud, cloud[:200], 30)
    full, part = kernels.quadric_frames(cloud, idx, cloud[:200]), kernels.quadric_frames(cloud, idx[37:91], cloud[37:91])
    assert np.array_equal(full.axes[37:91], part.axes) and np.array_equal(full.eigenvalues[37:91], part.eigenvalues)


_DIGEST = """
import hashlib, numpy as np
import qreg3d
from qreg3d.core import kernels
from qreg3d.core.surface import neighbourhoods
rng = np.random.default_rng(5)
cloud = rng.normal(size=(5000, 3)); cloud[:, 2] = 0.3 * cloud[:, 0] ** 2 + 0.01 * cloud[:, 2]
idx, _ = neighbourhoods(cloud, cloud[:2000], 50)
fr = kernels.quadric_frames(cloud, idx, cloud[:2000])
normals = kernels.pca_normals(cloud, idx)
w = (rng.uniform(size=(8, 2000)) < 0.5).astype(float)
R, t = kernels.point_to_plane_step(np.tile(np.eye(3), (8, 1, 1)), rng.normal(size=(8, 3)) * 0.01, cloud[:2000],
                                   cloud[:2000] + 0.01, normals, w)
anchors = np.arange(0, 2000, 50)
A = kernels.anchored_refinement(np.tile(np.eye(3), (len(anchors), 1, 1)), anchors, cloud[:2000],
                                cloud[:2000] + 0.01, normals, normals, 0.05, None, (30.0, 15.0, 5.0, 0.0), 0.866)
parts = list(vars(fr).values()) + [normals, R, t, kernels.pose_residuals(R, t, cloud[:2000], cloud[:2000]), *A]
print(hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in parts)).hexdigest())
"""


def run_python(code, **env):
    full = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""), **env)
    out = subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_kernel_bits_do_not_depend_on_the_thread_count():
    digests = {n: run_python(_DIGEST, NUMBA_NUM_THREADS=str(n), OMP_NUM_THREADS=str(n)) for n in (1, 2)}
    assert digests[1] == digests[2]


def test_cache_falls_back_to_a_user_dir_when_the_package_is_read_only(tmp_path):
    # root can write anywhere, so the read-only package folder is simulated: os.access says no for it
    code = f"""
import os
import qreg3d
from qreg3d.core import kernels
pkg = os.path.dirname(kernels.__file__)
real = os.access
os.access = lambda p, m: False if os.path.abspath(p).startswith(pkg) else real(p, m)
print(kernels.cache_dir())
assert kernels.warmup() > 0
"""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path), PYTHONPATH=SRC)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    where = tmp_path / "qreg3d" / "numba"
    assert out.stdout.strip() == str(where)
    assert any(p.suffix == ".nbi" for p in where.rglob("*")), "numba wrote no cache index there"


def test_import_compiles_nothing():
    out = run_python("import sys, qreg3d; print(sorted(m for m in ('numba', 'scipy.stats', 'scipy.spatial', 'open3d', "
                     "'torch') if m in sys.modules))")
    assert out == "[]"


def test_pca_normals_match_the_reference():
    rng = np.random.default_rng(3)
    for cloud in (random_surface(rng, 3000, "quadric"), random_surface(rng, 3000, "blob")):
        idx, _ = neighbourhoods(cloud, cloud[:400], 50)
        ref = np.asarray(pca_frames(cloud[idx], cloud[:400]).normals)
        got = kernels.pca_normals(cloud, idx)
        aligned = got * np.sign(np.einsum("ij,ij->i", got, ref))[:, None]  # sign-free, as the trust step uses them
        close(aligned, ref, "pca normals")


def real_pair(shared_data):
    from qreg3d.data.threedmatch import load_fragment_pairs
    pr = load_fragment_pairs(shared_data / "3dmatch", voxel_size=0.025)[0]
    return pr.source, pr.target, pr.transformation


def test_pca_normals_match_the_reference_on_a_real_fragment(shared_data):
    cloud = real_pair(shared_data)[0]
    centres = cloud[np.random.default_rng(0).choice(len(cloud), 2000, replace=False)]
    idx, _ = neighbourhoods(cloud, centres, 50)
    ref = pca_frames(cloud[idx], centres)
    ok = np.asarray(ref.gap) > 1e-5  # a normal moves by ~eps / gap: defined where the smallest eigenvalue is apart
    got = kernels.pca_normals(cloud, idx)[ok]
    close(got * np.sign(np.einsum("ij,ij->i", got, np.asarray(ref.normals)[ok]))[:, None],
          np.asarray(ref.normals)[ok], "pca normals")


def random_refit(rng, K=600, S=9):
    p = rng.normal(size=(K, 3))
    n = rng.normal(size=(K, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    R_true = so3_exp(rng.normal(size=3) * 0.5)
    q = p @ R_true.T + [0.3, -0.2, 1.0] + 0.01 * rng.normal(size=(K, 3))
    R = np.stack([so3_exp(rng.normal(size=3) * 0.05) @ R_true for _ in range(S)])
    t = np.array([0.3, -0.2, 1.0]) + 0.05 * rng.normal(size=(S, 3))
    w = rng.uniform(size=(S, K)) * (rng.uniform(size=(S, K)) < 0.4)
    w[2] = 0.0  # a dead chain: returned unchanged by both
    return R, t, p, q, n, w


def check_point_to_plane(R, t, p, q, n, w, **kw):
    R1, t1 = point_to_plane_step(R, t, p, q, n, w, **kw)
    R2, t2 = kernels.point_to_plane_step(R, t, p, q, n, w, **kw)
    close(R2, R1, "R")
    close(t2, t1, "t")
    return R2, t2


def test_point_to_plane_matches_the_reference_on_random_poses():
    rng = np.random.default_rng(4)
    R, t, p, q, n, w = random_refit(rng)
    R2, t2 = check_point_to_plane(R, t, p, q, n, w)
    assert np.array_equal(R2[2], R[2]) and np.array_equal(t2[2], t[2])
    check_point_to_plane(R, t, p, q, n, w, plane_weight=0.0, iterations=5)
    check_point_to_plane(R, t + 1e3, p + 1e3, q, n, w)  # far from the origin: the centroid keeps the step exact


def test_point_to_plane_matches_the_reference_on_a_real_pair(shared_data):
    source, target, T = real_pair(shared_data)
    rng = np.random.default_rng(0)
    i = rng.choice(len(source), 1500, replace=False)
    p = source[i]
    q = p @ T[:3, :3].T + T[:3, 3] + 0.005 * rng.normal(size=p.shape)
    idx, _ = neighbourhoods(target, q, 50)
    n = kernels.pca_normals(target, idx)
    R = np.stack([so3_exp(rng.normal(size=3) * 0.03) @ T[:3, :3] for _ in range(5)])
    t = T[:3, 3] + 0.02 * rng.normal(size=(5, 3))
    check_point_to_plane(R, t, p, q, n, (rng.uniform(size=(5, len(p))) < 0.7).astype(float))


def test_pose_residuals_match_the_reference():
    rng = np.random.default_rng(6)
    R, t, p, q, _, _ = random_refit(rng)
    for shift in (0.0, 1e3):  # far from the origin too
        ref = squared_residuals(R, t + shift, p, q + shift)
        close(kernels.pose_residuals(R, t + shift, p, q + shift), ref, "squared residuals")


_REGISTER_DIGEST = """
import hashlib, numpy as np, qreg3d
from qreg3d.data.synthetic import correspondences_from_ground_truth, scan_pairs
h = hashlib.sha256()
for i, pair in enumerate(scan_pairs(2, "room", seed=0)):
    for ratio in (0.05, 0.01):
        c, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 1500, ratio, seed=i)
        r = qreg3d.register(pair.source, pair.target, c, method="qreg", seed=i)
        h.update(r.transformation.tobytes() + np.float64(r.confidence).tobytes())
print(h.hexdigest())
"""


def test_register_bits_do_not_depend_on_the_thread_count():
    # the whole qreg path (kernels, BLAS, kd-tree queries) at 1 and 2 threads, as dask workers and a laptop run it
    digests = {n: run_python(_REGISTER_DIGEST, NUMBA_NUM_THREADS=str(n), OMP_NUM_THREADS=str(n),
                             OPENBLAS_NUM_THREADS=str(n)) for n in (1, 2)}
    assert digests[1] == digests[2]


def anchored_case(rng, K=1500, S=24):
    p = rng.uniform(-1, 1, (K, 3))
    R_true = so3_exp(rng.normal(size=3))
    q = p @ R_true.T + 0.3 + 0.003 * rng.normal(size=(K, 3))
    q[200:] = rng.uniform(-1, 1, (K - 200, 3))  # 200 true matches, the rest outliers
    n_p = rng.normal(size=(K, 3))
    n_p /= np.linalg.norm(n_p, axis=1)[:, None]
    R = np.stack([so3_exp(rng.normal(size=3) * 0.3) @ R_true for _ in range(S)])
    return R, rng.integers(0, 300, S), p, q, n_p, n_p @ R_true.T


def test_anchored_refinement_matches_the_reference():
    rng = np.random.default_rng(7)
    R, anchors, p, q, n_p, n_q = anchored_case(rng)
    for weights in (None, rng.uniform(0.5, 1.0, len(p))):
        ref = anchored_refinement(R, anchors, p, q, n_p, n_q, 0.05, weights)
        got = kernels.anchored_refinement(R, anchors, p, q, n_p, n_q, 0.05, weights, ANCHOR_ANGLES, NORMAL_AGREEMENT)
        for name, a, b in zip(("R", "t", "support"), got, ref):
            close(a, b, name)


def test_anchored_refinement_matches_the_reference_on_a_real_pair(shared_data):
    from qreg3d.data.synthetic import correspondences_from_ground_truth
    source, target, T = real_pair(shared_data)
    c, _ = correspondences_from_ground_truth(source, target, T, 2000, 0.05, seed=0, match_radius=0.025)
    p, q = source[c[:, 0]], target[c[:, 1]]
    n_p = kernels.pca_normals(source, neighbourhoods(source, p, 50)[0])
    n_q = kernels.pca_normals(target, neighbourhoods(target, q, 50)[0])
    rng = np.random.default_rng(0)
    U, _, Vt = np.linalg.svd(T[:3, :3])  # the stored GT rotation is orthonormal to its printed digits only, and the
    R = np.stack([so3_exp(rng.normal(size=3) * 0.2) @ U @ Vt for _ in range(32)])  # reference's |Ra|=|a| needs it
    anchors = rng.integers(0, len(p), 32)
    got = kernels.anchored_refinement(R, anchors, p, q, n_p, n_q, 0.075, None, ANCHOR_ANGLES, NORMAL_AGREEMENT)
    for a, b, name in zip(got, anchored_refinement(R, anchors, p, q, n_p, n_q, 0.075), ("R", "t", "support")):
        close(a, b, name)
_FORK_AND_THREADS = """
import numpy as np, qreg3d
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
import multiprocessing as mp
rng = np.random.default_rng(0)
src = rng.uniform(-1, 1, (3000, 3)); tgt = src + 0.1
corr = np.c_[np.arange(300), np.arange(300)]
def job(i):
    return qreg3d.register(src, tgt, corr, seed=i).fitness
if __name__ == "__main__":
    job(0)  # the kernels have run in the parent before it forks
    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
        assert list(pool.map(job, range(4))) == [1.0] * 4
    with ThreadPoolExecutor(2) as pool:
        assert list(pool.map(job, range(4))) == [1.0] * 4
    print("ok")
"""


def test_kernels_survive_fork_and_threads(tmp_path):
    """A process that registers, then forks (multiprocessing's default on Linux), and two threads registering at
    once: numba's parallel threading layers crash or abort in one of these; the serial kernels do not."""
    script = tmp_path / "fork_threads.py"
    script.write_text(_FORK_AND_THREADS)
    env = dict(os.environ, PYTHONPATH=str(Path(qreg3d.__file__).parents[1]))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]
