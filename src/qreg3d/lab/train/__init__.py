"""Train the learned matcher of :mod:`qreg3d.frontend.learned` (Q-REG*, paper section 3.3).

    python -m qreg3d.lab.train --config configs/matcher_base.json --steps 5 --out /tmp/x
    python -m qreg3d.lab.train --config configs/matcher_qreg.json --seed 1 --out runs/qreg-s1 [--resume]

Config: :class:`TrainConfig` (with :class:`ModelConfig`, :class:`DataConfig`); a JSON file gives any subset of
its keys, unknown keys are refused by name.  See configs/matcher_base.json (lambda_pose = 0: matching +
confidence loss only) and configs/matcher_qreg.json (lambda_pose > 0: + L_pose through the differentiable Q-REG solver).

Data: synthetic room scan pairs (``qreg3d.data.synthetic.scan_pairs``, seeded) + the real 3DMatch pairs of
``data.real_root`` except the held-out pairs (any pair with a fragment in ``data.holdout_fragments``,
default 21 and 34: 9 of the 19 pairs, never trained on; validation and the benchmark use them).

Outputs in --out: ``last.pt`` (model, optimizer, step, RNG states; ``--resume`` continues from it),
``model.pt`` (float32 state_dict + config only, small), ``log.jsonl`` (one line per logged step / validation).
Both .pt files hold only tensors and plain data (a JSON-able config, the numpy RNG state as a dict of ints)
and are read back with ``torch.load(weights_only=True)``; the preprocessing cache is one ``.npz`` of plain
arrays (``allow_pickle=False``): no file this module reads can run code (docs/file-safety.md)."""
from .config import *  # noqa: F401,F403
from .dataset import *  # noqa: F401,F403
from .evaluate import *  # noqa: F401,F403
from .loop import *  # noqa: F401,F403
from . import config as _config, dataset as _dataset, evaluate as _evaluate, loop as _loop

__all__ = ["DataConfig", "ModelConfig", "PairData", "THRESHOLD", "TrainConfig", "build_training_data", "cache_arrays", "default_real_root", "evaluate", "export", "fragment_views", "load_config", "load_training_data", "pairs_from_cache", "plain_config", "real_pairs", "resume_from", "train"]


def __getattr__(name):  # the helpers by their old module-level names (tests reach _data_key)
    for part in (_config, _dataset, _evaluate, _loop):
        if hasattr(part, name):
            return getattr(part, name)
    raise AttributeError(f"module 'qreg3d.lab.train' has no attribute {name!r}")
