"""Evaluation and training, above the library (which never imports it): the benchmark harness, metrics, executors, reports, plots, the trust suite, training."""

__all__: list[str] = []
