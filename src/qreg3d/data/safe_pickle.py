"""Loading pickled and torch files without running code from them.

A pickle names the functions that rebuild its objects, and ``pickle.load`` calls whatever it names
(``os.system`` included).  Every pickle qreg3d reads (3DMatch / KITTI metadata ``.pkl``, legacy torch
``.pth`` clouds, the numpy content of zip ``.pth`` files) goes through :func:`load_pickle`, whose
unpickler resolves only an allow-list (:data:`ALLOWED_GLOBALS`): numpy arrays, numpy dtypes and
scalars of plain numeric / string types, and plain Python data (numbers, str, bytes, list, tuple, dict,
set).  Anything else is refused with :class:`UnsafeFileError` naming the file and the global.  The
allowed numpy constructors are wrapped so that their arguments are checked: no object arrays, no
structured dtypes, no allocation larger than the data the file holds.

Torch files (checkpoints, zip ``.pth``) are read with ``torch.load(weights_only=True)``
(:func:`load_torch`): tensors and plain data only.

Design notes and the reasons: docs/file-safety.md.
"""
from __future__ import annotations

import _compat_pickle
import io
import math
import pickle
import re
from pathlib import Path

import numpy as np

from .errors import PointCloudIOError, one_line

try:  # numpy >= 2 (numpy 1.x pickles name numpy.core, numpy 2.x pickles numpy._core)
    from numpy._core import multiarray as _multiarray, numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray, numeric as _numeric

__all__ = ["UnsafeFileError", "ALLOWED_GLOBALS", "loads", "load_pickle", "load_torch"]

PLAIN = "only numpy arrays and plain Python data are allowed"
TORCH_PLAIN = "torch files may hold only tensors and plain Python data; loaded with weights_only=True"
_KINDS = "biufcSU"  # dtype kinds a pickle may build: bool, int, uint, float, complex, bytes, str
_MAX_EMPTY = 1 << 20  # bytes _reconstruct may allocate before the data arrives (numpy writes shape (0,))
_LATIN1 = {"latin1", "latin-1", "latin_1", "iso-8859-1", "iso8859-1", "l1"}
PERSISTENT_ID = "a persistent id (torch tensor storage)"


class UnsafeFileError(PointCloudIOError):
    """A file asks to load a global outside the allow-list (it could run code); nothing of it was run."""

    def __init__(self, path, name: str, allowed: str = PLAIN):
        self.path, self.name = Path(path), name
        super().__init__(f"{path}: refuses to load {name} ({allowed})")

    @property
    def holds_tensors(self) -> bool:
        """The refused global is torch's (or a tensor storage): ``torch.load(weights_only=True)`` may read it."""
        return self.name.startswith("torch.") or self.name == PERSISTENT_ID


class _Refused(pickle.UnpicklingError):
    """Raised inside the unpickler; :func:`load_pickle` turns it into an :class:`UnsafeFileError`."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name


# ----------------------------------------------------------------------------- the allow-list
class _NdarrayType:
    """Stands for ``numpy.ndarray`` in a pickle: the class itself is only ever an argument of
    ``_reconstruct``; handing it out would let a pickle call ``ndarray(shape)`` with any shape."""

    __slots__ = ()


_NDARRAY = _NdarrayType()


def _plain_dtype(dt, what="numpy dtype") -> np.dtype:
    if not isinstance(dt, np.dtype):
        raise pickle.UnpicklingError(f"{what}: expected a numpy dtype, got {type(dt).__name__}")
    if dt.kind not in _KINDS or dt.fields is not None or dt.subdtype is not None or dt.itemsize == 0 \
            or dt.metadata is not None:
        raise _Refused(f"numpy dtype {str(dt)[:40]!r}")
    return dt


def _dtype(spec, align=False, copy=False):
    """``numpy.dtype`` for a type string ('f8', '<i4', 'U5', ...) of a plain numeric / string type."""
    if not isinstance(spec, str):
        raise _Refused(f"numpy dtype of a {type(spec).__name__}")
    try:
        dt = np.dtype(spec, align=bool(align), copy=bool(copy))
    except (TypeError, ValueError) as e:
        raise pickle.UnpicklingError(f"bad numpy dtype {spec[:40]!r} ({e})") from None
    return _plain_dtype(dt)


def _shape(shape) -> tuple:
    if not (isinstance(shape, tuple) and len(shape) <= 64
            and all(type(s) is int and s >= 0 for s in shape)):
        raise pickle.UnpicklingError(f"bad numpy array shape {str(shape)[:60]}")
    return shape


def _reconstruct(subtype, shape, dtype):
    """``numpy.core.multiarray._reconstruct``: the empty array that BUILD then fills."""
    if subtype is not _NDARRAY:
        raise _Refused(f"numpy array of type {type(subtype).__name__}")
    dt = _plain_dtype(dtype) if isinstance(dtype, np.dtype) else _dtype(_text(dtype))
    if math.prod(_shape(shape)) * dt.itemsize > _MAX_EMPTY:
        raise pickle.UnpicklingError(f"numpy _reconstruct of shape {shape} is larger than any pickle writes")
    return _multiarray._reconstruct(np.ndarray, shape, dt)


def _scalar(dtype, data):
    """``numpy.core.multiarray.scalar``: a numpy number / string from its bytes."""
    dt = _plain_dtype(dtype)
    raw = _raw(data)
    if len(raw) != dt.itemsize:
        raise pickle.UnpicklingError(f"numpy scalar of {dt} needs {dt.itemsize} bytes, got {len(raw)}")
    return _multiarray.scalar(dt, raw)


def _frombuffer(buf, dtype, shape, order):
    """``numpy.core.numeric._frombuffer`` (protocol 5 pickles of arrays)."""
    dt = _plain_dtype(dtype)
    if not isinstance(buf, (bytes, bytearray)) or order not in ("C", "F", "A", "K"):
        raise pickle.UnpicklingError("bad numpy _frombuffer arguments")
    if math.prod(_shape(shape)) * dt.itemsize != len(buf):
        raise pickle.UnpicklingError(f"numpy array of shape {shape} does not match its {len(buf)} bytes")
    return _numeric._frombuffer(buf, dt, shape, order)


def _text(s) -> str:
    if isinstance(s, (bytes, bytearray)):
        return bytes(s).decode("latin-1")
    if isinstance(s, str):
        return s
    raise pickle.UnpicklingError(f"expected a string, got {type(s).__name__}")


def _raw(data) -> bytes:
    """Array / scalar bytes: bytes, or str (Python 2 pickles read with encoding='latin1')."""
    if isinstance(data, (bytes, bytearray)):
        return bytes(data)
    if isinstance(data, str):
        return data.encode("latin-1")
    raise pickle.UnpicklingError(f"expected bytes, got {type(data).__name__}")


def _latin1_arg(args) -> bytes:
    """(str, 'latin1'): how protocol 0-2 pickles store bytes."""
    if len(args) == 2 and isinstance(args[0], str) and isinstance(args[1], str) and args[1].lower() in _LATIN1:
        return args[0].encode("latin-1")
    raise _Refused("a bytes conversion other than latin-1")


def _encode(*args):
    return _latin1_arg(args)


def _bytes(*args):
    return b"" if not args else _latin1_arg(args)


def _bytearray(*args):
    if not args:
        return bytearray()
    if len(args) == 1 and isinstance(args[0], (bytes, bytearray)):
        return bytearray(args[0])
    return bytearray(_latin1_arg(args))


def _collection(kind):
    def make(*args):
        if len(args) > 1 or (args and not isinstance(args[0], (list, tuple, set, frozenset))):
            raise pickle.UnpicklingError(f"bad {kind.__name__} arguments")
        return kind(*args)
    return make


def _complex(*args):
    if len(args) > 2 or not all(type(a) in (int, float) for a in args):
        raise pickle.UnpicklingError("bad complex arguments")
    return complex(*args)


#: "module.name" a pickle may refer to -> what it gets (checked wrappers, never the raw numpy callables).
ALLOWED_GLOBALS: dict[str, object] = {
    "numpy.dtype": _dtype,
    "numpy.ndarray": _NDARRAY,
    "_codecs.encode": _encode,
    "builtins.bytes": _bytes,
    "builtins.bytearray": _bytearray,
    "builtins.set": _collection(set),
    "builtins.frozenset": _collection(frozenset),
    "builtins.complex": _complex,
}
for _core in ("numpy.core", "numpy._core"):
    ALLOWED_GLOBALS.update({f"{_core}.multiarray._reconstruct": _reconstruct,
                            f"{_core}.multiarray.scalar": _scalar,
                            f"{_core}.numeric._frombuffer": _frombuffer})


# ----------------------------------------------------------------------------- the unpickler
# The pure-Python unpickler, on an in-memory buffer: a declared length never allocates more than the
# file holds (the C unpickler allocates a BINBYTES8 length or a memo index before reading), and its
# dispatch table lets BUILD be restricted.
def _counted(op):
    """An opcode handler that first counts itself against the budget (opcodes, MARK depth)."""
    def run(self):
        self.ops += 1
        if self.ops > self.budget.max_pickle_opcodes or len(self.metastack) > self.budget.max_pickle_marks:
            raise _OverBudget(f"more than {self.budget.max_pickle_opcodes} opcodes or "
                              f"{self.budget.max_pickle_marks} nested marks")
        op(self)
    return run


class _OverBudget(pickle.UnpicklingError):
    """The pickle runs past the opcode budget (:class:`qreg3d.data.budget.Budget`)."""


class _Unpickler(pickle._Unpickler):
    dispatch = dict(pickle._Unpickler.dispatch)
    ops = 0
    budget = None

    def find_class(self, module, name):
        key = f"{module}.{name}"
        if self.proto < 3 and self.fix_imports:  # Python 2 names (__builtin__.set, ...)
            if (module, name) in _compat_pickle.NAME_MAPPING:
                module, name = _compat_pickle.NAME_MAPPING[(module, name)]
            elif module in _compat_pickle.IMPORT_MAPPING:
                module = _compat_pickle.IMPORT_MAPPING[module]
        obj = ALLOWED_GLOBALS.get(f"{module}.{name}")
        if obj is None:
            raise _Refused(key[:100])
        return obj

    def persistent_load(self, pid):
        raise _Refused(PERSISTENT_ID)

    def _load_build(self):
        """BUILD (``__setstate__``) only on numpy arrays and dtypes, with checked state."""
        state = self.stack.pop()
        inst = self.stack[-1]
        if type(inst) is np.ndarray:
            _check_array_state(inst, state)
            inst.__setstate__(state)
        elif isinstance(inst, np.dtype):
            inst.__setstate__(_dtype_state(inst, state))
        else:
            raise _Refused(f"state of a {type(inst).__name__}")

    dispatch[pickle.BUILD[0]] = _load_build
    dispatch = {k: _counted(v) for k, v in dispatch.items()}


def _check_array_state(arr, state):
    if not isinstance(state, tuple) or len(state) not in (4, 5):
        raise pickle.UnpicklingError("bad numpy array state")
    shape, dtype, _fortran, data = state[-4:]
    dt = _plain_dtype(dtype)
    if math.prod(_shape(shape)) * dt.itemsize != len(_raw(data)):
        raise pickle.UnpicklingError(f"numpy array of shape {shape} and dtype {dt} does not match "
                                     f"its {len(data)} bytes of data")


def _dtype_state(dt, state):
    """The state numpy itself gives ``dt``, with only the byte order taken from the file."""
    if not (isinstance(state, tuple) and len(state) >= 5 and state[1] in ("<", ">", "|", "=")
            and state[2:5] == (None, None, None)):
        raise _Refused("a numpy dtype state with fields or sub-arrays")
    own = list(dt.__reduce__()[2])
    if dt.byteorder != "|" and state[1] in ("<", ">"):
        own[1] = state[1]
    return tuple(own)


def loads(data: bytes, count: int = 1) -> list:
    """``count`` pickles stored one after the other in ``data``, through the restricted unpickler.

    Raises ``_Refused`` (a ``pickle.UnpicklingError``) for anything outside :data:`ALLOWED_GLOBALS`,
    and whatever a malformed stream raises; use :func:`load_pickle` for one named error.
    """
    from .budget import limits

    f, out, ops = io.BytesIO(data), [], 0
    for _ in range(count):
        u = _Unpickler(f, encoding="latin1")
        u.ops, u.budget = ops, limits()
        out.append(u.load())
        ops = u.ops
    return out


def load_pickle(path, count: int = 1, what: str = "pickle", data: bytes | None = None) -> list:
    """The first ``count`` pickles of file ``path`` (or of ``data``, read from it), restricted to numpy
    arrays and plain data.

    Raises :class:`UnsafeFileError` (a :class:`PointCloudIOError`) naming the file and the refused
    global, or :class:`PointCloudIOError` for an empty, unreadable or malformed file.
    """
    path = Path(path)
    if data is None:
        try:
            data = path.read_bytes()
        except OSError as e:
            raise PointCloudIOError(f"{path}: cannot read ({e.strerror or e})") from None
    if not data:
        raise PointCloudIOError(f"{path}: empty file")
    try:
        return loads(data, count)
    except _Refused as e:
        raise UnsafeFileError(path, e.name) from None
    except _OverBudget as e:
        raise PointCloudIOError(f"{path}: {what} is over the budget for one file ({e})") from None
    except Exception as e:  # noqa: BLE001 - whatever a malformed stream raises, it is a bad file
        raise PointCloudIOError(f"{path}: not a valid {what} ({one_line(e)})") from None


def load_torch(path, what: str = "readable torch file"):
    """``torch.load(path, map_location="cpu", weights_only=True)`` with one named error.

    Raises :class:`UnsafeFileError` naming the file and the first global that torch's weights-only
    unpickler refuses, or :class:`PointCloudIOError` for a file torch cannot read; ImportError
    without torch.
    """
    import torch

    from .budget import check_torch_file

    path = Path(path)
    try:
        check_torch_file(path, what)  # zip members and pickle opcodes before torch allocates for them
    except OSError as e:
        raise PointCloudIOError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:  # a refused global, or a malformed pickle
        name = _refused_by_torch(path, str(e))
        if name is not None:
            raise UnsafeFileError(path, name, TORCH_PLAIN) from None
        detail = str(e).split("WeightsUnpickler error:", 1)[-1].split("Check the documentation")[0]
        raise PointCloudIOError(f"{path}: not a {what} (UnpicklingError: {' '.join(detail.split())[:200]})") \
            from None
    except Exception as e:  # noqa: BLE001 - not a torch file, truncated, corrupt zip, ...
        raise PointCloudIOError(f"{path}: not a {what} ({one_line(e)})") from None


def _refused_by_torch(path: Path, message: str) -> str | None:
    """The global torch's weights-only load refused, read from the file without running it, else from
    torch's message; None where the load failed for another reason."""
    import torch

    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # noqa: BLE001 - legacy (non-zip) or corrupt files: use the message
        names = []
    if names:
        return names[0]
    m = re.search(r"GLOBAL ([\w.]+)", message) or re.search(r"but got <class '([\w.]+)'>", message)
    return m.group(1) if m else None
