"""Rewrite the README's generated tables from the committed results files (and check them).

    python benchmarks/readme_tables.py            # rewrite every generated block of README.md in place
    python benchmarks/readme_tables.py --check    # exit 1, naming the block, where README and results disagree

A generated block is

    <!-- generated: benchmarks/results_X.md table N -->
    ...
    <!-- end generated -->

and holds the N-th markdown table (1-based) of that results file, as the benchmark printed it.  The results files
are written by the benchmark scripts; nobody edits a number in the README by hand (tests/test_readme.py).
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- generated: (?P<src>\S+) table (?P<n>\d+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def tables(text: str) -> list[str]:
    """The markdown tables of ``text`` (runs of lines starting with '|'), each with its trailing newline."""
    out, cur = [], []
    for line in text.splitlines(keepends=True):
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            out.append("".join(cur))
            cur = []
    if cur:
        out.append("".join(cur))
    return out


def generate(readme: str, root: Path = ROOT) -> str:
    """``readme`` with every generated block refilled from its results file."""
    def fill(m):
        found = tables((root / m["src"]).read_text())
        n = int(m["n"])
        if not 1 <= n <= len(found):
            raise SystemExit(f"{m['src']} has {len(found)} tables, the README asks for table {n}")
        return m.group(1) + found[n - 1] + m.group(5)
    return BLOCK.sub(fill, readme)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 on a difference")
    ap.add_argument("--readme", default=str(ROOT / "README.md"))
    args = ap.parse_args(argv)
    path = Path(args.readme)
    old = path.read_text()
    new = generate(old)
    if args.check:
        stale = [m["src"] for m, g in zip(BLOCK.finditer(old), BLOCK.finditer(new)) if m["body"] != g["body"]]
        for s in stale:
            print(f"README.md: the table from {s} differs from the results file: run python benchmarks/readme_tables.py")
        return 1 if stale else 0
    path.write_text(new)
    print(f"wrote {path} ({len(BLOCK.findall(new))} generated tables)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
