"""Figures of Fig. 13-15 as PNG (matplotlib Agg): scatter, error histograms, MAE by model, traces."""

from __future__ import annotations

from pathlib import Path

import numpy as np

LABEL = {"coolant": "coolant temperature (degC)", "fuel": "fuel rate (g/s)"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _cat(d, ids):
    return np.concatenate([d[i] for i in ids]) if ids else np.zeros(0)


def write_figures(result: dict, out_dir, mode: str = "free_run", split: str = "test") -> list[Path]:
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig_no = {"coolant": 13, "fuel": 14}
    for target, tr in result["traces"].items():
        ids = tr["split_ids"][split]
        meas = _cat(tr["measured"], ids)
        models = {**{k: _cat(v, ids) for k, v in tr["baselines"].items()},
                  **{k: _cat(v, ids) for k, v in tr[mode].items()}}
        n = len(models)
        fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 6.0), squeeze=False)
        lim = [float(np.nanmin(meas)), float(np.nanmax(meas))] if meas.size else [0, 1]
        for j, (name, pred) in enumerate(models.items()):
            ax = axes[0, j]
            ax.plot(meas, pred, ".", ms=1.5, alpha=0.4, rasterized=True)
            ax.plot(lim, lim, "k--", lw=0.8)
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("measured", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"simulated {LABEL[target]}", fontsize=8)
            ax2 = axes[1, j]
            ax2.hist(pred - meas, bins=30)
            ax2.set_xlabel("error (simulated - measured)", fontsize=8)
        fig.suptitle(f"Fig. {fig_no[target]} (a): {target}, {split} split, {mode}", fontsize=10)
        fig.tight_layout()
        paths.append(out / f"fig{fig_no[target]}a_{target}_scatter_hist.png")
        fig.savefig(paths[-1], dpi=72)
        plt.close(fig)
        # (b) MAE by model and split
        recs = [r for r in result["comparison"] if r["target"] == target and r["mode"] == mode]
        names = list(dict.fromkeys(r["model"] for r in recs))
        splits = [s for s in ("train", "validation", "test") if any(r["split"] == s for r in recs)]
        fig, ax = plt.subplots(figsize=(1.0 * len(names) + 3, 3.5))
        x = np.arange(len(names))
        wdt = 0.8 / max(len(splits), 1)
        for k, s in enumerate(splits):
            vals = [next((r["mae"] for r in recs if r["model"] == m and r["split"] == s), np.nan) for m in names]
            ax.bar(x + k * wdt, vals, wdt, label=s)
        ax.set_xticks(x + wdt * (len(splits) - 1) / 2, names, fontsize=8)
        ax.set_ylabel(f"MAE ({recs[0]['unit'] if recs else ''})")
        ax.set_title(f"Fig. {fig_no[target]} (b): MAE by model, {target}, {mode}", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / f"fig{fig_no[target]}b_{target}_mae.png")
        fig.savefig(paths[-1], dpi=72)
        plt.close(fig)
    # Fig. 15: traces of the first test-split test
    targets = list(result["traces"])
    if targets:
        fig, axes = plt.subplots(len(targets), 1, figsize=(10, 3.2 * len(targets)), squeeze=False)
        for k, target in enumerate(targets):
            tr = result["traces"][target]
            ids = tr["split_ids"][split]
            if not ids:
                continue
            i = ids[0]
            ax = axes[k, 0]
            t = np.arange(len(tr["measured"][i]))
            ax.plot(t, tr["measured"][i], "k", lw=1.0, label="measured")
            ax.plot(t, tr["physics"][i], lw=0.8, label="physics" + (" (average)" if target == "fuel" else " (dynamic)"))
            best = result["chosen"][target]
            ax.plot(t, tr[mode][best][i], lw=0.8, label=f"corrected ({best}, {mode})")
            ax.set_ylabel(LABEL[target], fontsize=8)
            ax.set_title(f"{i}", fontsize=9)
            ax.legend(fontsize=7)
        axes[-1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 15: simulated vs measured on the {split} cycle", fontsize=10)
        fig.tight_layout()
        paths.append(out / "fig15_traces.png")
        fig.savefig(paths[-1], dpi=72)
        plt.close(fig)
    return paths
