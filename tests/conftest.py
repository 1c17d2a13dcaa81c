"""Fixtures only; helpers are in helpers.py.  Tests using the ``shared_data`` fixture get the ``real_data`` marker."""
import pytest
from helpers import DATA, random_rotation, wavy_surface

# random_rotation / wavy_surface are re-exported for the test files that still import them from conftest
__all__ = ["random_rotation", "wavy_surface"]


@pytest.fixture
def shared_data():
    """Path of the real data folder; skips the test where it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA} (set QREG3D_DATA)")
    return DATA


# Tests of the lab and of the applications above the library (bench, training, reports, metrics, datasets, the
# CLI and the viewer): `python -m pytest -m "not lab"` runs the library's own tests alone.
LAB_FILES = {"test_bench.py", "test_executors.py", "test_report.py", "test_metrics.py", "test_geotransformer.py",
             "test_trust.py", "test_cli.py", "test_cli_edges.py", "test_viewer.py", "test_learned.py",
             "test_loaders.py", "test_real_and_synthetic_pairs.py", "test_bench_records.py", "test_cli_trust.py"}


@pytest.fixture(scope="session")
def room():
    """A synthetic room scan pair and K = 1000 GT + outlier matches at 5 % (the two-point and support tests)."""
    from qreg3d.data.synthetic import correspondences_from_ground_truth, scan_pair

    pair = scan_pair("room", overlap=0.6, seed=0, resolution=(160, 120))
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 1000, 0.05)
    return pair, corr


def pytest_collection_modifyitems(items):
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.real_data)
        if item.path.name in LAB_FILES:
            item.add_marker(pytest.mark.lab)
