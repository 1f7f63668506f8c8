"""The method registry: every policy FGO Studio can train, evaluate, inspect and benchmark.

One entry per method, torch-free (names, labels, colours and capabilities load in milliseconds
for ``--help`` and the studio's forms); the policy class is imported only when a policy is built
(:func:`method_class`), in the spirit of lerobot's ``register_subclass`` + ``get_policy_class``.

Everything that lists or checks methods reads this module: the config's validation, the
``train --policy`` choices, the Train form's dropdown, the Evaluate list, the experiment's table,
Inspect's pickers, the Rerun colours and the benches. Checks are made on capabilities
(``uses_cutoff``, ``has_branches``), never on a method's name.

Adding a method (docs/extending.md): write its policy module (a :class:`DiffusionPolicy`
subclass taking a :class:`fgo_studio.config.PolicyConfig`) and add one :func:`register_method`
line below, or call :func:`register_method` from your own package before the studio or a
command starts.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from fgo_studio.errors import ConfigError


@dataclass(frozen=True)
class MethodInfo:
    """One registered method (policy) and what the rest of the studio may assume about it."""

    name: str
    """Registry key, stored in every checkpoint (``PolicyConfig.policy``), e.g. ``"fgo"``."""
    target: str
    """``"package.module:ClassName"`` of the policy class, imported on first use."""
    label: str
    """Human-readable name for tables, plots and forms, e.g. ``"FGO"``."""
    color: tuple[int, int, int]
    """RGB (0–255) of the method in every plot, scene and Rerun log."""
    uses_cutoff: bool = False
    """The network is conditioned on a DCT cut-off frequency (the cut-off ablations of the
    experiment and the spectrum study apply to it)."""
    has_branches: bool = False
    """Each denoising step blends two network evaluations (FGO's base and fine branches), so a
    trace carries both branch outputs and the blend."""
    trace_kinds: tuple[str, ...] = ("x_t", "x0_hat")
    """Chunks a denoising trace of this method holds per step (``fgo_studio.trace``)."""
    settings: str = ""
    """``"package.module:Class"`` of the method's own torch-free frozen dataclass of settings
    (``PolicyConfig.settings``; :mod:`fgo_studio.methods`), or "" when it has none."""
    branch_labels: tuple[str, str] = ("base", "fine")
    """What a ``has_branches`` method calls the two network evaluations a trace step stores as
    ``output_base`` / ``output_fine``; the step's output is ``(1 − ω)·first + ω·second``
    (FGO: base/fine; CFG: uncond/cond with ω = w; ACG: incoherent/coherent with ω = 1 + w)."""
    description: str = ""
    """One line for the docs and the forms' hints."""
    paper: str = ""
    """Where the method comes from (citation or URL)."""
    extra: tuple[tuple[str, object], ...] = field(default=())
    """Free-form capabilities a third-party method may add (read with ``dict(info.extra)``)."""

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"a method name must be letters, digits, '_' or '-', got {self.name!r}")
        if ":" not in self.target:
            raise ConfigError(f"method {self.name!r}: target must be 'package.module:ClassName', got {self.target!r}")
        if len(self.color) != 3 or any(not 0 <= int(c) <= 255 for c in self.color):
            raise ConfigError(f"method {self.name!r}: color must be three integers in [0, 255], got {self.color!r}")


METHODS: dict[str, MethodInfo] = {}
"""Registered methods by name, in registration order (the order forms and tables show)."""


def register_method(info: MethodInfo, *, replace: bool = False) -> MethodInfo:
    """Add ``info`` to the registry; registering a taken name again raises unless ``replace``."""
    if info.name in METHODS and not replace and METHODS[info.name] != info:
        raise ConfigError(f"method {info.name!r} is already registered (as {METHODS[info.name].target})")
    METHODS[info.name] = info
    return info


def unregister_method(name: str) -> None:
    """Remove ``name`` (tests that plug in an example method clean up with this)."""
    METHODS.pop(name, None)


def method_names() -> tuple[str, ...]:
    """Every registered method's name, in registration order."""
    return tuple(METHODS)


def get_method(name: str) -> MethodInfo:
    """The entry of ``name``; raises ``ConfigError`` listing the registered names."""
    try:
        return METHODS[name]
    except KeyError:
        raise ConfigError(f"unknown method {name!r}; registered: {', '.join(METHODS)}") from None


def method_class(name: str) -> type:
    """Import and return the policy class of ``name`` (the only place that imports it)."""
    info = get_method(name)
    module, _, attr = info.target.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"method {name!r}: cannot import {info.target} ({e})") from e


def method_label(name: str) -> str:
    """The label of ``name``; an unregistered name (an old results file) is shown upper-cased."""
    return METHODS[name].label if name in METHODS else name.upper()


def method_color(name: str) -> tuple[int, int, int]:
    """The RGB colour of ``name``; grey for a name the registry does not know."""
    return METHODS[name].color if name in METHODS else (128, 128, 128)


def methods_with(**capabilities: object) -> tuple[str, ...]:
    """Names whose entries match every ``capability=value`` given, e.g. ``methods_with(uses_cutoff=True)``."""
    return tuple(n for n, m in METHODS.items() if all(getattr(m, k) == v for k, v in capabilities.items()))


DEFAULT_BASELINE = "dp3"
"""The method others are compared against by default (ratios in the benches, the first column)."""
DEFAULT_METHOD = "fgo"
"""The method FGO Studio is about: the default of ``train --policy`` and the Train form."""

# --- the built-in methods: one line each ---------------------------------------------------------
register_method(MethodInfo(
    "dp3", "fgo_studio.policies.dp3:DP3Policy", "DP3", (52, 101, 164),
    description="3D Diffusion Policy: point-cloud encoder and 1-D conditional U-Net, full band.",
    paper="Ze et al., 3D Diffusion Policy, RSS 2024"))
register_method(MethodInfo(
    "fgo", "fgo_studio.policies.fgo:FGOPolicy", "FGO", (204, 0, 102), uses_cutoff=True, has_branches=True,
    settings="fgo_studio.methods.fgo:FrequencyGuidance",
    trace_kinds=("x_t", "x_base", "x_fine", "x0_hat"),
    description="Frequency Guidance Operator on DP3: trained on low-passed chunks, sampled through sub-frequency manifolds.",
    paper="Frequency-Guided Action Diffusion via Sub-Frequency Manifold Traversal"))
register_method(MethodInfo(
    "cfg_dp3", "fgo_studio.policies.cfg_dp3:CFGDP3Policy", "CFG + DP3", (0, 150, 136), has_branches=True,
    settings="fgo_studio.methods.cfg_dp3:CFGSettings", branch_labels=("uncond", "cond"),
    description="Classifier-free guidance on DP3: a learned null condition, x̂0 = u + w·(c − u) from one doubled batch.",
    paper="Ho & Salimans 2022; Pearce et al. 2023 (the authors' baseline, HenryWJL/fgo fgo/policy/cfg_dp3.py)"))
register_method(MethodInfo(
    "freqpolicy", "fgo_studio.policies.freqpolicy:FreqPolicy", "FreqPolicy", (230, 140, 20),
    settings="fgo_studio.methods.freqpolicy:FreqPolicySettings",
    extra=(("trace_steps", "ladder"),),  # one trace step per ladder iteration (viewers.inspect.ladder)
    description="FreqPolicy on the DP3 encoder: a masked transformer and a per-token diffusion head fill the chunk over DCT cut-offs 0, 5, 10, 16.",
    paper="Zhong, Liu et al. 2025, FreqPolicy (the authors' baseline, HenryWJL/fgo fgo/policy/freq_policy.py)"))
register_method(MethodInfo(
    "dit", "fgo_studio.policies.dit:DiTPolicy", "DiT-Policy", (117, 80, 123), settings="fgo_studio.methods.dit:DiTSettings",
    description="DiT-Policy on the DP3 encoder: a diffusion transformer with adaLN-Zero blocks over the action tokens.",
    paper="Dasari et al. 2025 (DiT-Policy), in the variant of Zhu, Yu et al. 2025 (unified-world-model) the authors ran, HenryWJL/fgo fgo/policy/dit_policy.py"))
register_method(MethodInfo(
    "acg_dit", "fgo_studio.policies.acg_dit:ACGDiTPolicy", "ACG + DiT-Policy", (115, 210, 22), has_branches=True,
    settings="fgo_studio.methods.acg_dit:ACGSettings", branch_labels=("incoherent", "coherent"),
    description="Action coherence guidance on DiT-Policy: x̂0 = (1 + w)·p − w·p_ic, p_ic with identity attention in blocks 4–6.",
    paper="Park, Kim et al. 2025, Action Coherence Guidance (DAVIAN-Robotics/ACG); the authors' baseline, HenryWJL/3D-Diffusion-Policy"))
