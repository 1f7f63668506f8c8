"""Cut-off ladders side by side: FGO's ``f_t`` ramp over reverse steps beside a method whose trace
steps are iterations of a frequency ladder (FreqPolicy: iteration ``s`` at cut-off ``core[s]``).

A trace is a *ladder trace* when its method's registry entry declares it
(``extra=(("trace_steps", "ladder"),)``, read with :func:`is_ladder_method`) or, for a method
that is not registered with it, when its steps carry a token mask ``extras["masked"]`` (``(N,)``
bool, True = still to be filled when the iteration starts). A step may also carry
``extras["filled"]`` (``(N,)`` bool, the tokens this iteration fixes) and ``extras["head_steps"]``
(``(S_head, N, Da)``, the per-token head's ``x_{t−1}`` after each of its reverse steps inside the
iteration, batch row 0, normalised units; ``extras["head_timesteps"]`` ``(S_head,)`` their ``t``),
shown as small multiples, one text row per head step (:func:`head_steps_block`). No method is
named here.

Everything is plain text (Markdown) for the Inspect tab's bands/numbers sections and the .rrd's
``trace/ladder`` document.
"""

from __future__ import annotations

from typing import Any

import numpy as np

LADDER_CAPABILITY = ("trace_steps", "ladder")
"""The registry ``extra`` item that says a method's trace has one step per ladder iteration."""
KNOWN, FILLED, MASKED = "■", "▣", "□"
"""Token cells: known on entry to the iteration, filled by it, still masked after it."""
LEVELS = "▁▂▃▄▅▆▇█"
"""Value cells of a head step, lowest to highest on the iteration's symmetric scale ``±a``."""


def is_ladder_method(method: str) -> bool:
    """Whether ``method``'s registry entry declares ladder-iteration trace steps (:data:`LADDER_CAPABILITY`)."""
    from fgo_studio.registry import METHODS

    m = METHODS.get(method)
    return m is not None and dict(m.extra).get(LADDER_CAPABILITY[0]) == LADDER_CAPABILITY[1]


def _method(t: Any) -> str:
    return t.config.policy if getattr(t, "config", None) is not None else t.name


def is_ladder(t: Any) -> bool:
    """Whether the :class:`~viewers.inspect.traces.PolicyTrace` ``t`` steps over ladder iterations:
    its method declares it, or its steps carry ``extras["masked"]``."""
    if is_ladder_method(_method(t)):
        return True
    return any("masked" in (getattr(s, "extras", None) or {}) for s in t.trace.steps)


def token_row(extras: dict[str, np.ndarray], horizon: int) -> str:
    """One cell per chunk token for a ladder step's ``extras``: :data:`KNOWN` (given to the
    iteration), :data:`FILLED` (fixed by it), :data:`MASKED` (still masked after it); an empty
    string when the step has no ``"masked"`` array."""
    if "masked" not in extras:
        return ""
    masked = np.asarray(extras["masked"], bool).reshape(-1)[:horizon]
    filled = np.asarray(extras.get("filled", np.zeros_like(masked)), bool).reshape(-1)[:horizon]
    return "".join(KNOWN if not m else (FILLED if f else MASKED) for m, f in zip(masked, filled))


def value_row(x: np.ndarray, scale: float) -> str:
    """One :data:`LEVELS` cell per value of ``x (N,)`` on ``[−scale, scale]`` (values beyond it clamp)."""
    u = (np.clip(np.asarray(x, np.float64) / max(scale, 1e-12), -1.0, 1.0) + 1.0) / 2.0
    return "".join(LEVELS[int(round(v * (len(LEVELS) - 1)))] for v in u)


def head_steps_block(extras: dict[str, np.ndarray], horizon: int, dim: int = 0) -> list[str]:
    """Small multiples of the head's reverse steps inside one ladder iteration: a code block with one
    row per head step ``j`` ("head step j of S_head" as ``j/S``, its ``t``), one :data:`LEVELS`
    cell per token of action dimension ``dim`` on the iteration's scale ``±max|x|``, and the RMS
    distance to the last step over the tokens the iteration fills; under it the token row
    (:func:`token_row`). Empty when ``extras`` has no ``"head_steps"``."""
    if "head_steps" not in extras:
        return []
    h = np.asarray(extras["head_steps"], np.float64)[:, :horizon]  # (S_head, N, Da)
    d = int(np.clip(dim, 0, h.shape[2] - 1))
    x = h[:, :, d]
    steps = len(x)
    ts = [int(t) for t in np.asarray(extras.get("head_timesteps", np.arange(steps)[::-1])).reshape(-1)]
    ts = (ts + list(range(steps)))[:steps]
    scale = float(np.abs(x).max()) or 1.0
    filled = np.asarray(extras.get("filled", np.ones(x.shape[1], bool)), bool).reshape(-1)[:x.shape[1]]
    sw, tw = len(f"{steps}/{steps}"), max(1, *(len(str(t)) for t in ts))
    rows = [f"{'step':>{sw}}  {'t':>{tw}}  {'dim ' + str(d):<{x.shape[1]}}  rms"]
    for j in range(steps):
        rms = float(np.sqrt(np.mean((h[j, filled] - h[-1, filled]) ** 2))) if filled.any() else 0.0
        rows.append(f"{f'{j + 1}/{steps}':>{sw}}  {ts[j]:>{tw}}  {value_row(x[j], scale)}  {rms:.2f}")
    row = token_row(extras, horizon)
    if row:
        rows.append(f"{'tokens':<{sw + tw + 4}}{row}")
    lo, hi = float(h[-1].min()), float(h[-1].max())
    outside = " (outside [−1, 1]: the head's output is not clipped, docs/methods/freqpolicy.md)" if lo < -1 or hi > 1 else ""
    return [f"the head's {steps} reverse steps inside this iteration (head step j of {steps}, its t; one cell "
            f"per token of dim {d}, {LEVELS[0]}…{LEVELS[-1]} = −{scale:.2f}…+{scale:.2f} normalised; rms to the "
            f"last step over the {int(filled.sum())} tokens it fills); the last step spans [{lo:.2f}, {hi:.2f}]{outside}:",
            "```", *rows, "```"]


def _uses_cutoff(t: Any) -> bool:
    from fgo_studio.registry import METHODS

    m = METHODS.get(_method(t))
    return m is not None and m.uses_cutoff


def ladder_lines(pair: Any, step: int) -> list[str]:
    """For the step ``step`` shown (each trace clamped to its own last step): one line per entry
    whose method ``uses_cutoff`` ("FGO at step k is on the manifold of cut-off f_t = …") and per
    ladder trace ("FreqPolicy at iteration s is at cut-off core[s] = …", the ladder, the first
    step at which each cut-off trace reaches that cut-off, and the token row). Empty when no
    traced entry is a ladder trace."""
    from viewers.inspect.plots import md_label

    ts = list(pair.traces.values())
    ladders = [t for t in ts if is_ladder(t)]
    if not ladders:
        return []
    ramps = [t for t in ts if t not in ladders and _uses_cutoff(t)]
    lines = []
    for t in ramps:
        k = min(step, t.n_steps - 1)
        lines.append(f"{md_label(t)} at step **{k}** is on the manifold of cut-off f_t = **{int(t.cutoffs[k])}** "
                     f"(ramp {', '.join(str(int(c)) for c in t.cutoffs)})")
    for t in ladders:
        s = min(step, t.n_steps - 1)
        c = int(t.cutoffs[s])
        core = ", ".join(str(int(x)) for x in t.cutoffs)
        line = f"{md_label(t)} at iteration **{s}** is at cut-off core[{s}] = **{c}** (core = [{core}])"
        reach = [f"{md_label(r)} reaches it at step {int(np.argmax(r.cutoffs >= c))}" for r in ramps if (r.cutoffs >= c).any()]
        if reach:
            line += "; " + ", ".join(reach)
        row = token_row(getattr(t.trace.steps[s], "extras", None) or {}, t.horizon)
        if row:
            line += (f"  \n{row} tokens at iteration {s}: {KNOWN} known on entry · {FILLED} filled by it · "
                     f"{MASKED} still masked ({row.count(MASKED)} of {len(row)})")
        lines.append(line)
    return lines


def ladder_markdown(pair: Any, step: int, dim: int = 0) -> str:
    """:func:`ladder_lines` under a heading, then each ladder trace's head steps inside its
    iteration (:func:`head_steps_block` of action dimension ``dim``), or "" when no ladder trace is
    in ``pair``."""
    from viewers.inspect.plots import md_label

    lines = ladder_lines(pair, step)
    if not lines:
        return ""
    text = "**Cut-off ladders at this step**  \n" + "  \n".join(lines)
    for t in pair.traces.values():
        if not is_ladder(t):
            continue
        s = min(step, t.n_steps - 1)
        block = head_steps_block(getattr(t.trace.steps[s], "extras", None) or {}, t.horizon, dim)
        if block:
            text += f"\n\n{md_label(t)} iteration {s}, " + "\n".join(block)
    return text
