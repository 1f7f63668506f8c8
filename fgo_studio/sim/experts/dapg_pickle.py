"""Read an ``mjrl`` DAPG policy pickle without running any of its code.

Loading such a pickle with :func:`pickle.load` runs whatever callables the file names. This
module never does: :class:`_SafeUnpickler` resolves each global the file names to an inert
stand-in of ours (records that only store their state, and array rebuilders written here),
refuses every other global with a one-line :class:`DapgImportError`, refuses persistent ids, and
lets ``BUILD`` set the state of its own stand-ins only. The tensors inside are
``torch.storage._load_from_bytes(bytes)`` blobs in torch's legacy ``torch.save`` layout (five
small pickles, then raw storages); :func:`_load_legacy_storage` parses them with a second
restricted unpickler and ``numpy.frombuffer``. Torch is never imported.

The file holds an ``mjrl.policies.gaussian_mlp.MLP`` whose ``model`` is an
``mjrl.utils.fc_network.FCNetwork`` (``fc_layers``: a ``ModuleList`` of ``Linear``; ``in_shift``,
``in_scale``, ``out_shift``, ``out_scale`` tensors; ``nonlinearity`` = ``torch.tanh``) and whose
``log_std`` is a tensor; :func:`read_dapg_pickle` returns those arrays as :class:`DapgWeights`.
"""

from __future__ import annotations

import collections
import io
import os
import pickle
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fgo_studio.errors import ConfigError

MAX_FILE_BYTES = 64 * 2**20
"""Largest pickle :func:`read_dapg_pickle` accepts [bytes] (the hand_dapg ones are 39–81 kB)."""
NONLINEARITIES = ("tanh", "relu")
"""The two nonlinearities ``FCNetwork`` offers."""


class DapgImportError(ConfigError):
    """A DAPG pickle is malformed, truncated, or names something the converter refuses to load."""


# --- inert stand-ins ------------------------------------------------------------------------
class _Record:
    """Stand-in for a class the pickle names: keeps the constructor arguments and the state."""

    origin = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def attrs(self) -> dict:
        """The recorded instance dictionary (``BUILD`` state, or its dict part)."""
        s = self.state
        if isinstance(s, tuple) and len(s) == 2 and isinstance(s[0], dict):
            s = s[0]
        if not isinstance(s, dict):
            raise DapgImportError(f"a pickled {self.origin} has no attribute dictionary (found {type(s).__name__})")
        return s


_RECORD_TYPES: dict[str, type[_Record]] = {}


def _record_type(origin: str) -> type[_Record]:
    if origin not in _RECORD_TYPES:
        _RECORD_TYPES[origin] = type(origin.rsplit(".", 1)[-1], (_Record,), {"origin": origin})
    return _RECORD_TYPES[origin]


@dataclass(frozen=True)
class _Function:
    """Stand-in for a torch nonlinearity function (``torch.tanh``) the pickle names."""

    name: str


class _Namespace:
    """Stand-in for ``torch._C._VariableFunctions``: only :func:`_getattr` looks into it."""


_NDARRAY = object()
"""Stand-in for the class ``numpy.ndarray`` (only ``_reconstruct`` accepts it)."""

_DTYPES = {"f2", "f4", "f8", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "b1"}


class _Dtype:
    """Stand-in for ``numpy.dtype(name, align, copy)``; ``BUILD`` brings its byte order."""

    def __init__(self, name: Any, align: Any = 0, copy: Any = 1) -> None:
        if not isinstance(name, str) or name not in _DTYPES:
            raise DapgImportError(f"numpy dtype {name!r} is not one of the plain numeric dtypes the converter reads")
        self.name = name
        self.order = "<"

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) >= 2 and state[1] in ("<", ">", "|", "="):
            self.order = state[1]

    def numpy(self) -> np.dtype:
        order = "<" if self.order in ("|", "=") else self.order
        return np.dtype(order + self.name)


class _NdarrayStub:
    """What ``numpy.core.multiarray._reconstruct`` returns here; ``BUILD`` fills it from raw bytes."""

    def __init__(self) -> None:
        self.array: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if not (isinstance(state, tuple) and len(state) == 5):
            raise DapgImportError("a pickled numpy array has an unexpected state (expected 5 fields)")
        _version, shape, dtype, fortran, raw = state
        if not isinstance(dtype, _Dtype):
            raise DapgImportError("a pickled numpy array holds objects, not numbers; the converter refuses it")
        if not (isinstance(shape, tuple) and all(isinstance(n, int) and n >= 0 for n in shape)):
            raise DapgImportError(f"a pickled numpy array has a bad shape {shape!r}")
        if isinstance(raw, str):  # protocol 2 (Python 2) arrays keep their bytes in a latin-1 str
            raw = raw.encode("latin-1")
        if not isinstance(raw, (bytes, bytearray)):
            raise DapgImportError("a pickled numpy array has no raw bytes")
        dt = dtype.numpy()
        n = int(np.prod(shape, dtype=np.int64))
        if len(raw) != n * dt.itemsize:
            raise DapgImportError(f"a pickled numpy array of shape {shape} holds {len(raw)} bytes, expected {n * dt.itemsize}")
        self.array = np.frombuffer(bytes(raw), dt).reshape(shape, order="F" if fortran else "C").astype(dt.newbyteorder("="))


def _reconstruct(cls: Any, shape: Any, dtype_code: Any) -> _NdarrayStub:
    if cls is not _NDARRAY:
        raise DapgImportError("numpy _reconstruct is only accepted for numpy.ndarray")
    return _NdarrayStub()


def _scalar(dtype: Any, raw: Any = None) -> Any:
    if not isinstance(dtype, _Dtype) or not isinstance(raw, (bytes, str)):
        raise DapgImportError("a pickled numpy scalar is not a plain number")
    raw = raw.encode("latin-1") if isinstance(raw, str) else raw
    dt = dtype.numpy()
    if len(raw) != dt.itemsize:
        raise DapgImportError("a pickled numpy scalar has the wrong number of bytes")
    return np.frombuffer(raw, dt)[0].item()


def _getattr(obj: Any, name: Any, *default: Any) -> _Function:
    """``getattr(torch._C._VariableFunctions, "tanh")`` only: how 2018 torch pickled ``torch.tanh``."""
    if isinstance(obj, _Namespace) and name in NONLINEARITIES:
        return _Function(name)
    raise DapgImportError(f"getattr(..., {name!r}) is refused: only torch.tanh/torch.relu are accepted")


def _codecs_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    """``_codecs.encode(str, "latin1")``: how protocol-2 pickles store ``bytes``."""
    if isinstance(text, str) and encoding in ("latin1", "latin-1"):
        return text.encode("latin-1")
    raise DapgImportError("_codecs.encode is only accepted for latin-1 byte strings")


def _thnn_backend(*args: Any) -> None:
    """``torch.nn.backends.thnn._get_thnn_function_backend()`` of torch ≤ 1.0; not needed here."""
    return None


def _array(x: Any, what: str) -> np.ndarray:
    if isinstance(x, _NdarrayStub):
        x = x.array
    if not isinstance(x, np.ndarray):
        raise DapgImportError(f"{what} is not an array (found {type(x).__name__})")
    return x


def _rebuild_tensor_v2(storage: Any, offset: Any, size: Any, stride: Any, *rest: Any) -> np.ndarray:
    """``torch._utils._rebuild_tensor_v2`` as a bounds-checked strided copy of the storage."""
    storage = _array(storage, "a tensor's storage")
    if not (isinstance(offset, int) and isinstance(size, tuple) and isinstance(stride, tuple) and len(size) == len(stride)
            and all(isinstance(v, int) and v >= 0 for v in (offset, *size, *stride))):
        raise DapgImportError("a pickled tensor has a bad offset, size or stride")
    if any(s == 0 for s in size):
        return np.zeros(size, storage.dtype)
    if int(np.prod(size, dtype=np.int64)) > storage.size:
        raise DapgImportError(f"a pickled tensor of shape {size} has more elements than its storage ({storage.size})")
    last = offset + sum((n - 1) * st for n, st in zip(size, stride))
    if last >= storage.size:
        raise DapgImportError(f"a pickled tensor reaches element {last} of a storage of {storage.size}")
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=size, strides=tuple(st * storage.itemsize for st in stride))
    return np.array(view)


def _rebuild_parameter(data: Any, requires_grad: Any = False, backward_hooks: Any = None, *state: Any) -> np.ndarray:
    """``torch._utils._rebuild_parameter(_with_state)``: the parameter's data."""
    return _array(data, "a parameter's data")


# --- torch's legacy storage blobs -----------------------------------------------------------
_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL = 1001
_STORAGE_DTYPES = {
    "FloatStorage": "<f4", "DoubleStorage": "<f8", "HalfStorage": "<f2", "LongStorage": "<i8",
    "IntStorage": "<i4", "ShortStorage": "<i2", "CharStorage": "i1", "ByteStorage": "u1", "BoolStorage": "?",
}


@dataclass(frozen=True)
class _StorageType:
    name: str


class _RestrictedUnpickler(pickle._Unpickler):
    """Python's own unpickler (``pickle._Unpickler``, so its opcode table can be narrowed) whose
    ``BUILD`` only fills this module's stand-ins, through their own ``__setstate__``: a pickle
    cannot set attributes on anything else (a class, a function, a shared object)."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def _load_build(self) -> None:
        if len(self.stack) < 2 or not isinstance(self.stack[-2], (_Record, _NdarrayStub, _Dtype)):
            raise DapgImportError("the pickle sets the state of something that is not part of an mjrl DAPG policy; refused")
        pickle._Unpickler.load_build(self)

    dispatch[pickle.BUILD[0]] = _load_build


class _StorageUnpickler(_RestrictedUnpickler):
    """The pickles inside a legacy storage blob: plain data, ``torch <Type>Storage`` and one persistent id."""

    def find_class(self, module: str, name: str) -> Any:
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        raise DapgImportError(f"a tensor blob names the global {module}.{name}, which the converter refuses to load")

    def persistent_load(self, pid: Any) -> Any:
        if (isinstance(pid, tuple) and len(pid) in (5, 6) and pid[0] == "storage" and isinstance(pid[1], _StorageType)
                and isinstance(pid[2], str) and isinstance(pid[4], int) and pid[4] >= 0 and (len(pid) == 5 or pid[5] is None)):
            return pid
        raise DapgImportError("a tensor blob holds a storage reference the converter does not understand")


def _load_legacy_storage(blob: Any) -> np.ndarray:
    """``torch.storage._load_from_bytes``: parse one legacy ``torch.save`` of a storage into a 1-D array."""
    if not isinstance(blob, (bytes, bytearray)):
        raise DapgImportError("a tensor blob is not bytes")
    f = io.BytesIO(bytes(blob))

    def part() -> Any:
        return _StorageUnpickler(f).load()

    if part() != _LEGACY_MAGIC:
        raise DapgImportError("a tensor blob does not start with torch's legacy magic number")
    if part() != _LEGACY_PROTOCOL:
        raise DapgImportError("a tensor blob has an unknown torch protocol version (expected 1001)")
    info = part()
    if not isinstance(info, dict) or not info.get("little_endian", False):
        raise DapgImportError("a tensor blob was written on a big-endian machine; not supported")
    ref = part()
    keys = part()
    if not (isinstance(ref, tuple) and isinstance(keys, list) and keys == [ref[2]]):
        raise DapgImportError("a tensor blob is not one storage (expected one storage key)")
    dt = np.dtype(_STORAGE_DTYPES[ref[1].name])
    head = f.read(8)
    if len(head) != 8:
        raise DapgImportError("a tensor blob is truncated (no storage size)")
    (n,) = struct.unpack("<q", head)
    if n != ref[4] or n < 0:
        raise DapgImportError(f"a tensor blob's storage size {n} does not match its header ({ref[4]})")
    raw = f.read(n * dt.itemsize)
    if len(raw) != n * dt.itemsize:
        raise DapgImportError(f"a tensor blob is truncated ({len(raw)} of {n * dt.itemsize} bytes)")
    return np.frombuffer(raw, dt).astype(dt.newbyteorder("="))


# --- the outer pickle -----------------------------------------------------------------------
_RECORDS = (
    "mjrl.policies.gaussian_mlp.MLP", "mjrl.utils.fc_network.FCNetwork",
    "torch.nn.modules.container.ModuleList", "torch.nn.modules.linear.Linear",
    "torch.nn.modules.activation.Tanh", "torch.nn.modules.activation.ReLU",
)
_FUNCTIONS: dict[str, Any] = {
    "collections.OrderedDict": collections.OrderedDict,
    "builtins.set": set,  # nn.Module's _non_persistent_buffers_set (protocol < 4 has no set opcode)
    "__builtin__.set": set,
    "torch._utils._rebuild_tensor_v2": _rebuild_tensor_v2,
    "torch._utils._rebuild_parameter": _rebuild_parameter,
    "torch._utils._rebuild_parameter_with_state": _rebuild_parameter,
    "torch.storage._load_from_bytes": _load_legacy_storage,
    "torch.nn.backends.thnn._get_thnn_function_backend": _thnn_backend,
    "torch._C._VariableFunctions": _Namespace(),
    "torch._C._VariableFunctionsClass": _Namespace(),
    "torch.tanh": _Function("tanh"),
    "torch.relu": _Function("relu"),
    "builtins.getattr": _getattr,
    "__builtin__.getattr": _getattr,
    "_codecs.encode": _codecs_encode,
    "numpy.ndarray": _NDARRAY,
    "numpy.dtype": _Dtype,
    "numpy.core.multiarray._reconstruct": _reconstruct,
    "numpy._core.multiarray._reconstruct": _reconstruct,
    "numpy.core.multiarray.scalar": _scalar,
    "numpy._core.multiarray.scalar": _scalar,
}
ALLOWED_GLOBALS = tuple(sorted((*_RECORDS, *_FUNCTIONS)))
"""Every global a DAPG pickle may name; each maps to a stand-in of this module."""


class _SafeUnpickler(_RestrictedUnpickler):
    """Resolves only :data:`ALLOWED_GLOBALS`, each to an inert stand-in; no persistent ids."""

    def find_class(self, module: str, name: str) -> Any:
        origin = f"{module}.{name}"
        if origin in _FUNCTIONS:
            f = _FUNCTIONS[origin]
            return _Namespace() if isinstance(f, _Namespace) else f
        if origin in _RECORDS:
            return _record_type(origin)
        raise DapgImportError(
            f"the pickle names the global {origin}, which is not part of an mjrl DAPG policy; refused (nothing was run)"
        )

    def persistent_load(self, pid: Any) -> Any:
        raise DapgImportError("the pickle uses persistent ids, which an mjrl DAPG policy does not; refused")


@dataclass
class DapgWeights:
    """The arrays of one DAPG Gaussian MLP (float32), as :func:`fgo_studio.sim.experts.dapg.save_npz` stores them."""

    weights: list[np.ndarray]
    """Per layer ``(out, in)``, torch's ``Linear.weight`` layout."""
    biases: list[np.ndarray]
    """Per layer ``(out,)``."""
    in_shift: np.ndarray
    """``(obs_dim,)``, subtracted from the observation."""
    in_scale: np.ndarray
    """``(obs_dim,)``, divides the shifted observation (plus 1e-8)."""
    out_shift: np.ndarray
    """``(act_dim,)``, added to the scaled output."""
    out_scale: np.ndarray
    """``(act_dim,)``, multiplies the last layer's output."""
    log_std: np.ndarray
    """``(act_dim,)``, the exploration noise's log standard deviation (unused by the mean action)."""
    nonlinearity: str = "tanh"

    @property
    def obs_dim(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.obs_dim, *(int(w.shape[0]) for w in self.weights))

    def validate(self) -> DapgWeights:
        """Check the shapes chain and every value is finite; returns self (raises ``DapgImportError``)."""
        if not self.weights or len(self.weights) != len(self.biases):
            raise DapgImportError(f"expected as many biases as weight matrices (≥ 1), got {len(self.weights)} and {len(self.biases)}")
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise DapgImportError(f"layer {i}: weight {w.shape} and bias {b.shape} do not form a Linear layer")
            if i and w.shape[1] != self.weights[i - 1].shape[0]:
                raise DapgImportError(f"layer {i} takes {w.shape[1]} inputs but layer {i - 1} gives {self.weights[i - 1].shape[0]}")
        for name, dim in (("in_shift", self.obs_dim), ("in_scale", self.obs_dim), ("out_shift", self.act_dim),
                          ("out_scale", self.act_dim), ("log_std", self.act_dim)):
            if getattr(self, name).shape != (dim,):
                raise DapgImportError(f"{name} has shape {getattr(self, name).shape}, expected ({dim},)")
        if self.nonlinearity not in NONLINEARITIES:
            raise DapgImportError(f"nonlinearity must be one of {NONLINEARITIES}, got {self.nonlinearity!r}")
        for name, a in self.arrays().items():
            if not np.all(np.isfinite(a)):
                raise DapgImportError(f"{name} holds NaN or inf")
        return self

    def arrays(self) -> dict[str, np.ndarray]:
        out = {f"weight_{i}": w for i, w in enumerate(self.weights)}
        out.update({f"bias_{i}": b for i, b in enumerate(self.biases)})
        out.update(in_shift=self.in_shift, in_scale=self.in_scale, out_shift=self.out_shift,
                   out_scale=self.out_scale, log_std=self.log_std)
        return out


def _vector(x: Any, dim: int, default: float, what: str) -> np.ndarray:
    if x is None:
        return np.full(dim, default, np.float32)
    a = _array(x, what).astype(np.float32).reshape(-1)
    if a.shape != (dim,):
        raise DapgImportError(f"{what} has {a.size} entries, expected {dim}")
    return a


def _extract(root: Any) -> DapgWeights:
    """The arrays of a loaded ``MLP`` stand-in."""
    if not isinstance(root, _record_type("mjrl.policies.gaussian_mlp.MLP")):
        raise DapgImportError(f"the pickle holds a {getattr(root, 'origin', type(root).__name__)}, not an mjrl.policies.gaussian_mlp.MLP")
    mlp = root.attrs()
    net = mlp.get("model")
    if not isinstance(net, _record_type("mjrl.utils.fc_network.FCNetwork")):
        raise DapgImportError("the MLP's 'model' is not an mjrl.utils.fc_network.FCNetwork")
    fc = net.attrs()
    layers_holder = fc.get("_modules", {}).get("fc_layers")
    if not isinstance(layers_holder, _Record):
        raise DapgImportError("the FCNetwork has no fc_layers ModuleList")
    linears = list(layers_holder.attrs().get("_modules", {}).values())
    weights, biases = [], []
    for i, lin in enumerate(linears):
        if not isinstance(lin, _record_type("torch.nn.modules.linear.Linear")):
            raise DapgImportError(f"fc_layers[{i}] is not a torch.nn.Linear")
        params = lin.attrs().get("_parameters", {})
        weights.append(_array(params.get("weight"), f"fc_layers[{i}].weight").astype(np.float32))
        b = params.get("bias")
        biases.append(np.zeros(weights[-1].shape[0], np.float32) if b is None else _array(b, f"fc_layers[{i}].bias").astype(np.float32))
    if not weights:
        raise DapgImportError("the FCNetwork has no Linear layers")
    nl = fc.get("nonlinearity", _Function("tanh"))
    if isinstance(nl, _Record):  # a module such as torch.nn.Tanh
        nl = _Function(nl.origin.rsplit(".", 1)[-1].lower())
    if not isinstance(nl, _Function):
        raise DapgImportError(f"the FCNetwork's nonlinearity is {type(nl).__name__}, expected torch.tanh or torch.relu")
    obs_dim, act_dim = int(weights[0].shape[1]), int(weights[-1].shape[0])
    tr = fc.get("transformations") if isinstance(fc.get("transformations"), dict) else {}

    def transform(name: str, dim: int, default: float) -> np.ndarray:
        # forward() reads the tensor attributes; the 'transformations' dict holds the numpy originals
        return _vector(fc[name] if fc.get(name) is not None else tr.get(name), dim, default, name)

    log_std = mlp.get("log_std")
    return DapgWeights(
        weights=weights, biases=biases,
        in_shift=transform("in_shift", obs_dim, 0.0), in_scale=transform("in_scale", obs_dim, 1.0),
        out_shift=transform("out_shift", act_dim, 0.0), out_scale=transform("out_scale", act_dim, 1.0),
        log_std=_vector(log_std, act_dim, 0.0, "log_std"), nonlinearity=nl.name,
    ).validate()


def convert_dapg_bytes(data: bytes) -> DapgWeights:
    """Read the bytes of an mjrl ``MLP`` pickle without running any of its code (raises ``DapgImportError``)."""
    try:
        return _extract(_SafeUnpickler(io.BytesIO(data)).load())
    except DapgImportError:
        raise
    except (EOFError, pickle.UnpicklingError) as e:
        raise DapgImportError(f"the file is truncated or not a pickle ({type(e).__name__}: {str(e) or 'no data'})") from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, struct.error, MemoryError, RecursionError) as e:
        raise DapgImportError(f"the pickle is malformed ({type(e).__name__}: {e})") from None


def read_dapg_pickle(path: str | os.PathLike) -> DapgWeights:
    """Convert the DAPG policy pickle at ``path`` (an mjrl ``MLP``); never executes pickled code."""
    p = Path(path)
    if not p.is_file():
        raise DapgImportError(f"{str(p)!r} is not a file; expected a DAPG policy pickle such as hammer-v0.pickle")
    size = p.stat().st_size
    if size > MAX_FILE_BYTES:
        raise DapgImportError(f"{str(p)!r} is {size} bytes; a DAPG policy pickle is well under {MAX_FILE_BYTES} bytes")
    try:
        return convert_dapg_bytes(p.read_bytes())
    except DapgImportError as e:
        raise DapgImportError(f"{str(p)!r}: {e}") from None

