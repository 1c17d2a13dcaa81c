"""Checkpoint I/O of the learned matcher: the committed checkpoints and :func:`load_matcher` (tensors and plain
data only, ``torch.load(weights_only=True)``)."""
from __future__ import annotations

from pathlib import Path

from ...data.safe_pickle import load_torch
from .network import Matcher

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "matcher_qreg.pt"

__all__ = ["CHECKPOINT_DIR", "DEFAULT_CHECKPOINT", "load_matcher"]


def load_matcher(checkpoint=None) -> Matcher:
    """A :class:`Matcher` from a checkpoint (a path; None: the committed ``checkpoints/matcher_qreg.pt``).

    Accepts exported files ({"state_dict", "config"}) and trainer checkpoints ({"model", "config", ...}).
    Loaded with ``torch.load(weights_only=True)``: tensors and plain data only, nothing in the file is run;
    a file that asks for anything else raises :class:`~qreg3d.data.safe_pickle.UnsafeFileError` (a
    ValueError) naming the file and the refused global.
    """
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"matcher checkpoint {path} not found")
    blob = load_torch(path, "qreg3d matcher checkpoint")
    try:
        cfg = blob.get("config", {})
        model_cfg = cfg.get("model", cfg) if isinstance(cfg, dict) else {}
        model = Matcher(**{k: model_cfg[k] for k in ("k", "hidden", "dim", "fpfh_scales") if k in model_cfg})
        model.load_state_dict(blob["state_dict"] if "state_dict" in blob else blob["model"])
    except Exception as e:  # not a torch file, not a matcher, or one of another architecture
        raise ValueError(f"{path}: not a qreg3d matcher checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    return model.eval()
