"""Self-describing policy checkpoints: config, weights, EMA weights, normaliser and versions.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values, so it is
read back with ``torch.load(weights_only=True)`` (no code runs on load). ``load_checkpoint``
rebuilds the policy from the file alone. Writing goes to a temporary file in the same folder,
is flushed and fsynced, then renamed over the target, so a crash or SIGKILL at any moment leaves
either the old file or the new one, never half of one.

Layout (``FORMAT``, version ``FORMAT_VERSION``)::

    {"format": "fgo_studio.checkpoint", "format_version": 1,
     "config": <PolicyConfig.to_dict() as JSON text>, "policy": <registered method name>,
     "state_dict": {...}, "ema_state_dict": {...} | None,
     "normalizer": {key: {"min": [...], "max": [...]}},
     "versions": {"fgo_studio", "torch", "diffusers", "python"}, "extra": {...},
     "integrity": {"scheme": "fgo_studio.content_sha256/1", "sha256": <64 hex digits>}}

Integrity. ``save_checkpoint`` stores a SHA-256 of the whole payload (every entry but
``integrity`` itself: config, weights, EMA weights, normaliser, versions and ``extra`` with the
optimiser and RNG states) and ``read_checkpoint`` recomputes it after ``torch.load``; a mismatch
(a flipped bit on disk or in a copy) raises :class:`CheckpointError` naming the file. The digest
is over a canonical walk of the loaded values, not over the file's bytes, so it does not depend
on how torch lays out its zip and it is computed from the tensors already in memory (no second
read of the file); see :func:`content_sha256`. It costs one SHA-256 pass over the tensors' bytes
on save and on load (for a 91 MB paper-size checkpoint about 0.05 s on a CPU with SHA extensions,
0.5 s on one without). Files written before this field existed
(no ``integrity`` entry) load as before, unchecked; the field is optional, so ``format_version``
stays 1 and older fgo_studio versions read the new files.

Weights-only files (``*.weights.pt``; ``save_checkpoint(..., weights_out=)``, :func:`export_weights`). For
evaluation and sharing, a training also writes ``checkpoints/latest.weights.pt`` and
``checkpoints/best.weights.pt`` beside the resumable ``latest.pt``/``best.pt``: the same layout and
digest, with ``state_dict`` = the EMA weights, ``ema_state_dict`` = ``None`` and ``extra`` cut to the
step, the best validation loss and the training config plus ``weights_only: True`` (no optimiser, LR
schedule or RNG state). :func:`load_checkpoint` loads them like any checkpoint (same policy, same
predictions as the full file with ``use_ema=True``); they cannot be resumed. At cpu-small a
weights-only file is about a quarter of the full one (the full one holds live weights, EMA weights
and AdamW's two moments).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import platform
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from fgo_studio.atomic import atomic_write_bytes  # also re-exported: older callers import it from here
from fgo_studio.config import PolicyConfig
from fgo_studio.errors import CheckpointError, ConfigError

FORMAT = "fgo_studio.checkpoint"
FORMAT_VERSION = 1
INTEGRITY_SCHEME = "fgo_studio.content_sha256/1"
"""The digest in ``raw["integrity"]``: :func:`content_sha256` of the payload without that entry."""


def _feed(h: Any, obj: Any) -> None:
    """Feed ``obj`` into the hash ``h`` in a canonical, type-tagged, length-prefixed encoding."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach()
        if t.device.type != "cpu":
            t = t.cpu()
        t = t.resolve_conj().resolve_neg().contiguous()
        head = f"{t.dtype}|{tuple(t.shape)}".encode()
        h.update(b"T" + struct.pack("<Q", len(head)) + head)
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy())  # the elements' bytes, no copy
    elif isinstance(obj, dict):  # dict, OrderedDict (state dicts); keys in a fixed order
        items = sorted(obj.items(), key=lambda kv: (type(kv[0]).__name__, repr(kv[0])))
        h.update(b"D" + struct.pack("<Q", len(items)))
        for k, v in items:
            _feed(h, k)
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):  # torch.Size is a tuple
        h.update((b"L" if isinstance(obj, list) else b"U") + struct.pack("<Q", len(obj)))
        for v in obj:
            _feed(h, v)
    elif obj is None:
        h.update(b"N")
    elif isinstance(obj, bool):
        h.update(b"b1" if obj else b"b0")
    elif isinstance(obj, (str, bytes, bytearray, int, float)):
        if isinstance(obj, str):
            tag, data = b"S", obj.encode("utf-8", "surrogatepass")
        elif isinstance(obj, (bytes, bytearray)):
            tag, data = b"B", bytes(obj)
        elif isinstance(obj, int):
            tag, data = b"I", str(obj).encode()
        else:  # float.hex is exact; nan and inf have their own spelling
            tag, data = b"F", (obj.hex() if math.isfinite(obj) else repr(obj)).encode()
        h.update(tag + struct.pack("<Q", len(data)) + data)
    else:  # what else weights_only admits: torch.dtype, torch.device, ... (stable reprs)
        data = f"{type(obj).__module__}.{type(obj).__qualname__}:{obj!r}".encode()
        h.update(b"O" + struct.pack("<Q", len(data)) + data)


def content_sha256(payload: dict[str, Any]) -> str:
    """SHA-256 (hex) of a checkpoint payload, every entry but ``integrity``.

    The encoding walks the values: dicts in sorted key order (by key type and ``repr``), lists and
    tuples in order, each value tagged with its type and prefixed with its length; a tensor adds
    its dtype and shape and then its elements' raw bytes (C order, on the CPU). So equal content
    gives equal digests wherever the tensors live (``map_location``) and however the zip is laid
    out, and one changed byte in any stored array, or any changed number or string, changes it.
    """
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != "integrity"})
    return h.hexdigest()


def _one_line(e: BaseException, limit: int = 200) -> str:
    """``Type: first line of the message`` (torch's C++ errors span lines and carry stack traces)."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    msg = lines[0] if lines else ""
    return f"{type(e).__name__}: {msg[:limit]}" if msg else type(e).__name__


def _versions() -> dict[str, str]:
    import diffusers

    import fgo_studio

    return {"fgo_studio": fgo_studio.__version__, "torch": str(torch.__version__),
            "diffusers": str(diffusers.__version__), "python": platform.python_version()}


def save_checkpoint(
    path: str | os.PathLike[str],
    policy: Any,
    ema_model: Any | None = None,
    extra: dict[str, Any] | None = None,
    weights_out: str | os.PathLike[str] | None = None,
) -> Path:
    """Atomically write ``policy`` (and optionally its EMA copy) to ``path``.

    Args:
        path: target file, e.g. ``runs/x/checkpoints/latest.pt``.
        policy: a :class:`~fgo_studio.policies.DiffusionPolicy`.
        ema_model: the EMA copy (``PolicyEMA.model``), or None.
        extra: trainer state (step, optimiser, LR schedule, RNG); tensors and plain values only.
        weights_out: also write the weights-only file of the same content there
            (:func:`weights_only_payload`, naming ``path`` and its digest as its source), after ``path``.
    """
    payload = _write(path, {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(policy.cfg.to_dict()),
        "policy": policy.cfg.policy,
        "state_dict": _cpu(policy.state_dict()),
        "ema_state_dict": None if ema_model is None else _cpu(ema_model.state_dict()),
        "normalizer": policy.normalizer.stats(),
        "versions": _versions(),
        "extra": extra or {},
    })
    if weights_out is not None:
        _write(weights_out, weights_only_payload(payload, source=Path(path).name))
    return Path(path)


def _cpu(sd: dict[str, Any]) -> dict[str, Any]:
    return {k: v.detach().cpu() for k, v in sd.items()}


def _write(path: str | os.PathLike[str], payload: dict[str, Any]) -> dict[str, Any]:
    """Add the content digest to ``payload``, write it atomically to ``path``; returns ``payload``."""
    payload["integrity"] = {"scheme": INTEGRITY_SCHEME, "sha256": content_sha256(payload)}
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())
    return payload


# --- weights-only checkpoints ----------------------------------------------------------------------
WEIGHTS_SUFFIX = ".weights.pt"
"""How a weights-only checkpoint's name ends: ``checkpoints/best.pt`` → ``checkpoints/best.weights.pt``."""
EXTRA_KEPT = ("step", "best_val", "train_config", "world_size")
"""The trainer-state entries a weights-only file keeps (plain values, a few hundred bytes): where the
weights came from. Optimiser, LR schedule, RNG and EMA-decay state are dropped."""


def weights_path(path: str | os.PathLike[str]) -> Path:
    """The weights-only name beside a checkpoint: ``.../best.pt`` → ``.../best.weights.pt`` (idempotent)."""
    p = Path(path)
    if p.name.endswith(WEIGHTS_SUFFIX):
        return p
    return p.with_name((p.name[:-3] if p.name.endswith(".pt") else p.name) + WEIGHTS_SUFFIX)


def is_weights_only(raw: dict[str, Any]) -> bool:
    """Whether a read checkpoint (:func:`read_checkpoint`'s dict) is a weights-only file."""
    extra = raw.get("extra") or {}
    return isinstance(extra, dict) and bool(extra.get("weights_only"))


def weights_only_payload(raw: dict[str, Any], source: str | None = None) -> dict[str, Any]:
    """A weights-only payload from a full one (:func:`read_checkpoint`'s dict, or one being written).

    ``state_dict`` becomes the EMA weights when the file has them (what evaluation loads), else the
    live ones; ``ema_state_dict`` is ``None``; ``extra`` keeps only :data:`EXTRA_KEPT` plus
    ``weights_only: True``, ``weights: "ema"|"live"`` and ``source`` (the full file's name and
    digest). Config, normaliser and versions are copied, so :func:`load_checkpoint` rebuilds the
    same policy and its predictions equal the full file's with ``use_ema=True``.
    """
    ema = raw.get("ema_state_dict")
    old_extra = raw.get("extra") or {}
    extra = {k: old_extra[k] for k in EXTRA_KEPT if k in old_extra}
    extra.update(weights_only=True, weights="ema" if ema else old_extra.get("weights", "live"))  # a re-export keeps "ema"
    if source is not None:
        extra["source"] = str(source)
    if isinstance(raw.get("integrity"), dict) and isinstance(raw["integrity"].get("sha256"), str):
        extra["source_sha256"] = raw["integrity"]["sha256"]
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "config": raw["config"], "policy": raw.get("policy"),
        "state_dict": ema if ema else raw["state_dict"], "ema_state_dict": None,
        "normalizer": raw.get("normalizer", {}), "versions": raw.get("versions", _versions()), "extra": extra,
    }


def export_weights(src: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Write the weights-only copy of checkpoint ``src`` (checked on read) to ``out``
    (default :func:`weights_path` of ``src``); returns ``out``."""
    raw = read_checkpoint(src)
    out = weights_path(src) if out is None else Path(out)
    if Path(out).resolve() == Path(src).resolve():
        raise ConfigError(f"--out {out} is the checkpoint being exported; choose another file")
    _write(out, weights_only_payload(raw, source=Path(src).name))
    return Path(out)


@dataclass
class Checkpoint:
    """A loaded checkpoint."""

    policy: Any
    """The rebuilt policy in eval mode (EMA weights when present and asked for)."""
    config: PolicyConfig
    extra: dict[str, Any]
    raw: dict[str, Any]
    """The whole file's content (state dicts included), for trainers that resume."""
    path: Path
    uses_ema: bool


def read_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and validate the file; raise :class:`CheckpointError` (one line naming the file) if it is not one.

    Checks the format and version, the required entries, and the content digest when the file
    has one (``integrity``; files written before it existed are read unchecked).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path} (expected a .pt file written by fgo-studio train)")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types on truncated or foreign files
        raise CheckpointError(
            f"cannot read checkpoint {path}: it is corrupt, truncated or not a torch file ({_one_line(e)})"
        ) from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise CheckpointError(f"{path} is not an FGO Studio checkpoint: expected format {FORMAT!r}, found {found!r}")
    if raw.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {raw.get('format_version')!r}; this fgo_studio reads version {FORMAT_VERSION}"
        )
    for key in ("config", "state_dict"):
        if key not in raw:
            raise CheckpointError(f"{path} is missing the {key!r} entry")
    _verify_integrity(path, raw)
    return raw


def _verify_integrity(path: Path, raw: dict[str, Any]) -> None:
    """Recompute :func:`content_sha256` and compare it with the stored one (if the file has one)."""
    if "integrity" not in raw:  # written before checkpoints carried a digest
        return
    meta = raw["integrity"]
    if not isinstance(meta, dict) or not isinstance(meta.get("sha256"), str):
        raise CheckpointError(f"checkpoint {path} is corrupt: its 'integrity' entry is malformed ({str(meta)[:80]!r})")
    if meta.get("scheme") != INTEGRITY_SCHEME:
        raise CheckpointError(
            f"checkpoint {path} carries a content digest of scheme {meta.get('scheme')!r}; this fgo_studio "
            f"checks {INTEGRITY_SCHEME!r} (upgrade fgo_studio to read it)"
        )
    try:
        found = content_sha256(raw)
    except Exception as e:  # noqa: BLE001 - a damaged value torch still unpickled
        raise CheckpointError(f"checkpoint {path} is corrupt: its content cannot be hashed ({_one_line(e)})") from e
    if found != meta["sha256"]:
        raise CheckpointError(
            f"checkpoint {path} is corrupt: its content does not match the SHA-256 stored when it was written "
            f"(stored {meta['sha256'][:12]}, found {found[:12]}); the file was damaged on disk or in a copy, "
            "use another checkpoint (an earlier step_*.pt) or write it again"
        )


def load_checkpoint(
    path: str | os.PathLike[str], map_location: str | torch.device = "cpu", use_ema: bool = True
) -> Checkpoint:
    """Rebuild the policy stored at ``path`` with no other file.

    Args:
        path: the checkpoint file.
        map_location: device to load onto.
        use_ema: load the EMA weights when the file has them (what evaluation should use).
    """
    from fgo_studio.policies import make_policy

    raw = read_checkpoint(path, map_location)
    try:
        cfg = PolicyConfig.from_dict(json.loads(raw["config"]))
    except (json.JSONDecodeError, ConfigError, TypeError) as e:
        raise CheckpointError(f"{path} holds an invalid policy config: {e}") from e
    policy = make_policy(cfg)
    sd = raw["ema_state_dict"] if (use_ema and raw.get("ema_state_dict")) else raw["state_dict"]
    try:
        policy.load_state_dict(sd)
    except RuntimeError as e:
        detail = " ".join(str(e).split())  # torch's message spans several lines; one line here
        raise CheckpointError(f"{path}: weights do not match the stored config ({detail[:300]})") from e
    policy.to(map_location).eval()
    ema = bool(use_ema and raw.get("ema_state_dict")) or (raw.get("extra") or {}).get("weights") == "ema"
    return Checkpoint(policy=policy, config=cfg, extra=raw.get("extra", {}), raw=raw, path=Path(path), uses_ema=ema)
