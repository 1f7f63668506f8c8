"""The example method's own settings (torch-free, like every method's settings module)."""

from __future__ import annotations

from dataclasses import dataclass

from fgo_studio.errors import ConfigError


@dataclass(frozen=True)
class MLPHeadSettings:
    """Sizes of the example method's MLP head."""

    width: int = 64
    """Hidden width of both layers."""

    def __post_init__(self) -> None:
        if self.width < 1:
            raise ConfigError(f"width must be >= 1, got {self.width=}")

    @classmethod
    def for_preset(cls, preset: str) -> "MLPHeadSettings":
        """cpu-small: width 64; paper: width 512."""
        return cls(width=512 if preset == "paper" else 64)
