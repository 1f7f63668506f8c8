"""Cut-off ladders side by side: FGO's ``f_t`` ramp over reverse steps beside a method whose trace
steps are iterations of a frequency ladder (FreqPolicy: iteration ``s`` at cut-off ``core[s]``).

A trace is a *ladder trace* when its method's registry entry declares it
(``extra=(("trace_steps", "ladder"),)``, read with :func:`is_ladder_method`) or, for a method
that is not registered with it, when its steps carry a token mask ``extras["masked"]`` (``(N,)``
bool, True = still to be filled when the iteration starts). A step may also carry
``extras["filled"]`` (``(N,)`` bool, the tokens this iteration fixes). No method is named here.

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


def ladder_markdown(pair: Any, step: int) -> str:
    """:func:`ladder_lines` under a heading, or "" when no ladder trace is in ``pair``."""
    lines = ladder_lines(pair, step)
    return ("**Cut-off ladders at this step**  \n" + "  \n".join(lines)) if lines else ""
