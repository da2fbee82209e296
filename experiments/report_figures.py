"""The report's figures (``rdrl report``): one function per PNG, each drawing a table of
:mod:`rdrl_jax.metrics` into a file. ``experiments.report.draw_figures`` decides which ones the data can fill."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")  # headless: the report runs on machines without a display
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Patch

from rdrl_jax import metrics as M

COMBOS = ("SAC", "A", "B", "C", "A+B", "A+C", "B+C", "A+B+C")
COLOURS = dict(zip(COMBOS, ("#444444", "#1f77b4", "#2ca02c", "#d62728", "#17becf", "#9467bd", "#bcbd22", "#ff7f0e")))
DPI = 100


def _save(fig, path: pathlib.Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no data for {what}", ha="center", va="center", fontsize=14, transform=ax.transAxes)
    ax.set_xticks([]), ax.set_yticks([])


def count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def sei_bars(table: pd.DataFrame, path: pathlib.Path, title: str) -> None:
    """Horizontal SEI bars (best at top), coloured by strategy combination, labelled "2 settings, 8 runs"."""
    fig, ax = plt.subplots(figsize=(8, max(4.0, 0.24 * len(table) + 1.5)))
    if table.empty:
        _no_data(ax, title)
    else:
        t = table.iloc[::-1]
        ax.barh(t.variant, t.sei, color=[COLOURS.get(c, "#999999") for c in t.combination])
        for y, r in enumerate(t.itertuples()):
            ax.annotate(
                f" {count(r.n_settings, 'setting')}, {count(r.n_seeds, 'run')}",
                (max(r.sei, 0), y),
                va="center",
                fontsize=8,
            )
        ax.axvline(0, color="k", lw=0.8)
        present = [c for c in COMBOS if c in set(t.combination)]
        ax.legend(
            [Patch(color=COLOURS[c]) for c in present],
            present,
            fontsize=9,
            loc="lower right",
            title="strategy combination",
            title_fontsize=9,
        )
        ax.set_xlim(min(-0.05, t.sei.min() - 0.05), 1.6)
        ax.set_xlabel(
            "SEI (normalised improvement over SAC, mean over settings)\n"
            "label at each bar: the settings and runs (seeds, summed over settings) behind it"
        )
        ax.tick_params(axis="y", labelsize=7 if len(t) > 30 else 9)
    ax.set_title(title)
    _save(fig, path)


def impact_box(impact: pd.DataFrame, path: pathlib.Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 5))
    comps = [c for c in M.COMPONENTS if c in set(impact.component)]
    if not comps:
        _no_data(ax, "component impact")
    else:
        data = [impact.loc[impact.component == c, "normalised"].to_numpy() for c in comps]
        ax.boxplot(data, showmeans=True)
        for i, d in enumerate(data, 1):
            ax.scatter(np.full(len(d), i) + np.linspace(-0.08, 0.08, len(d)), d, s=12, color="k", zorder=3)
        ax.set_xticks(range(1, len(comps) + 1), comps, rotation=30)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_ylabel("normalised impact (AUC with - without)")
    ax.set_title("Per-component impact over settings")
    _save(fig, path)


def impact_difficulty(impact: pd.DataFrame, diff: pd.DataFrame, path: pathlib.Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 5))
    merged = impact.merge(diff[[*M.SETTING, "rank"]], on=M.SETTING)
    if merged.empty:
        _no_data(ax, "impact vs difficulty")
    else:
        for comp in [c for c in M.COMPONENTS if c in set(merged.component)]:
            s = merged[merged.component == comp].sort_values("rank")
            ax.plot(s["rank"], s.normalised, marker="o", label=comp)
        ax.set_xticks(diff["rank"], [f"{r.task}\n{r.robot}" for r in diff.itertuples()], fontsize=8)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel("setting, easiest (fewest SAC steps to peak success) to hardest")
        ax.set_ylabel("normalised impact")
        ax.legend(fontsize=9, ncol=2)
    ax.set_title("Component impact against task difficulty")
    _save(fig, path)


def curves_plot(lc: pd.DataFrame, path: pathlib.Path) -> None:
    """One panel per setting; a variant keeps its colour in every panel; the legend (10 pt) under each panel."""
    settings = sorted(set(zip(lc.task, lc.robot)))
    n = max(1, len(settings))
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    variants = list(dict.fromkeys(lc.variant))
    colour = {v: f"C{i % 10}" for i, v in enumerate(variants)}
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, (3.8 + 0.3 * len(variants)) * rows), squeeze=False)
    for ax in axes.flat[len(settings) :]:
        ax.set_visible(False)
    if not settings:
        axes.flat[0].set_visible(True)
        _no_data(axes.flat[0], "learning curves")
    for ax, (task, robot) in zip(axes.flat, settings):
        s = lc[(lc.task == task) & (lc.robot == robot)]
        for v, c in s.groupby("variant", sort=False):
            ax.plot(c.env_step, c["mean"], color=colour[v], label=f"{v} ({count(int(c.n_seeds.max()), 'seed')})")
            ax.fill_between(c.env_step, c["mean"] - c["std"], c["mean"] + c["std"], alpha=0.2, color=colour[v])
        ax.set_title(f"{task} / {robot}"), ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("env steps"), ax.set_ylabel("eval success (mean ± std over seeds)")
        ax.legend(fontsize=10, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    _save(fig, path)
