"""The clustering report: Table 4.2's layout, Fig. 4-10's heatmap and Fig. 4-12's BIC curves."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np

from services.trainer.bottle_dataset import Cycle

__all__ = ["bic_png", "fig_4_10_order", "heatmap_png", "table_4_2"]


def _cluster_cell(numbers: Sequence[int]) -> str:
    """'Cluster 2', or e.g. 'Clusters 2 (×2), 3 (×1)' when repeats disagree."""
    counts: dict[int, int] = {}
    for k in numbers:
        counts[k] = counts.get(k, 0) + 1
    if len(counts) == 1:
        return f"Cluster {next(iter(counts))}"
    return "Clusters " + ", ".join(f"{k} (×{n})" for k, n in sorted(counts.items()))


def table_4_2(cycles: Sequence[Cycle], cluster_of: Sequence[int]) -> str:
    """Markdown table: a row per bottle and phase, a column per cap, cluster numbers (1-based).

    Phase I is cycle 1, phase II the later cycles; a cell lists every cluster its series fell
    in, with counts, when the trials and cycles did not agree.
    """
    bottles = sorted({c.setup[:2] for c in cycles})
    caps = sorted({c.setup[2:] for c in cycles})
    lines = ["| bottle | phase | " + " | ".join(f"cap {c[1:]}" for c in caps) + " |",
             "|---|---|" + "---|" * len(caps)]
    for b in bottles:
        for phase in ("I", "II"):
            cells = []
            for cap in caps:
                got = [k for c, k in zip(cycles, cluster_of, strict=True)
                       if c.setup == b + cap and c.phase == phase]
                cells.append(f"({b}{cap}) {_cluster_cell(got)}" if got else "")
            lines.append(f"| {b} | {phase} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def fig_4_10_order(cycles: Sequence[Cycle]) -> list[int]:
    """Indices ordered as Fig. 4-10: by cycle number, then setup, then trial."""
    return sorted(range(len(cycles)), key=lambda i: (cycles[i].cycle, cycles[i].setup,
                                                     cycles[i].trial))


def _png(fig: object) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    return buf.getvalue()


def heatmap_png(dist: np.ndarray, cycles: Sequence[Cycle], threshold: float) -> bytes:
    """Distance matrix heatmap in Fig. 4-10's order; lines between cycles and between setups."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = fig_4_10_order(cycles)
    d = np.asarray(dist)[np.ix_(order, order)]
    fig, ax = plt.subplots(figsize=(9.0, 8.0))
    im = ax.imshow(d, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="DTW distance (normalised units)")
    keys = [(cycles[i].cycle, cycles[i].setup) for i in order]
    for pos in range(1, len(order)):
        if keys[pos][0] != keys[pos - 1][0]:
            for f in (ax.axhline, ax.axvline):
                f(pos - 0.5, color="yellow", lw=1.5)
        elif keys[pos][1] != keys[pos - 1][1]:
            for f in (ax.axhline, ax.axvline):
                f(pos - 0.5, color="black", lw=0.5)
    ticks = [p for p in range(len(order)) if p == 0 or keys[p] != keys[p - 1]]
    labels = [cycles[order[p]].label for p in ticks]
    ax.set_xticks(ticks, labels, rotation=90, fontsize=6)
    ax.set_yticks(ticks, labels, fontsize=6)
    ax.set_title(f"DTW distances of {len(order)} cycles (threshold {threshold:.3f})")
    fig.tight_layout()
    return _png(fig)


def bic_png(curves: Sequence[tuple[str, Sequence[int], dict[str, Sequence[float]],
                                   dict[str, int]]]) -> bytes:
    """One panel per module, as Fig. 4-12: BIC against the number of Gaussians.

    ``curves`` holds (module name, candidate K, {model: BIC per K}, {model: chosen K}).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.6), squeeze=False)
    for ax, (name, ks, bic, chosen) in zip(axes[0], curves, strict=True):
        for model, values in bic.items():
            line = ax.plot(ks, values, marker="o", ms=3, label=f"{model} (K={chosen[model]})")
            ax.axvline(chosen[model], color=line[0].get_color(), ls=":", lw=1)
        ax.set_title(name)
        ax.set_xlabel("Gaussians")
        ax.set_ylabel("BIC")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)
