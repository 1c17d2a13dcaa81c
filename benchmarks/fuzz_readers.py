"""Structural fuzzing of the point-cloud readers (issue 24): counts off by small amounts, mixed elements, ragged
rows, CR-only line ends, comments holding ``end_header``, truncation, lying zip headers, other .bin layouts
(float32 / float64 x y z where x y z intensity is expected; honest .bin files have KITTI or 8-bit-count intensities).

Each case is an honest file of known points (the reference) with one structural mutation.  A read must give the
reference points or raise PointCloudIOError; anything else is counted: tracebacks (another exception), hangs
(> 5 s) and silent wrong reads (points that differ from the reference).

    python benchmarks/fuzz_readers.py --cases 10000      # prints the counts per format and in total
tests/test_fuzz_structural.py runs a small sample of the same generator.
"""
from __future__ import annotations

import argparse
import io
import pickle
import resource
import signal
import struct
import sys
import tempfile
import time
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np

from qreg3d.data.io import PointCloudIOError, read_points

FORMATS = ("ply-ascii", "ply-binary", "pcd-ascii", "pcd-binary", "npy", "npz", "bin", "pth", "pth-zip")
XYZ = "property float x\nproperty float y\nproperty float z\n"
TORCH_MAGIC = 0x1950A86A20F9469CFC6C


def _ply(pts, rng, ascii_, vcount, fcount, faces_first):
    faces = rng.integers(0, len(pts), size=(fcount if fcount >= 0 else 0, 3))
    vel = f"element vertex {vcount}\n{XYZ}"
    fel = f"element face {fcount}\nproperty list uchar int vertex_indices\n"
    head = "ply\nformat " + ("ascii" if ascii_ else "binary_little_endian") + " 1.0\ncomment end_header inside\n"
    head += (fel + vel if faces_first else vel + fel) + "end_header\n"
    if ascii_:
        vb = "".join(" ".join(repr(float(v)) for v in p) + "\n" for p in pts).encode()
        fb = "".join("3 " + " ".join(str(i) for i in f) + "\n" for f in faces).encode()
    else:
        vb = pts.astype("<f4").tobytes()
        rec = np.zeros(len(faces), [("n", "u1"), ("v", "<i4", (3,))])
        rec["n"], rec["v"] = 3, faces
        fb = rec.tobytes()
    return head.encode() + (fb + vb if faces_first else vb + fb)


def _pcd(pts, ascii_, count):
    head = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {count}\nHEIGHT 1\n"
            f"POINTS {count}\nDATA {'ascii' if ascii_ else 'binary'}\n").encode()
    if ascii_:
        return head + "".join(" ".join(repr(float(v)) for v in p) + "\n" for p in pts).encode()
    return head + pts.astype("<f4").tobytes()


def _npy(pts, rows):
    buf = io.BytesIO()
    np.save(buf, pts)
    return buf.getvalue().replace(f"({len(pts)}, 3)".encode(), f"({rows}, 3)".encode(), 1)


def _zip(name, payload, rng, lie):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:  # a fixed time stamp: the same bytes every run
        z.writestr(zipfile.ZipInfo(name, (2024, 1, 1, 0, 0, 0)), payload, zipfile.ZIP_DEFLATED)
    data = bytearray(buf.getvalue())
    if lie:  # one size field of the local header or the central directory says something else
        where = data.rfind(b"PK\x01\x02") + int(rng.choice([20, 24])) if rng.random() < 0.5 else int(
            rng.choice([18, 22]))
        old = struct.unpack_from("<I", data, where)[0]
        struct.pack_into("<I", data, where, max(0, old + int(rng.choice([-5, -1, 1, 7, 10**6, 2**31]))))
    return bytes(data)


def _ragged(data: bytes, rng) -> bytes:
    lines = data.split(b"\n")
    body = [i for i, ln in enumerate(lines) if ln and ln[:1] in b"-0123456789" and b" " in ln]
    if not body:
        return data
    i = int(rng.choice(body))
    tok = lines[i].split()
    lines[i] = b" ".join(tok[:-1] if rng.random() < 0.5 else tok + [b"1.5"])
    return b"\n".join(lines)


def case(k: int):
    """(format, mutation, file extension, bytes, reference points) of case ``k`` (deterministic)."""
    rng = np.random.default_rng(k)
    fmt = FORMATS[k % len(FORMATS)]
    n = int(rng.integers(3, 30))
    pts = rng.normal(0, 5, (n, 3)).astype(np.float32).astype(np.float64)
    kinds = ["none", "count", "count", "truncate", "append"]
    kinds += {"ply-ascii": ["ragged", "cr", "face-count"], "ply-binary": ["face-count"], "pcd-ascii": ["ragged"],
              "npz": ["zip-lie", "zip-lie"], "pth-zip": ["zip-lie", "zip-lie"], "bin": ["layout"]}.get(fmt, [])
    kind = str(rng.choice(kinds))
    d = int(rng.choice([-2, -1, 1, 2])) if kind in ("count", "face-count") else 0
    if fmt.startswith("ply"):
        nf = int(rng.integers(1, 5))
        data = _ply(pts, rng, fmt == "ply-ascii", n + (d if kind == "count" else 0),
                    nf + (d if kind == "face-count" else 0), bool(rng.random() < 0.5))
        data = data.replace(b"\n", b"\r") if kind == "cr" else data
    elif fmt.startswith("pcd"):
        data = _pcd(pts, fmt == "pcd-ascii", n + d)
    elif fmt == "npy":
        data = _npy(pts, n + d)
    elif fmt == "npz":
        data = _zip("points.npy", _npy(pts, n + d), rng, kind == "zip-lie")
    elif fmt == "bin":
        inten = np.round(rng.uniform(0, 1, (n, 1)), 2) if rng.random() < 0.5 else rng.integers(0, 256, (n, 1))
        xyzi = np.hstack([pts, inten]).astype("<f4")  # KITTI's [0, 1] (in 0.01 steps) or 8-bit counts
        data = (xyzi[:n + d] if d < 0 else xyzi).tobytes() + (b"\x00" * 16 * d if d > 0 else b"")
        if kind == "layout":
            data = pts.astype(rng.choice(["<f4", "<f8"])).tobytes()
        if kind == "count":  # a row more or fewer changes the points: only a cut inside a row is structural
            data = data[:len(data) - int(rng.integers(1, 16))]
    else:
        arr = pts[:n + d] if d < 0 else np.vstack([pts, np.zeros((d, 3))])
        if fmt == "pth":
            data = b"".join(pickle.dumps(o, protocol=2) for o in (TORCH_MAGIC, 1001, {}, arr, []))
        else:
            data = _zip("c/data.pkl", pickle.dumps(arr, protocol=2), rng, kind == "zip-lie")
        if kind == "count":
            kind = "count (changes the array: must read the changed array)"
            pts = arr
    if fmt in ("ply-ascii", "pcd-ascii") and kind == "ragged":
        data = _ragged(data, rng)
    if kind == "truncate" and fmt.endswith("ascii"):  # cut at a token boundary: a number cut short is a value
        data = data.rstrip()
        data = data[:data.rfind(b" ")] + b"\n"
    elif kind == "truncate":
        data = data[:len(data) - int(rng.integers(1, 9))]
    if kind == "append":
        data = data + bytes(rng.integers(0, 256, int(rng.integers(3, 20)), dtype=np.uint8))
        if fmt == "bin" and len(data) % 16 == 0:  # no header, no terminator: 16 bytes more are one point more
            kind = "append (a whole row: the file holds one point more, must read it or refuse)"
            pts = np.frombuffer(data, "<f4").reshape(-1, 4)[:, :3].astype(np.float64)
    ext = "." + fmt[:3]
    return fmt, kind, ext, data, pts


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang


def outcome(path: Path, data: bytes, ref: np.ndarray, limit_s: int = 5) -> str:
    """'ok' (reference points), 'refused' (PointCloudIOError), 'wrong', 'traceback: ...' or 'hang'."""
    path.write_bytes(data)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(limit_s)
    try:
        got = read_points(path)
    except PointCloudIOError as e:
        return "refused" if "\n" not in str(e) and str(path) in str(e) else f"traceback: bad message {e!r}"
    except _Hang:
        return "hang"
    except Exception as e:  # noqa: BLE001 - this is what the campaign counts
        return f"traceback: {type(e).__name__}: {e}"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return "ok" if got.shape == ref.shape and np.array_equal(got, ref) else "wrong"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--start", type=int, default=0)
    args = ap.parse_args(argv)
    counts, bad, t0 = Counter(), [], time.perf_counter()
    rss0, slowest, grew = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, (0.0, None), (0, None)
    last_rss = rss0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.start, args.start + args.cases):
            fmt, kind, ext, data, ref = case(k)
            t = time.perf_counter()
            res = outcome(Path(tmp) / f"c{ext}", data, ref)
            slowest = max(slowest, (time.perf_counter() - t, k))
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            grew, last_rss = max(grew, (rss - last_rss, k)), rss
            key = res if not res.startswith("traceback") else "traceback"
            counts[fmt, key] += 1
            counts["all", key] += 1
            if key in ("traceback", "hang", "wrong"):
                bad.append((k, fmt, kind, res[:200]))
    for fmt in FORMATS + ("all",):
        row = {key: counts[fmt, key] for key in ("ok", "refused", "traceback", "hang", "wrong")}
        print(f"{fmt:11s} " + "  ".join(f"{key} {v:5d}" for key, v in row.items()))
    for b in bad[:20]:
        print("case", *b)
    print(f"{args.cases} cases in {time.perf_counter() - t0:.0f} s; slowest case {slowest[1]}: {slowest[0]:.2f} s; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB (after the imports "
          f"{rss0 / 1024:.0f} MB; files under 1 KB each; the largest rise, {grew[0] / 1024:.0f} MB, at case {grew[1]})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
