"""A sample of benchmarks/fuzz_readers.py's structural mutations (the 10 000-case campaign runs there): every
mutated file reads the reference points or is refused with PointCloudIOError, in one line, within 5 s."""
import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "fuzz_readers", Path(__file__).parents[1] / "benchmarks" / "fuzz_readers.py")
fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzz)


@pytest.mark.parametrize("start", range(0, 900, 150))
def test_structural_mutations_read_right_or_are_refused(tmp_path, start):
    for k in range(start, start + 150):
        fmt, kind, ext, data, ref = fuzz.case(k)
        res = fuzz.outcome(tmp_path / f"c{ext}", data, ref)
        assert res in ("ok", "refused"), f"case {k} ({fmt}, {kind}): {res}"
