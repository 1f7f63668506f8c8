"""Self-describing policy checkpoints: config, weights, EMA weights, normaliser and versions.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values, so it is
read back with ``torch.load(weights_only=True)`` (no code runs on load). ``load_checkpoint``
rebuilds the policy from the file alone. Writing goes to a temporary file in the same folder,
is flushed and fsynced, then renamed over the target, so a crash or SIGKILL at any moment leaves
either the old file or the new one, never half of one.

Layout (``FORMAT``, version ``FORMAT_VERSION``)::

    {"format": "fgo_studio.checkpoint", "format_version": 1,
     "config": <PolicyConfig.to_dict() as JSON text>, "policy": "dp3" | "fgo",
     "state_dict": {...}, "ema_state_dict": {...} | None,
     "normalizer": {key: {"min": [...], "max": [...]}},
     "versions": {"fgo_studio", "torch", "diffusers", "python"}, "extra": {...}}
"""

from __future__ import annotations

import io
import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from fgo_studio.atomic import atomic_write_bytes  # also re-exported: older callers import it from here
from fgo_studio.config import PolicyConfig
from fgo_studio.errors import CheckpointError, ConfigError

FORMAT = "fgo_studio.checkpoint"
FORMAT_VERSION = 1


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
) -> Path:
    """Atomically write ``policy`` (and optionally its EMA copy) to ``path``.

    Args:
        path: target file, e.g. ``runs/x/checkpoints/latest.pt``.
        policy: a :class:`~fgo_studio.policies.DiffusionPolicy`.
        ema_model: the EMA copy (``PolicyEMA.model``), or None.
        extra: trainer state (step, optimiser, LR schedule, RNG); tensors and plain values only.
    """
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(policy.cfg.to_dict()),
        "policy": policy.cfg.policy,
        "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
        "ema_state_dict": None if ema_model is None else {k: v.detach().cpu() for k, v in ema_model.state_dict().items()},
        "normalizer": policy.normalizer.stats(),
        "versions": _versions(),
        "extra": extra or {},
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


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
    """Read and validate the file's structure; raise :class:`CheckpointError` if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path} (expected a .pt file written by fgo-studio train)")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types on truncated or foreign files
        raise CheckpointError(
            f"cannot read checkpoint {path}: it is corrupt, truncated or not a torch file ({type(e).__name__}: {str(e)[:200]})"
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
    return raw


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
        raise CheckpointError(f"{path}: weights do not match the stored config ({str(e)[:300]})") from e
    policy.to(map_location).eval()
    return Checkpoint(policy=policy, config=cfg, extra=raw.get("extra", {}), raw=raw, path=Path(path),
                      uses_ema=bool(use_ema and raw.get("ema_state_dict")))
