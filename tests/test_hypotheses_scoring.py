"""One-correspondence poses (section 3.2), exhaustive scoring and local optimisation."""
import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

from qreg3d.core.hypotheses import PROPER_SIGNS, consistent_spectra, hypotheses_from_frames
from qreg3d.core.refine import kabsch, local_optimisation, point_to_plane_step
from qreg3d.core.scoring import score_hypotheses, squared_residuals
from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods


def frames_at(X, idx, k=50):
    nb, _ = neighbourhoods(X, X[idx], k)
    return local_frames(fit_local_quadrics(X[nb], X[idx]))


@pytest.mark.parametrize("angle", [None, 90.0, 179.5])
def test_one_true_correspondence_gives_the_true_pose(angle):
    rng = np.random.default_rng(10)
    X = wavy_surface(rng, 20000)
    R, t = random_rotation(rng, angle), rng.normal(size=3)
    Y = X @ R.T + t
    idx = np.arange(0, 20000, 501)
    fx, fy = frames_at(X, idx), frames_at(Y, idx)
    ok = np.flatnonzero((fx.gap > 1e-3) & (fy.gap > 1e-3))
    assert len(ok) > 10
    Rh, th, corr = hypotheses_from_frames(X[idx[ok]], Y[idx[ok]], fx.axes[ok], fy.axes[ok], PROPER_SIGNS)
    assert Rh.shape == (4 * len(ok), 3, 3) and np.array_equal(corr, np.repeat(np.arange(len(ok)), 4))
    np.testing.assert_allclose(np.linalg.det(Rh), 1.0, atol=1e-9)
    err = np.linalg.norm(Rh - R, axis=(1, 2)).reshape(len(ok), 4).min(axis=1)
    assert np.median(err) < 1e-6
    # the pose maps the correspondence's own point exactly
    np.testing.assert_allclose(np.einsum("hij,hj->hi", Rh, X[idx[ok]][corr]) + th, Y[idx[ok]][corr], atol=1e-9)


def test_motion_prior_accepts_equal_spectra():
    a = np.array([[-2.5, 0.1, 0.4], [-3.0, 0.0, 0.0]])
    b = np.array([[-2.4, 0.1, 0.3], [-1.0, -1.0, -1.0]])
    assert consistent_spectra(a, b, 0.2).tolist() == [True, False]
    assert consistent_spectra(a, b, np.inf).all()


def corrupted_matches(rng, K=500, inlier_ratio=0.2, noise=0.005):
    p = rng.uniform(-1, 1, (K, 3))
    R, t = random_rotation(rng), rng.normal(size=3)
    q = p @ R.T + t + rng.normal(scale=noise, size=p.shape)
    n_out = int(K * (1 - inlier_ratio))
    q[:n_out] = rng.uniform(-2, 2, (n_out, 3)) + t
    return p, q, R, t, n_out


def test_scoring_counts_match_exact_residuals():
    rng = np.random.default_rng(11)
    p, q, R, t, _ = corrupted_matches(rng)
    Rs = np.stack([random_rotation(rng) for _ in range(50)] + [R])
    ts = np.concatenate([rng.normal(size=(50, 3)), t[None]])
    s = score_hypotheses(Rs, ts, p, q, 0.05)
    exact = np.array([(squared_residuals(Ri, ti, p, q) < 0.05**2).sum() for Ri, ti in zip(Rs, ts)])
    np.testing.assert_array_equal(s.support, exact)
    assert s.best == 50


def test_scoring_ties_broken_by_truncated_cost_then_index():
    p = np.zeros((4, 3))
    q = np.array([[0.0, 0, 0.01], [0, 0, 0.0], [5, 5, 5], [6, 6, 6]])
    Rs = np.stack([np.eye(3)] * 3)
    ts = np.array([[0, 0, 0.03], [0, 0, 0.0], [0, 0, 0.0]])  # all support 2; 1 and 2 are cheaper
    s = score_hypotheses(Rs, ts, p, q, 0.05)
    assert s.support.tolist() == [2, 2, 2] and s.best == 1


def test_scoring_weights_change_the_winner():
    p = np.zeros((3, 3))
    q = np.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0]])
    Rs, ts = np.stack([np.eye(3)] * 2), np.array([[0, 0, 0], [1.0, 0, 0]])
    assert score_hypotheses(Rs, ts, p, q, 0.1).best == 0
    assert score_hypotheses(Rs, ts, p, q, 0.1, weights=np.array([0.1, 0.1, 1.0])).best == 1


def test_scoring_is_chunked_consistently(monkeypatch):
    import qreg3d.core.scoring as scoring

    rng = np.random.default_rng(12)
    p, q, R, t, _ = corrupted_matches(rng)
    Rs = np.stack([random_rotation(rng) for _ in range(64)])
    ts = rng.normal(size=(64, 3)) * 0.1
    full = score_hypotheses(Rs, ts, p, q, 0.3).support
    monkeypatch.setattr(scoring, "CHUNK_BYTES", 4 * len(p) * 5)  # 5 hypotheses per chunk
    np.testing.assert_array_equal(score_hypotheses(Rs, ts, p, q, 0.3).support, full)


def test_kabsch_recovers_pose_and_handles_reflections():
    rng = np.random.default_rng(13)
    p = rng.normal(size=(30, 3))
    R, t = random_rotation(rng, 170.0), rng.normal(size=3)
    Rk, tk = kabsch(p, p @ R.T + t)
    np.testing.assert_allclose(Rk, R, atol=1e-10)
    np.testing.assert_allclose(tk, t, atol=1e-10)
    flat = np.c_[p[:, :2], np.zeros(30)]  # planar points: still a proper rotation
    Rf, _ = kabsch(flat, flat @ R.T)
    assert np.linalg.det(Rf) > 0
    np.testing.assert_allclose(Rf, R, atol=1e-8)


def test_point_to_plane_step_converges_from_a_perturbed_pose():
    rng = np.random.default_rng(14)
    p = rng.normal(size=(200, 3))
    R, t = random_rotation(rng), rng.normal(size=3)
    q = p @ R.T + t
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R0 = random_rotation(rng, 5.0) @ R
    R1, t1 = point_to_plane_step(R0, t + 0.05, p, q, n, np.ones(200), iterations=5)
    np.testing.assert_allclose(R1, R, atol=1e-8)
    np.testing.assert_allclose(t1, t, atol=1e-8)


def test_local_optimisation_improves_a_rough_pose_and_never_loses_support():
    rng = np.random.default_rng(15)
    p, q, R, t, n_out = corrupted_matches(rng, K=1000, inlier_ratio=0.1)
    n = rng.normal(size=p.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R0 = random_rotation(rng, 3.0) @ R
    t0 = t + 0.02
    start = (squared_residuals(R0, t0, p, q) < 0.03**2).sum()
    lo = local_optimisation(R0, t0, p, q, n, 0.03)
    assert lo.support >= start and lo.support >= 0.95 * (len(p) - n_out)
    assert np.degrees(np.arccos((np.trace(lo.R.T @ R) - 1) / 2)) < 0.5
    again = local_optimisation(R0, t0, p, q, n, 0.03)
    np.testing.assert_array_equal(again.R, lo.R)  # seeded: reproducible


def test_sequential_scoring_finds_the_exhaustive_best_and_counts_survivors_exactly():
    import qreg3d.core.scoring as scoring

    rng = np.random.default_rng(16)
    p, q, R, t, _ = corrupted_matches(rng, K=4000, inlier_ratio=0.05, noise=0.002)
    Rs = np.stack([random_rotation(rng) for _ in range(3000)] + [random_rotation(rng, 0.3) @ R, R])
    ts = np.concatenate([rng.normal(size=(3000, 3)), t[None] + 0.003, t[None]])
    full = score_hypotheses(Rs, ts, p, q, 0.03)
    seq = score_hypotheses(Rs, ts, p, q, 0.03, sequential=True)
    assert seq.best == full.best == len(Rs) - 1 and seq.best_cost == full.best_cost
    assert full.exact.all() and scoring.SEQUENTIAL_KEEP <= seq.exact.sum() < 0.1 * len(Rs)  # most stopped early
    np.testing.assert_array_equal(seq.support[seq.exact], full.support[seq.exact])
    again = score_hypotheses(Rs, ts, p, q, 0.03, sequential=True)
    np.testing.assert_array_equal(again.support, seq.support)  # deterministic
    w = rng.uniform(0.5, 1.0, len(p))
    assert score_hypotheses(Rs, ts, p, q, 0.03, w, sequential=True).best == score_hypotheses(Rs, ts, p, q, 0.03, w).best


def test_batched_refits_equal_one_refit_per_start():
    from qreg3d.core.refine import _refit_shrinking

    rng = np.random.default_rng(17)
    p, q, R, t, _ = corrupted_matches(rng, K=800, inlier_ratio=0.3)
    n = rng.normal(size=p.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    starts = [(random_rotation(rng, a) @ R, t + rng.normal(scale=0.01, size=3)) for a in (0.5, 2.0, 4.0, 60.0)]
    Rs, ts = np.stack([s[0] for s in starts]), np.stack([s[1] for s in starts])
    args = (p, q, n, np.ones(len(p)), 0.03, 3.0, 4)
    batch = _refit_shrinking(Rs, ts, *args, include_start=True)
    for i in range(len(starts)):
        one = _refit_shrinking(Rs[i:i + 1], ts[i:i + 1], *args, include_start=True)
        np.testing.assert_allclose(batch.R[i], one.R[0], atol=1e-12)
        np.testing.assert_allclose(batch.cost[i], one.cost[0], rtol=1e-12)
    assert np.degrees(np.arccos((np.trace(batch.R[0].T @ R) - 1) / 2)) < 0.5  # the near starts converge
    single = point_to_plane_step(Rs[0], ts[0], p, q, n, np.ones(len(p)))
    stacked = point_to_plane_step(Rs, ts, p, q, n, np.ones((len(Rs), len(p))))
    np.testing.assert_allclose(single[0], stacked[0][0], atol=1e-12)


def test_anchored_refinement_recovers_the_exact_rotation_about_a_true_anchor():
    # Issue 12 / docs/quality.md: a one-point hypothesis from a true match has the right translation at its anchor
    # but a rotation 10-30 deg off; re-solving the rotation about the anchor from the length-consistent matches
    # inside the distance-scaled radius must reach the exact pose on noise-free data with 90 % outliers.
    from qreg3d.core.refine import anchored_refinement
    rng = np.random.default_rng(3)
    n_true, K = 60, 600
    p = rng.uniform(-1.5, 1.5, size=(K, 3))
    R, t = random_rotation(rng, 70.0), rng.normal(size=3)
    q = rng.uniform(-1.5, 1.5, size=(K, 3)) @ R.T + t  # outliers
    q[:n_true] = p[:n_true] @ R.T + t
    normals = rng.normal(size=(K, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    nq = normals @ R.T  # true matches: normals agree exactly under R
    anchors = np.array([0, 1, 2, 3])
    starts = np.stack([random_rotation(rng, a) @ R for a in (12.0, 20.0, 25.0, 8.0)])
    Rr, tr, support = anchored_refinement(starts, anchors, p, q, normals, nq, threshold=0.05)
    np.testing.assert_allclose(Rr, np.broadcast_to(R, Rr.shape), atol=1e-9)
    np.testing.assert_allclose(tr, np.broadcast_to(t, tr.shape), atol=1e-9)
    assert np.all(support >= n_true)
    # each hypothesis only depends on its own start: the batch it runs in changes only rounding (padding)
    Rs, ts, ss = anchored_refinement(starts[2:3], anchors[2:3], p, q, normals, nq, threshold=0.05)
    np.testing.assert_allclose(Rs[0], Rr[2], atol=1e-12)
    assert np.array_equal(ss, support[2:3])


def test_anchored_starts_keep_the_default_lo_when_off_and_recover_a_rough_anchor():
    from qreg3d.core.refine import LocalOptimisationOptions, multi_start_local_optimisation
    rng = np.random.default_rng(4)
    K, n_true = 2000, 30
    p = rng.uniform(-1.5, 1.5, size=(K, 3))
    R, t = random_rotation(rng, 40.0), rng.normal(size=3)
    q = rng.uniform(-1.5, 1.5, size=(K, 3)) @ R.T + t
    q[:n_true] = p[:n_true] @ R.T + t
    n_p = rng.normal(size=(K, 3))
    n_p /= np.linalg.norm(n_p, axis=1, keepdims=True)
    n_q = n_p @ R.T
    # hypotheses: one rough one anchored at a true match, and random wrong ones anchored at outliers
    H = 64
    anchors = np.concatenate([[0], np.arange(n_true, n_true + H - 1)])
    Rh = np.stack([random_rotation(rng, 25.0) @ R] + [random_rotation(rng, None) for _ in range(H - 1)])
    th = q[anchors] - np.einsum("hij,hj->hi", Rh, p[anchors])
    support = (squared_residuals(Rh, th, p, q) < 0.05**2).sum(axis=1).astype(float)
    best = int(np.argmax(support))
    on = LocalOptimisationOptions(lo_anchored=H)
    lo, diag = multi_start_local_optimisation(Rh, th, support, best, p, q, n_q, 0.05, None, on, 0, anchors=anchors,
                                              normals_p=n_p)
    assert np.linalg.norm(lo.R - R) < 1e-6 and lo.support >= n_true and diag["lo_anchored_starts"] >= 1
    off = LocalOptimisationOptions(lo_anchored=0)
    a, _ = multi_start_local_optimisation(Rh, th, support, best, p, q, n_q, 0.05, None, off, 0)
    b, _ = multi_start_local_optimisation(Rh, th, support, best, p, q, n_q, 0.05, None, off, 0, anchors=anchors,
                                          normals_p=n_p)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
