"""Plots for the benchmark reports (matplotlib, a `bench` extra): pure functions of the measured runs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

# one colour and line style per method, colour-blind safe (Okabe-Ito)
STYLE = {
    "fusion": ("#009E73", "-"),
    "pyastar2d": ("#E69F00", "--"),
    "skimage": ("#CC79A7", "-."),
    "pathfinding": ("#0072B2", ":"),
    "networkx": ("#D55E00", (0, (5, 2, 1, 2))),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def time_by_map(out: Path, runs, maps, methods, queries_by_map) -> Path:
    """Grouped bars: median time per plan (p95 as whisker) by map and method, on the same queries."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=100)
    width = 0.8 / len(methods)
    for j, m in enumerate(methods):
        med, lo, hi = [], [], []
        for name in maps:
            ms = [r.ms for r in runs if r.method == m and r.map_name == name and r.query in queries_by_map[name]]
            q50 = float(np.median(ms)) if ms else math.nan
            med.append(q50)
            lo.append(0.0)
            hi.append(float(np.percentile(ms, 95)) - q50 if ms else 0.0)
        x = np.arange(len(maps)) + (j - (len(methods) - 1) / 2) * width
        ax.bar(x, med, width, yerr=[lo, hi], capsize=2, label=m, color=STYLE.get(m, ("grey", "-"))[0])
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(maps)), maps)
    ax.set_ylabel("time per plan, ms (log; bar median, whisker p95)")
    ax.set_title("Time per plan, same queries for every method")
    ax.legend(ncols=len(methods), fontsize=8, loc="upper left")
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    path = out / "peers_time.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def length_ratio(out: Path, runs, methods, queries_by_map) -> Path:
    """Box plot per method: path length / any-angle optimum, pooled over maps; corner-cutting share noted."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    data, labels = [], []
    for m in methods:
        rs = [r for r in runs if r.method == m and r.ok and r.query in queries_by_map[r.map_name]]
        data.append([1 + r.vs_anya for r in rs])
        bad = 100 * sum(r.bad_paths for r in rs) / max(1, len(rs))
        labels.append(f"{m}\n({bad:.0f} % of paths\ncut corners)" if bad else f"{m}\n(no corner cuts)")
    box = ax.boxplot(data, tick_labels=labels, showfliers=True, patch_artist=True)
    for patch, m in zip(box["boxes"], methods):
        patch.set_facecolor(STYLE.get(m, ("grey", "-"))[0])
        patch.set_alpha(0.6)
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_ylabel("path length / any-angle optimum")
    ax.set_title("Path length by method (same queries, four maps pooled)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = out / "peers_length.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def paths_overlay(out: Path, runs, methods, example) -> Path | None:
    """One map with every method's path for one query (the sampled query with the longest fusion path)."""
    name, grid, queries = example
    rs = [r for r in runs if r.map_name == name and r.query in set(queries) and r.ok and r.path is not None]
    candidates = [q for q in queries if {r.method for r in rs if r.query == q} >= set(methods)]
    if not candidates:
        return None
    fusion = {r.query: r.length for r in rs if r.method == "fusion"}
    q = max(candidates, key=lambda i: fusion.get(i, 0.0))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
    ax.imshow(grid.free, cmap="gray", vmin=-0.3, vmax=1, interpolation="nearest")
    pts = []
    for m in methods:
        r = next(r for r in rs if r.query == q and r.method == m)
        colour, ls = STYLE.get(m, ("grey", "-"))
        lw = 2.4 if m == "fusion" else 1.4
        ax.plot(r.path[:, 0], r.path[:, 1], color=colour, ls=ls, lw=lw,
                label=f"{m}: {r.length:.1f} px" + (f", {r.cuts} corner cuts" if r.cuts else ""))
        pts.append(r.path)
    p = np.vstack(pts)
    ax.plot(*p[0], "o", color="black", ms=6)
    ax.plot(*pts[0][-1], "*", color="black", ms=10)
    margin = 12
    ax.set_xlim(max(p[:, 0].min() - margin, -0.5), min(p[:, 0].max() + margin, grid.width - 0.5))
    ax.set_ylim(min(p[:, 1].max() + margin, grid.height - 0.5), max(p[:, 1].min() - margin, -0.5))
    ax.set_title(f"{name}, query {q}: every method's path")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = out / "peers_paths.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def peers_figures(out: Path, runs, maps, methods, example) -> list[Path]:
    """The three plots of the peers report; ``example`` is (map name, grid, sampled query indices)."""
    out.mkdir(parents=True, exist_ok=True)
    sampled = {}
    for name in maps:  # the subset every method planned: the queries of the slowest-sampled method
        per = [{r.query for r in runs if r.map_name == name and r.method == m} for m in methods]
        sampled[name] = set.intersection(*per) if per else set()
    made = [time_by_map(out, runs, maps, methods, sampled), length_ratio(out, runs, methods, sampled),
            paths_overlay(out, runs, methods, example)]
    return [p for p in made if p is not None]
