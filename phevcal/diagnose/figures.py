"""Residual plots before and after the traced effects (matplotlib, Agg, PNG)."""

from __future__ import annotations

from pathlib import Path


def residual_figures(tds_before: dict, tds_after: dict, out_dir) -> list[str]:
    """One PNG per target: the held-out tests' measured vs physics before/after, and the residual."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for target, tb in tds_before.items():
        ta = tds_after.get(target)
        tests = tb.heldout_tests or tb.fit_tests[-1:]
        fig, axes = plt.subplots(2, len(tests), figsize=(6 * len(tests), 6), squeeze=False, sharex="col")
        for j, t in enumerate(tests):
            fb = tb.frames[t]
            ax = axes[0, j]
            ax.plot(fb["time_s"], fb["measured"], "k", lw=0.8, label="measured")
            ax.plot(fb["time_s"], fb["predicted"], "C0", lw=0.8, label="physics before")
            if ta is not None:
                fa = ta.frames[t]
                ax.plot(fa["time_s"], fa["predicted"], "C3", lw=0.8, label="physics after")
            ax.set_title(f"{target} — {t} (held out)")
            ax.set_ylabel(tb.error_unit)
            ax.legend(fontsize=7)
            ax = axes[1, j]
            ax.plot(fb["time_s"], fb["measured"] - fb["predicted"], "C0", lw=0.6, label="before")
            if ta is not None:
                ax.plot(fa["time_s"], fa["measured"] - fa["predicted"], "C3", lw=0.6, label="after")
            ax.axhline(0, color="k", lw=0.5)
            ax.set_xlabel("time_s")
            ax.set_ylabel(f"measured − physics ({tb.error_unit})")
            ax.legend(fontsize=7)
        fig.tight_layout()
        f = out / f"residual_{target}.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(str(f))
    return files


def hybrid_figures(traces: dict, out_dir) -> list[str]:
    """One PNG per target: on the held-out tests, measured vs the full hybrid plant (physics +
    free-running residual model) before (parent plant) and after (diagnosed physics + re-fitted
    residual model), and the hybrid's error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    units = {"coolant": "°C", "fuel": "g/s"}
    for target, per_test in traces.items():
        tests = sorted(per_test)
        if not tests:
            continue
        fig, axes = plt.subplots(2, len(tests), figsize=(6 * len(tests), 6), squeeze=False, sharex="col")
        for j, t in enumerate(tests):
            tr = per_test[t]
            x = np.asarray(tr["time_s"] if tr.get("time_s") is not None else np.arange(len(tr["measured"])), float)
            ax = axes[0, j]
            ax.plot(x, tr["measured"], "k", lw=0.8, label="measured")
            ax.plot(x, tr["before"], "C0", lw=0.8, label="hybrid before (parent plant)")
            ax.plot(x, tr["after"], "C3", lw=0.8, label="hybrid after (new physics + refit)")
            ax.set_title(f"{target} — {t} (held out)")
            ax.set_ylabel(units.get(target, ""))
            ax.legend(fontsize=7)
            ax = axes[1, j]
            ax.plot(x, np.asarray(tr["before"]) - tr["measured"], "C0", lw=0.6, label="hybrid before")
            ax.plot(x, np.asarray(tr["after"]) - tr["measured"], "C3", lw=0.6, label="hybrid after")
            ax.axhline(0, color="k", lw=0.5)
            ax.set_xlabel("time_s")
            ax.set_ylabel(f"hybrid − measured ({units.get(target, '')})")
            ax.legend(fontsize=7)
        fig.tight_layout()
        f = out / f"hybrid_{target}.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(str(f))
    return files
