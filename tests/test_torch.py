"""Differentiable Q-REG (qreg3d.core.torch_solver): same math as the numpy path, stable gradients, eq. 9-10 losses."""
import pytest

torch = pytest.importorskip("torch")

import numpy as np  # noqa: E402
from conftest import random_rotation, wavy_surface  # noqa: E402
from torch.autograd import gradcheck  # noqa: E402

from qreg3d.core.hypotheses import PROPER_SIGNS, hypotheses_from_frames  # noqa: E402
from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods  # noqa: E402
from qreg3d.core.torch_solver import one_point_poses, pose_loss, pose_rmse, stable_eigh  # noqa: E402

T64 = torch.float64


def registered_pair(seed=0, n=1500, K=12, noise=0.0):
    rng = np.random.default_rng(seed)
    X = wavy_surface(rng, n, noise)
    R, t = random_rotation(rng), rng.normal(size=3)
    ids = rng.choice(n, K, replace=False)
    return X, X @ R.T + t, ids, R, t


def sym(X):
    return 0.5 * (X + X.mT)


def test_numpy_and_torch_give_the_same_frames_and_poses():
    X, Y, ids, _, _ = registered_pair()
    # numpy path, as in qreg3d.estimators.qreg
    frames_np = []
    for cloud, c in ((X, X[ids]), (Y, Y[ids])):
        idx, _ = neighbourhoods(cloud, c, 50)
        quad = fit_local_quadrics(cloud[idx], c)
        frames_np.append((quad, local_frames(quad)))
    Rn, tn, cn = hypotheses_from_frames(X[ids], Y[ids], frames_np[0][1].axes, frames_np[1][1].axes, PROPER_SIGNS)
    # torch path
    s, g = torch.tensor(X), torch.tensor(Y)
    Rt, tt, ct, fp, fq = one_point_poses(s, g, s[ids], g[ids], k=50, return_frames=True)
    np.testing.assert_array_equal(cn, ct)
    for (_, fn), ft in zip(frames_np, (fp, fq)):
        np.testing.assert_allclose(ft.eigenvalues.numpy(), fn.eigenvalues, atol=1e-9)
        np.testing.assert_allclose(ft.gap.numpy(), fn.gap, atol=1e-9)
        # eigenvector signs are LAPACK's choice: axes agree column by column up to sign
        dots = np.einsum("kij,kij->kj", ft.axes.numpy(), fn.axes)
        np.testing.assert_allclose(np.abs(dots), 1, atol=1e-9)
    # the four proper sign patterns form a group, so the 4 poses per correspondence agree as sets
    Rt, tt = Rt.numpy().reshape(-1, 4, 3, 3), tt.numpy().reshape(-1, 4, 3)
    Rn, tn = Rn.reshape(-1, 4, 3, 3), tn.reshape(-1, 4, 3)
    for c in range(len(ids)):
        for j in range(4):
            d = np.abs(Rn[c] - Rt[c, j]).max(axis=(1, 2)) + np.abs(tn[c] - tt[c, j]).max(axis=1)
            assert d.min() < 1e-9
    # eq. 9 against a plain numpy evaluation
    eps = pose_rmse(torch.tensor(Rn.reshape(-1, 3, 3)), torch.tensor(tn.reshape(-1, 3)), s[ids], g[ids])
    r = np.einsum("hij,kj->hki", Rn.reshape(-1, 3, 3), X[ids]) + tn.reshape(-1, 1, 3) - Y[ids]
    np.testing.assert_allclose(eps.numpy(), np.sqrt((r**2).sum(-1).mean(-1)), atol=1e-12)


def test_batched_and_list_inputs_match_single_pairs():
    pairs = [registered_pair(seed) for seed in (1, 2)]
    S = [torch.tensor(X) for X, *_ in pairs]
    T = [torch.tensor(Y) for _, Y, *_ in pairs]
    P = [s[torch.as_tensor(ids)] for s, (_, _, ids, *_) in zip(S, pairs)]
    Q = [t[torch.as_tensor(ids)] for t, (_, _, ids, *_) in zip(T, pairs)]
    Rb, tb, _ = one_point_poses(torch.stack(S), torch.stack(T), torch.stack(P), torch.stack(Q), k=20)
    listed = one_point_poses(S, T, P, Q, k=20)
    for b, (R1, t1, _) in enumerate(listed):
        torch.testing.assert_close(Rb[b], R1, atol=1e-12, rtol=0)
        torch.testing.assert_close(tb[b], t1, atol=1e-12, rtol=0)


def test_float32_inputs_with_float64_fit():
    X, Y, ids, R, t = registered_pair(noise=0.0)
    s, g = torch.tensor(X, dtype=torch.float32), torch.tensor(Y, dtype=torch.float32)
    Rh, th, _ = one_point_poses(s, g, s[ids], g[ids], fit_dtype=T64)
    assert Rh.dtype == torch.float32 and torch.isfinite(Rh).all()
    eps = pose_rmse(Rh, th, s[ids], g[ids]).reshape(-1, 4).amin(-1)
    assert eps.median() < 1e-3  # exact data: the best sign pattern of most correspondences is right


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    X, Y, ids, _, _ = registered_pair()
    s, g = torch.tensor(X), torch.tensor(Y)
    R, t, _ = one_point_poses(s, g, s[ids], g[ids], k=30)
    Rc, tc, _ = one_point_poses(s.cuda(), g.cuda(), s[ids].cuda(), g[ids].cuda(), k=30)
    assert Rc.is_cuda
    eps, epsc = pose_rmse(R, t, s[ids], g[ids]), pose_rmse(Rc, tc, s[ids].cuda(), g[ids].cuda())
    # sign conventions may differ between CPU and GPU eigensolvers: compare the best pose per correspondence
    torch.testing.assert_close(epsc.reshape(-1, 4).amin(-1).cpu(), eps.reshape(-1, 4).amin(-1), atol=1e-8, rtol=0)


# --------------------------------------------------------------------------------------- stable_eigh
def test_stable_eigh_matches_eigh_on_random_matrices():
    gen = torch.Generator().manual_seed(0)
    A = torch.randn(8, 3, 3, dtype=T64, generator=gen, requires_grad=True)
    C = torch.randn(8, 3, 3, dtype=T64, generator=gen)
    w = torch.tensor([0.3, -1.0, 2.0], dtype=T64)

    def gauge_invariant(eigh):  # eigenvalues and V diag(w) V^T (sign-free) with distinct w
        def f(X):
            L, V = eigh(sym(X))
            return L, (V * w) @ V.mT
        return f

    assert gradcheck(gauge_invariant(stable_eigh), (A,))
    L, V = stable_eigh(sym(A))
    (ga,) = torch.autograd.grad((L.sum() + (V.abs() * C).sum()), A)
    L2, V2 = torch.linalg.eigh(sym(A))
    (gb,) = torch.autograd.grad((L2.sum() + (V2.abs() * C).sum()), A)
    torch.testing.assert_close(ga, gb, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("D", [(1.0, 1.0, 1.0), (0.0, 0.0, 1.0)], ids=["identity", "diag001"])
def test_stable_eigh_at_exact_degeneracy(D):
    A = torch.diag(torch.tensor(D, dtype=T64)).requires_grad_(True)
    # functions that are differentiable at degeneracy: eigenvalue sums within clusters, projector of the
    # simple eigenvalue's eigenvector (diag(0, 0, 1)), and they pass gradcheck
    wts = torch.tensor([0.8, 0.8, 0.8] if D[0] == D[2] else [0.7, 0.7, -1.3], dtype=T64)
    assert gradcheck(lambda X: (stable_eigh(sym(X))[0] * wts).sum() + (stable_eigh(sym(X))[0] ** 2).sum(), (A,))
    if D[0] != D[2]:
        assert gradcheck(lambda X: stable_eigh(sym(X))[1][:, 2:] @ stable_eigh(sym(X))[1][:, 2:].mT, (A,))
    # eigenvector-dependent losses (gauge-dependent inside the degenerate space): finite gradients
    C = torch.randn(3, 3, dtype=T64, generator=torch.Generator().manual_seed(1))
    L, V = stable_eigh(sym(A))
    (g,) = torch.autograd.grad((V * C).sum() + (L * L).sum(), A)
    assert torch.isfinite(g).all()
    # bounded near degeneracy: |F| <= 1 / (2 eps)
    for delta in (1e-3, 1e-6, 1e-9, 1e-12):
        B = (A.detach() + torch.diag(torch.tensor([0.0, delta, 0.0], dtype=T64))).requires_grad_(True)
        (g,) = torch.autograd.grad((stable_eigh(sym(B), 1e-6)[1] * C).sum(), B)
        assert torch.isfinite(g).all() and g.abs().max() < 10 / (2 * 1e-6)


# --------------------------------------------------------------------------------------- eq. 9, eq. 10
def test_gradcheck_pose_rmse_and_pose_loss():
    gen = torch.Generator().manual_seed(2)
    rnd = lambda *s: torch.randn(*s, dtype=T64, generator=gen, requires_grad=True)  # noqa: E731
    R, t, p, q = rnd(5, 3, 3), rnd(5, 3), rnd(7, 3), rnd(7, 3)
    w = torch.rand(7, dtype=T64, generator=gen).add(0.1).requires_grad_(True)
    assert gradcheck(lambda *a: pose_rmse(*a, chunk=2), (R, t, p, q, w))
    assert gradcheck(lambda *a: pose_rmse(*a), (R, t, p, q))
    eps = torch.tensor([0.02, 0.05, 0.3, 0.08, 0.5], dtype=T64, requires_grad=True)  # some above gamma = 0.1
    s = torch.tensor([0.1, 0.9, 0.4, 0.6, 0.05], dtype=T64, requires_grad=True)  # away from s*: no |.| kink
    for kind in ("l1", "l2", "bce"):
        assert gradcheck(lambda s_, e_: pose_loss(s_, e_, 0.1, kind), (s, eps))


def test_gradcheck_whole_chain_points_to_rmse():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(24, 3)) * [1.0, 0.8, 0.6]  # scattered points: well-conditioned, non-degenerate fits
    Rg, tg = random_rotation(rng), rng.normal(size=3)
    Y = X @ Rg.T + tg + rng.normal(scale=0.05, size=X.shape)
    ids = np.array([0, 5, 11])
    s, g = torch.tensor(X, requires_grad=True), torch.tensor(Y, requires_grad=True)

    def chain(s_, g_):
        R, t, _ = one_point_poses(s_, g_, s_[ids], g_[ids], k=12)
        return pose_rmse(R, t, s_[ids], g_[ids])

    _, _, _, fp, fq = one_point_poses(s, g, s[ids], g[ids], k=12, return_frames=True)
    assert min(fp.gap.min(), fq.gap.min()) > 1e-2  # the test's premise: no near-degenerate frame
    assert gradcheck(chain, (s, g), atol=1e-6, rtol=1e-4)


def test_scores_and_soft_targets_receive_gradients():
    X, Y, ids, _, _ = registered_pair(seed=4, n=800, K=10, noise=0.002)
    source, target = torch.tensor(X), torch.tensor(Y)
    logits = torch.zeros(len(ids), len(Y), dtype=T64)
    logits[torch.arange(len(ids)), torch.as_tensor(ids)] = 10.0  # soft matches, ~0.96 on the true points
    logits.requires_grad_(True)
    q = torch.softmax(logits, dim=-1) @ target  # (K, 3) soft target coordinates
    p = source[ids]
    R, t, _ = one_point_poses(source, target, p, q, k=30)
    eps = pose_rmse(R, t, p, q).reshape(len(ids), 4).amin(-1)  # best sign pattern per correspondence
    # scores away from 0.5 (where d bce / d s* = -logit(s) vanishes); gamma clamps a few poses
    scores = torch.linspace(0.2, 0.8, len(ids), dtype=T64).requires_grad_(True)
    gamma = 0.8 * float(eps.detach().max())
    for kind in ("l1", "l2", "bce"):
        loss = pose_loss(scores, eps, gamma, kind)
        gs, gq, gl = torch.autograd.grad(loss, (scores, q, logits), retain_graph=True)
        assert gs.abs().sum() > 0 and gq.abs().sum() > 0 and gl.abs().sum() > 0
        assert torch.isfinite(gq).all() and torch.isfinite(gl).all()
        with torch.no_grad():  # one SGD step on the scores moves them toward the pose quality
            after = pose_loss(scores - 0.05 * gs, eps, gamma, kind)
        assert after < loss
    # detach_target: gradients reach the scores only
    loss = pose_loss(scores, eps, gamma, "l2", detach_target=True)
    gs, gq = torch.autograd.grad(loss, (scores, q), allow_unused=True)
    assert gs.abs().sum() > 0 and gq is None
