"""The paper's Table 4 (training time and inference speed on Adroit Hammer, one RTX 4090), printed
beside the benches' own ratios (``bench sampling``, ``bench train``).

Data only, keyed by registry name; a timed method the table has no row for shows "—", and a
row of a method that is not registered is simply not printed. The paper gives absolute figures;
the ratios to DP3 are derived here (FreqPolicy: 33.49 / 39.49 = 0.85× inference, 0.35 / 0.47 =
0.74× training). CFG + DP3 and ACG + DiT-Policy have no row in Table 4.
"""

from __future__ import annotations

from typing import Any

PAPER_BASELINE = "dp3"
TABLE4: dict[str, dict[str, float]] = {
    "dp3": {"inference_ms": 39.49, "train_gpu_h": 0.47},
    "dit": {"inference_ms": 17.20, "train_gpu_h": 0.42},
    "freqpolicy": {"inference_ms": 33.49, "train_gpu_h": 0.35},
    "fgo": {"inference_ms": 44.22, "train_gpu_h": 0.48},
}
"""Table 4: per-chunk inference latency [ms] and training time [GPU-hours] per method."""
SOURCE = "paper Table 4 (Adroit Hammer, RTX 4090)"


def paper_ratio(method: str, kind: str) -> float | None:
    """``method``'s Table 4 figure over DP3's (``kind``: ``"inference_ms"`` or ``"train_gpu_h"``), or None."""
    row = TABLE4.get(method)
    return None if row is None else row[kind] / TABLE4[PAPER_BASELINE][kind]


def paper_entries(methods, kind: str) -> dict[str, dict[str, float]]:
    """``{method: {"value": figure, "ratio_vs_dp3": ratio}}`` for the ``methods`` Table 4 has (JSON)."""
    return {m: {"value": TABLE4[m][kind], "ratio_vs_dp3": round(paper_ratio(m, kind), 4)} for m in methods if m in TABLE4}


def paper_cell(method: str, kind: str) -> str:
    """``"0.44× (17.20 ms)"`` / ``"0.89× (0.42 GPU-h)"`` for a table cell, ``"—"`` without a row."""
    r = paper_ratio(method, kind)
    if r is None:
        return "—"
    unit = "ms" if kind == "inference_ms" else "GPU-h"
    return f"{r:.2f}× ({TABLE4[method][kind]:.2f} {unit})"


def beside_table(ours: dict[str, Any], kind: str, title: str) -> str:
    """Lines ``method  ours ×DP3  paper ×DP3`` for the methods of ``ours`` (``{method: ratio}``)."""
    from fgo_studio.registry import method_label

    lines = [f"{title}: ours against DP3 in this run, beside {SOURCE}",
             f"  {'method':<20}{'ours ×DP3':>11}   paper ×DP3"]
    for m, r in ours.items():
        lines.append(f"  {method_label(m):<20}{r:>11.3f}   {paper_cell(m, kind)}")
    return "\n".join(lines)
