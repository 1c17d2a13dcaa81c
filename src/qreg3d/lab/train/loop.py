"""The training loop: steps, logging, validation, checkpoints (``last.pt``, loaded with ``weights_only=True``) and the exported model."""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ...data.io import ENTRY_ERRORS, PointCloudIOError, one_line
from ...data.safe_pickle import load_torch
from ...frontend.learned import Matcher, matcher_losses, pose_loss_term
from .dataset import load_training_data, real_pairs
from .evaluate import evaluate

__all__ = ["export", "plain_config", "resume_from", "train"]


# ----------------------------------------------------------------------------- training
def plain_config(cfg) -> dict:
    """The config (a :class:`TrainConfig`) as JSON data (str / int / float / bool / None / list / dict): what a
    checkpoint stores, so that it loads with ``torch.load(weights_only=True)``; TypeError for anything else."""
    return json.loads(json.dumps(dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg))


def export(model, cfg, path):
    """Small file: float32 state_dict + config."""
    sd = {k: v.detach().to("cpu", torch.float32).clone() for k, v in model.state_dict().items()}
    torch.save({"state_dict": sd, "config": plain_config(cfg)}, path)


def resume_from(path, model, opt, rng) -> int:
    """Restore model, optimizer and RNG states from a ``last.pt`` (``torch.load(weights_only=True)``);
    returns its step. PointCloudIOError (UnsafeFileError for a file that asks to run code) naming the file."""
    ck = load_torch(path, "qreg3d training checkpoint")
    try:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
        return int(ck["step"])
    except ENTRY_ERRORS + (RuntimeError,) as e:
        raise PointCloudIOError(f"{path}: not a qreg3d training checkpoint ({one_line(e)})") from None


def _step(model, opt, pr, cfg, rng, step: int) -> dict:
    """One optimisation step on pair ``pr``: the matching and confidence losses, plus the pose loss (the paper's
    Q-REG*, eq. 10) from ``cfg.pose_start`` on; returns the step's statistics."""
    model.train()
    si, ti, pos = pr.sample(rng, cfg.num_source, cfg.num_target)
    fs, ft = model.describe(pr.gs, si), model.describe(pr.gt, ti)
    o = model.match(fs, ft, torch.as_tensor(pr.gt.points[ti], dtype=fs.dtype))
    pos_t = torch.as_tensor(pos)
    correct = pos_t[torch.arange(len(si)), o["j"]]
    losses = matcher_losses(o, pos_t, correct)
    loss = losses["match"] + cfg.conf_weight * losses["conf"]
    stats = {"match": losses["match"].item(), "conf": losses["conf"].item(), "acc": float(correct.float().mean())}
    if cfg.lambda_pose > 0 and step >= cfg.pose_start and int(pr.has_pos[si].sum()) >= 3:
        ev = pr.gs.points[si[pr.has_pos[si]]]
        lp = pose_loss_term(o, torch.as_tensor(pr.gs.points[si]), torch.as_tensor(pr.dense_s),
                            torch.as_tensor(pr.dense_t), pr.T, ev, num=cfg.pose_num, k=cfg.pose_k, gamma=cfg.gamma,
                            kind=cfg.pose_kind, among=correct if cfg.pose_on == "correct" else None)
        loss = loss + cfg.lambda_pose * lp["pose"]
        stats.update(pose=lp["pose"].item(), pose_good=lp["pose_good"])
    opt.zero_grad()
    loss.backward()
    for prm in model.parameters():  # a degenerate patch may leave a non-finite gradient: drop it
        if prm.grad is not None:
            torch.nan_to_num_(prm.grad, nan=0.0, posinf=0.0, neginf=0.0)
    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt.step()
    return stats


def _progress_bar(cfg, step: int, log):
    """(tqdm bar or None, the function that writes a log line above it)."""
    try:
        from tqdm import tqdm  # the torch extra installs it; without it: log lines only
    except ImportError:
        return None, log
    bar = tqdm(total=cfg.steps, initial=step, file=sys.stderr, desc=cfg.name, dynamic_ncols=True)
    return bar, (bar.write if log is print else log)  # log lines above the bar, not through it


def _save(path, model, opt, step, cfg, rng):
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                "config": plain_config(cfg), "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state()}, path)


def train(cfg, out_dir, resume=False, log=print):
    """Train a :class:`~qreg3d.frontend.learned.Matcher` with ``cfg`` (:class:`TrainConfig`) into ``out_dir``:
    ``log.jsonl``, ``last.pt`` (every ``save_every`` steps; ``resume=True`` continues from it) and ``model.pt``
    (float32 weights + config).  Returns the model."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = Matcher(**dataclasses.asdict(cfg.model))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, last = 0, out / "last.pt"
    if resume and last.exists():
        step = resume_from(last, model, opt, rng)
        log(f"resumed from {last} at step {step}")
    t0 = time.perf_counter()
    data = load_training_data(cfg, log)
    val = []
    if cfg.val_every and cfg.val_pairs:
        val = real_pairs(cfg.data.real_root, cfg.data.holdout_fragments, True, cfg.dense_voxel)[: cfg.val_pairs]
    log(f"{len(data)} training pairs, {len(val)} validation pairs, data {time.perf_counter() - t0:.1f} s")
    bar, write = _progress_bar(cfg, step, log)
    t_train, acc = time.perf_counter(), {}
    with open(out / "log.jsonl", "a") as logf:
        def record(rec):
            write(json.dumps(rec))
            logf.write(json.dumps(rec) + "\n")
            logf.flush()

        while step < cfg.steps:
            for k, v in _step(model, opt, data[rng.integers(len(data))], cfg, rng, step).items():
                acc.setdefault(k, []).append(v)
            step += 1
            if bar is not None:
                bar.update(1)
            if step % cfg.log_every == 0 or step == cfg.steps:
                record({"step": step, "time": round(time.perf_counter() - t_train, 1),
                        **{k: round(float(np.mean(v)), 4) for k, v in acc.items()}})
                acc = {}
            if val and step % cfg.val_every == 0:
                record({"step": step, "val": evaluate(model, val, cfg.voxel_size, cfg.dense_voxel, (cfg.val_method,))})
            if step % cfg.save_every == 0 or step == cfg.steps:
                _save(last, model, opt, step, cfg, rng)
    if bar is not None:
        bar.close()
    export(model, cfg, out / "model.pt")
    log(f"done: step {step}, training {time.perf_counter() - t_train:.1f} s, wrote {out / 'model.pt'}")
    return model
