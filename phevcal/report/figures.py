"""Matplotlib figures of the report, each drawn from plain data and returned as PNG bytes."""

from __future__ import annotations

import io
from collections import defaultdict

import numpy as np


def plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as _plt
    return _plt


def to_png(fig, dpi: int = 100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt().close(fig)
    return buf.getvalue()


def _footer(fig, provenance: str):
    fig.text(0.01, 0.005, provenance, fontsize=6, color="#555", ha="left", va="bottom")


def bars(labels, series: dict[str, list], *, ylabel: str, title: str, provenance: str,
         horizontal: bool = False) -> bytes:
    p = plt()
    n = max(len(labels), 1)
    fig, ax = p.subplots(figsize=(max(5.5, 0.55 * n * max(len(series), 1) + 2), 3.6))
    k = max(len(series), 1)
    w = 0.8 / k
    x = np.arange(len(labels))
    for i, (name, vals) in enumerate(series.items()):
        v = [np.nan if a is None else float(a) for a in vals]
        ax.bar(x + (i - (k - 1) / 2) * w, v, width=w, label=name)
    rot = n > 4 or max((len(str(a)) for a in labels), default=0) * n > 60
    ax.set_xticks(x, labels, rotation=30 if rot else 0, ha="right" if rot else "center", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if len(series) > 1:
        ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _footer(fig, provenance)
    return to_png(fig)


def lines(series: dict[str, tuple[list, list]], *, xlabel: str, ylabel: str, title: str,
          provenance: str, band: dict[str, tuple[list, list, list]] | None = None,
          markers: bool = False) -> bytes:
    p = plt()
    fig, ax = p.subplots(figsize=(6.5, 3.6))
    for name, (x, y) in series.items():
        ax.plot(x, y, "o-" if markers else "-", label=name, lw=1.3, ms=4)
    for name, (x, lo, hi) in (band or {}).items():
        ax.fill_between(x, lo, hi, alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if series:
        ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _footer(fig, provenance)
    return to_png(fig)


def learning_fig(curves: dict[str, list[list[tuple[int, float]]]], *, ylabel: str, title: str, provenance: str):
    """Fig. 16 as a matplotlib figure: per label, the mean over its runs (seeds) at each episode and the
    min-max band where there is more than one run."""
    p = plt()
    fig, ax = p.subplots(figsize=(6.5, 3.8))
    col = colours(list(curves))
    for name, runs in curves.items():
        by_ep = defaultdict(list)
        for run in runs:
            for ep, v in run:
                by_ep[ep].append(v)
        eps = sorted(by_ep)
        mean = [float(np.mean(by_ep[e])) for e in eps]
        lo = [float(np.min(by_ep[e])) for e in eps]
        hi = [float(np.max(by_ep[e])) for e in eps]
        ax.plot(eps, mean, label=f"{name} (n={len(runs)} seed{'s' if len(runs) != 1 else ''})", lw=1.3,
                color=col[name])
        if len(runs) > 1:
            ax.fill_between(eps, lo, hi, alpha=0.2, color=col[name])
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _footer(fig, provenance)
    return fig


def learning_curves(curves, *, ylabel: str, title: str, provenance: str) -> bytes:
    """Fig. 16 as PNG (see ``learning_fig``)."""
    return to_png(learning_fig(curves, ylabel=ylabel, title=title, provenance=provenance))


def colours(labels) -> dict[str, str]:
    """One colour per label, the same in every panel and figure of a report."""
    cmap = plt().get_cmap("tab10" if len(labels) <= 10 else "tab20")
    return {lab: cmap(i % cmap.N) for i, lab in enumerate(labels)}


def trajectory_fig(panels: list[tuple[str, dict[str, tuple[list, list]]]], *, title: str, provenance: str):
    """Fig. 18 as a matplotlib figure: ``panels`` = [(y label, {line label: (time_s, values)})], one panel
    each, sharing the time axis; a line label has the same colour in every panel."""
    p = plt()
    labels = list(dict.fromkeys(lab for _, lines_ in panels for lab in lines_))
    col = colours(labels)
    fig, axes = p.subplots(max(len(panels), 1), 1, figsize=(7.5, 1.7 * max(len(panels), 1) + 1.0), sharex=True,
                           squeeze=False)
    for ax, (ylab, lines_) in zip(axes[:, 0], panels):
        for lab, (t, y) in lines_.items():
            ax.plot(np.asarray(t, float), np.asarray(y, float), lw=0.9, label=lab, color=col[lab])
        ax.set_ylabel(ylab, fontsize=7)
        ax.grid(alpha=0.3)
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=col[lab], lw=1.5, label=lab) for lab in labels]
    height = fig.get_size_inches()[1]
    top_in = 0.3 + 0.13 * ((len(labels) + 3) // 4)       # title + legend rows, in inches
    fig.suptitle(title, fontsize=10, y=1 - 0.08 / height)
    if handles:
        fig.legend(handles=handles, fontsize=6, ncol=min(len(labels), 4), loc="upper center",
                   bbox_to_anchor=(0.5, 1 - 0.3 / height), frameon=False)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout(rect=(0, 0.03, 1, 1 - top_in / height))
    _footer(fig, provenance)
    return fig


def trajectories(panels, *, title: str, provenance: str) -> bytes:
    """Fig. 18 as PNG (see ``trajectory_fig``)."""
    return to_png(trajectory_fig(panels, title=title, provenance=provenance))


def operating_points(engine_map, points: dict[str, tuple[list, list]], *, title: str, provenance: str,
                     palette: dict | None = None) -> bytes:
    """Fig. 20: engine operating points over the fuel map (BSFC contours), with the max-torque line."""
    p = plt()
    fig, ax = p.subplots(figsize=(6.8, 4.2))
    spd = np.linspace(1000, 5200, 80)
    tq_max = np.asarray(engine_map.max_torque_nm(spd), float)
    tq = np.linspace(5, float(np.nanmax(tq_max)), 70)
    S, T = np.meshgrid(spd, tq)
    fr = np.asarray(engine_map.fuel_rate_gps(S, T), float)
    power_kw = S * np.pi / 30 * T / 1e3
    with np.errstate(divide="ignore", invalid="ignore"):
        bsfc = np.where((power_kw > 0.5) & (T <= np.interp(S, spd, tq_max)), fr * 3600 / power_kw, np.nan)
    cs = ax.contour(S, T, bsfc, levels=[220, 230, 240, 250, 270, 300, 350, 400, 500], colors="grey",
                    linewidths=0.7)
    ax.clabel(cs, fontsize=6, fmt="%d g/kWh")
    ax.plot(spd, tq_max, "k-", lw=1.2, label="max torque")
    col = palette or colours(list(points))
    for name, (s, t) in points.items():
        ax.scatter(s, t, s=6, alpha=0.5, label=name, color=col[name])
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("engine torque [N·m]")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, markerscale=2)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _footer(fig, provenance)
    return to_png(fig)


def heatmap(channels: list[str], matrix, *, title: str, provenance: str) -> bytes:
    p = plt()
    n = max(len(channels), 1)
    m = np.asarray(matrix, float) if channels else np.zeros((1, 1))
    fig, ax = p.subplots(figsize=(0.45 * n + 3, 0.45 * n + 2.2))
    im = ax.imshow(m, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(channels)), channels, rotation=90, fontsize=7)
    ax.set_yticks(range(len(channels)), channels, fontsize=7)
    if n <= 14:
        for i in range(len(channels)):
            for j in range(len(channels)):
                ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=5)
    fig.colorbar(im, ax=ax, shrink=0.8, label="Pearson ρ [-]")
    ax.set_title(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _footer(fig, provenance)
    return to_png(fig)


def hbars(names, values: dict[str, list], *, xlabel: str, title: str, provenance: str) -> bytes:
    p = plt()
    fig, ax = p.subplots(figsize=(7, 0.28 * len(names) + 1.6))
    y = np.arange(len(names))
    k = max(len(values), 1)
    h = 0.8 / k
    for i, (lab, vals) in enumerate(values.items()):
        ax.barh(y + (i - (k - 1) / 2) * h, vals, height=h, label=lab)
    ax.set_yticks(y, names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=9)
    if len(values) > 1:
        ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _footer(fig, provenance)
    return to_png(fig)
