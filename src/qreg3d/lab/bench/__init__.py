"""``qreg3d bench``: run estimators over a dataset and write the paper-shaped tables, per-stage times, per-pair
JSON, CDF plots and before/after pictures.

How it is organised (docs/bench.md):

* :class:`BenchConfig` is the whole configuration; its field metadata (help, bounds, flag) is also the
  command line (``qreg3d.cli`` generates ``qreg3d bench``'s options from it).
* :func:`run_pair` ``(cfg, protocol, pair, index) -> {label: record}`` is the per-pair work, a pure function of
  its arguments (every random choice is seeded by ``index``), called from one place (:func:`map_pairs`), so an
  executor can map it; results do not depend on the worker count.
* :func:`benchmark` loads the pairs, maps :func:`run_pair`, summarises (:func:`qreg3d.lab.metrics.summarize`) and
  writes the outputs; :func:`run` returns the summaries only.

Methods are ``name`` or ``name:key=value,...`` (:func:`parse_method_spec`; values parsed by the estimator's
``Options`` field types); the label of a method in every table and file is the spec string.  Resumable (the
per-pair JSON files are the state), Ctrl-C safe.  ``OUT/config.json`` records the settings the per-pair records
depend on; a rerun under other settings is refused rather than mixing results of two configurations.
``OUT/run.json`` records the whole configuration of the last run (methods and workers included)."""
from .config import *  # noqa: F401,F403
from .specs import *  # noqa: F401,F403
from .pairs import *  # noqa: F401,F403
from .loop import *  # noqa: F401,F403
from .outputs import *  # noqa: F401,F403

from . import config, loop, outputs, pairs, specs  # the parts, for tests that patch one (e.g. loop.run_pair)

__all__ = ["BenchConfig", "BenchResult", "MethodSpec", "benchmark", "parse_method_spec", "run", "run_pair",
           "split_methods", "used_with", "view_pair"]


def __getattr__(name):  # the harness' helpers (tests, benchmarks/ scripts) by their old module-level names
    for part in (config, specs, pairs, loop, outputs):
        if hasattr(part, name):
            return getattr(part, name)
    raise AttributeError(f"module 'qreg3d.lab.bench' has no attribute {name!r}")
