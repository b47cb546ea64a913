"""Fig. 8 (a)-(d) as PNG files (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _heat(ax, d, title, mark=None):
    ch = d["channels"]
    m = np.array(d["matrix"], float) if ch else np.zeros((0, 0))
    im = ax.imshow(m, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(ch)), ch, rotation=90, fontsize=7)
    ax.set_yticks(range(len(ch)), ch, fontsize=7)
    for i in range(len(ch)):
        for j in range(len(ch)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=5)
    if mark:
        for i, c in enumerate(ch):
            if c in mark:
                ax.get_yticklabels()[i].set_color("red")
    ax.set_title(title, fontsize=9)
    return im


def write_figures(sel, out_dir) -> list[Path]:
    """Write fig8a..fig8d PNGs for a FeatureSelection; return their paths."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    t = sel.table
    names = [r["channel"] for r in t]
    fig, ax = plt.subplots(figsize=(8, 0.3 * len(names) + 1.5))
    y = np.arange(len(names))
    for k, (kind, off) in enumerate((("weight", -0.27), ("gain", 0.0), ("cover", 0.27))):
        ax.barh(y + off, [r[kind] for r in t], height=0.27, label=kind)
    ax.set_yticks(y, names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(f"normalised XGBoost importance (ranked by {sel.importance_type})")
    ax.set_title(f"(a) XGBoost importance for the {sel.target} residual", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "fig8a_importance.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    dropped = {d["channel"] for d in sel.dropped_correlated}
    for tag, d, title, mark in (
            ("fig8b_corr_before.png", sel.corr_before, "(b) Pearson correlation after XGBoost selection", None),
            ("fig8c_corr_pruned.png", sel.corr_before,
             f"(c) pairs above |rho| > {sel.corr_threshold}: dropped in red", dropped),
            ("fig8d_corr_selected.png", sel.corr_after, "(d) correlation of the selected features", None)):
        n = max(len(d["channels"]), 1)
        fig, ax = plt.subplots(figsize=(0.5 * n + 2.5, 0.5 * n + 2))
        im = _heat(ax, d, title, mark)
        fig.colorbar(im, ax=ax, shrink=0.8)
        fig.tight_layout()
        paths.append(out / tag)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
