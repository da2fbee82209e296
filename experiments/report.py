"""``rdrl report RESULTS... --out DIR``: the paper's figures and tables from result CSVs.

Reads every ``*.csv`` given (or found recursively under given directories), computes the metrics of
:mod:`rdrl_jax.metrics` and writes into ``DIR``:

========================  ======================================================================
``sei_single.png``        SEI of the single-strategy variants (A: data, B: pretraining, C: mixers)
``sei_top10_AB.png`` ...  top ten hybrids of each combination (A+B, A+C, B+C, A+B+C)
``sei_best.png``          the best variant of each combination
``impact_box.png``        per-component normalised impact over settings (box and whisker)
``impact_difficulty.png`` normalised impact against setting difficulty (SAC's steps to peak)
``sei_ranking.png``       every variant ranked by SEI
``learning_curves.png``   mean success and spread over seeds of chosen variants, one panel per setting
``report.md``             the tables behind each picture, seeds per number, missing variants/settings
========================  ======================================================================

Partial results are fine: absent variants and settings are listed, empty pictures say "no data".
AUCs in one setting are taken over a common span: up to the shortest run's last evaluation there.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
import pandas as pd  # noqa: E402

from rdrl_jax import metrics as M  # noqa: E402
from rdrl_jax.variant_names import SAC, all_variants  # noqa: E402

TASKS, ROBOTS = ("PickCube", "PushCube", "StackCube"), ("panda", "xarm6")
COMBOS = ("SAC", "A", "B", "C", "A+B", "A+C", "B+C", "A+B+C")
COLOURS = dict(zip(COMBOS, ("#444444", "#1f77b4", "#2ca02c", "#d62728", "#17becf", "#9467bd", "#bcbd22",
                            "#ff7f0e")))
DPI = 100


class ReportError(Exception):
    """Bad input: reported as one line, exit status 2."""


def load(paths: list[pathlib.Path]) -> tuple[pd.DataFrame, list[pathlib.Path]]:
    files = []
    for p in map(pathlib.Path, paths):
        if p.is_dir():
            files += sorted(p.rglob("*.csv"))
        elif p.is_file():
            files.append(p)
        else:
            raise ReportError(f"no such file or directory: {p}")
    if not files:
        raise ReportError(f"no CSV files found in {', '.join(map(str, paths)) or '(nothing given)'}")
    tables = []
    for f in files:
        try:
            t = pd.read_csv(f)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise ReportError(f"{f}: not a readable CSV ({e})") from e
        try:
            M.check_columns(t)
        except ValueError as e:
            raise ReportError(f"{f}: {e}") from e
        if "hparams" in t.columns:
            # The report compares variants at their default hyperparameters; --hparams grid points would mix
            # different settings under one variant name, so they are left out (rdrl sweep's results.csv has them).
            off_default = t["hparams"].fillna("").astype(str).str.strip() != ""
            if off_default.any():
                print(f"warning: {f}: {int(off_default.sum())} rows at non-default hyperparameters (--hparams) "
                      "left out of the report")
                t = t[~off_default]
        tables.append(t[list(M.COLUMNS)])
    df = pd.concat(tables, ignore_index=True)
    df["variant"] = df["variant"].astype(str).str.strip()
    df["env_step"] = pd.to_numeric(df["env_step"], errors="coerce")
    df["eval_success"] = pd.to_numeric(df["eval_success"], errors="coerce")
    df = df.dropna(subset=["env_step", "eval_success"])
    if df.empty:
        raise ReportError("the CSV files hold no evaluation rows")
    return df, files


def md_table(df: pd.DataFrame) -> str:
    """A Markdown table; floats to 3 decimals, large ones (env steps, AUCs) to whole numbers."""
    if df.empty:
        return "_(no data)_\n"

    def fmt(x):
        if isinstance(x, (float, np.floating)):
            return f"{x:.0f}" if abs(x) >= 1000 or np.isinf(x) else f"{x:.3f}"
        return str(x)
    rows = [[fmt(x) for x in r] for r in df.itertuples(index=False)]
    head = "| " + " | ".join(map(str, df.columns)) + " |\n|" + "---|" * len(df.columns) + "\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def _save(fig, path: pathlib.Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no data for {what}", ha="center", va="center", fontsize=14, transform=ax.transAxes)
    ax.set_xticks([]), ax.set_yticks([])


def sei_bars(table: pd.DataFrame, path: pathlib.Path, title: str) -> None:
    """Horizontal SEI bars (best at top), coloured by strategy combination, n settings/seeds annotated."""
    fig, ax = plt.subplots(figsize=(8, max(4.0, 0.24 * len(table) + 1.5)))
    if table.empty:
        _no_data(ax, title)
    else:
        t = table.iloc[::-1]
        ax.barh(t.variant, t.sei, color=[COLOURS.get(c, "#999999") for c in t.combination])
        for y, r in enumerate(t.itertuples()):
            ax.annotate(f" {r.n_settings}s/{r.n_seeds}x", (max(r.sei, 0), y), va="center", fontsize=7)
        ax.axvline(0, color="k", lw=0.8)
        present = [c for c in COMBOS if c in set(t.combination)]
        ax.legend([Patch(color=COLOURS[c]) for c in present], present, fontsize=7, loc="lower right",
                  title="s settings / x runs", title_fontsize=7)
        ax.set_xlim(min(-0.05, t.sei.min() - 0.05), 1.25)
        ax.set_xlabel("SEI (normalised improvement over SAC, mean over settings)")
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
        ax.legend(fontsize=7, ncol=2)
    ax.set_title("Component impact against task difficulty")
    _save(fig, path)


def curves_plot(lc: pd.DataFrame, path: pathlib.Path) -> None:
    settings = sorted(set(zip(lc.task, lc.robot)))
    n = max(1, len(settings))
    cols = min(3, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(5 * cols, 3.8 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax in axes.flat[len(settings):]:
        ax.set_visible(False)
    if not settings:
        axes.flat[0].set_visible(True)
        _no_data(axes.flat[0], "learning curves")
    for ax, (task, robot) in zip(axes.flat, settings):
        s = lc[(lc.task == task) & (lc.robot == robot)]
        for v, c in s.groupby("variant", sort=False):
            line, = ax.plot(c.env_step, c["mean"], label=f"{v} (n={c.n_seeds.max()})")
            ax.fill_between(c.env_step, c["mean"] - c["std"], c["mean"] + c["std"], alpha=0.2,
                            color=line.get_color())
        ax.set_title(f"{task} / {robot}"), ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("env steps"), ax.set_ylabel("eval success (mean ± std)")
        ax.legend(fontsize=6)
    _save(fig, path)


def report(results: list[pathlib.Path], out: pathlib.Path, curves: list[str] | None = None,
           pairing: str = "seed") -> None:
    """Write every PNG and ``report.md`` for the result CSVs in ``results`` into ``out``."""
    df, files = load(results)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean, diverged = M.drop_diverged(df)
        last = clean.groupby(M.RUN).env_step.max().groupby(["task", "robot"])
        horizon = last.min().to_dict()
        ragged = sorted(k for k, lo in horizon.items() if last.max()[k] != lo)
        aucs = M.auc_table(clean, horizon)
        per, summary = M.sei(aucs, pairing)
        impact = M.component_impact(aucs)
        diff = M.difficulty(clean)
        trend = M.impact_trend(impact, diff)
    notes = [str(w.message) for w in caught]
    for n in notes:
        print(f"rdrl report: warning: {n}", file=sys.stderr)

    summary.insert(1, "combination", [M.combination(v) or "?" for v in summary.variant])
    by_combo = {c: summary[summary.combination == c] for c in COMBOS}
    single = summary[summary.combination.isin(["A", "B", "C"])]
    best = pd.concat([t.head(1) for t in by_combo.values()], ignore_index=True)
    sei_bars(single, out / "sei_single.png", "Single strategies (A: data, B: pretraining, C: mixers)")
    for c in ("A+B", "A+C", "B+C", "A+B+C"):
        sei_bars(by_combo[c].head(10), out / f"sei_top10_{c.replace('+', '')}.png", f"Top ten {c} hybrids")
    sei_bars(best, out / "sei_best.png", "Best variant of each combination")
    sei_bars(summary, out / "sei_ranking.png", "Every variant ranked by SEI")
    impact_box(impact, out / "impact_box.png")
    impact_difficulty(impact, diff, out / "impact_difficulty.png")
    if curves is None:
        curves = [SAC] + [v for v in summary.variant if v != SAC][:3]
    lc = M.learning_curves(clean, curves)
    curves_plot(lc, out / "learning_curves.png")

    # --- report.md -------------------------------------------------------------------------------------
    seen = set(clean.variant)
    known = {v.name for v in all_variants()}
    settings = sorted(set(zip(clean.task, clean.robot)))
    cols = ["variant", "combination", "sei", "sei_std", "n_settings", "n_seeds", "min_seeds"]
    md = ["# Rainbow-DemoRL report\n",
          f"{len(files)} CSV file(s), {len(df)} rows, {aucs.groupby(M.RUN).ngroups} runs kept, "
          f"{len(diverged)} diverged run(s) excluded, {len(seen)} variant(s), {len(settings)} setting(s). "
          f"SAC baseline pairing: `{pairing}` (see `rdrl_jax.metrics.improvement_over_sac`). "
          "`n_settings`/`n_seeds`: settings and runs (seeds summed over settings) behind each number; "
          "`min_seeds`: fewest seeds in any one setting.\n"]
    md += ["\n## Coverage\n", md_table(pd.DataFrame(
        [(t, r, horizon[(t, r)], aucs[(aucs.task == t) & (aucs.robot == r)].variant.nunique(),
          int(((aucs.task == t) & (aucs.robot == r) & (aucs.variant == SAC)).sum())) for t, r in settings],
        columns=["task", "robot", "AUC span (env steps)", "variants", "SAC seeds"]))]
    if ragged:
        md.append("\nRuns of unequal length in " + ", ".join(f"{t}/{r}" for t, r in ragged)
                  + ": AUCs there are cut at the shortest run's last evaluation.\n")
    missing_settings = [f"{t}/{r}" for t in TASKS for r in ROBOTS if (t, r) not in settings]
    md.append(f"\nMissing settings (of the paper's {len(TASKS) * len(ROBOTS)}): "
              f"{', '.join(missing_settings) or 'none'}.\n")
    absent = sorted(known - seen)
    md.append(f"\nVariants with no results ({len(absent)} of {len(known)}): {', '.join(absent) or 'none'}.\n")
    partial = [(f"{t}/{r}", ", ".join(sorted(seen - set(aucs[(aucs.task == t) & (aucs.robot == r)].variant))))
               for t, r in settings]
    md.append("\nPresent variants missing from a setting:\n\n" + "".join(
        f"- {s}: {names}\n" for s, names in partial if names) if any(n for _, n in partial) else "")
    no_sac = [f"{t}/{r}" for t, r in settings if (t, r) not in set(zip(per.task, per.robot))]
    zero = sorted({f"{t}/{r}" for t, r, z in zip(per.task, per.robot, per.sac_zero) if z})
    if no_sac:
        md.append(f"\nSettings without SAC runs (no SEI there): {', '.join(no_sac)}.\n")
    if zero:
        md.append(f"\nSAC's AUC is 0 in {', '.join(zero)}: the improvement there is the absolute AUC gain "
                  "(the limit of the ratio after normalisation).\n")
    unknown = sorted(seen - known)
    if unknown:
        md.append(f"\nNames outside the paper's grammar (in SEI/ranking only): {', '.join(unknown)}.\n")
    if notes:
        md.append("\n## Warnings\n\n" + "".join(f"- {n}\n" for n in notes))
    md += ["\n## SEI of single strategies (`sei_single.png`)\n", md_table(single[cols])]
    for c in ("A+B", "A+C", "B+C", "A+B+C"):
        md += [f"\n## Top ten {c} hybrids (`sei_top10_{c.replace('+', '')}.png`)\n",
               md_table(by_combo[c].head(10)[cols])]
    md += ["\n## Best of each combination (`sei_best.png`)\n", md_table(best[cols]),
           "\n## Ranking of every variant (`sei_ranking.png`)\n", md_table(summary[cols])]
    wide = per.pivot_table(index="variant", columns=["task", "robot"], values="normalised")
    wide.columns = [f"{t}/{r}" for t, r in wide.columns]
    md += ["\n### Normalised improvement per setting\n", md_table(wide.reset_index())]
    g = impact.groupby("component", sort=False)
    box = pd.DataFrame({"mean": g.normalised.mean(), "median": g.normalised.median(), "min": g.normalised.min(),
                        "max": g.normalised.max(), "n_settings": g.size(), "n_pairs": g.n_pairs.sum(),
                        "min_seeds": g.min_seeds.min()})
    box = box.reindex([c for c in M.COMPONENTS if c in box.index]).rename_axis("component").reset_index()
    imp_cols = ["task", "robot", "component", "impact", "normalised", "n_pairs", "min_seeds", "n_runs"]
    md += ["\n## Per-component impact (`impact_box.png`)\n",
           "Impact: mean over pairs (with, without) of meanAUC_with - meanAUC_without, in AUC units; "
           "pairing rule in `rdrl_jax.metrics.without`; `normalised` is sign-normalised across components "
           "per setting. Summary over settings (the boxes):\n\n", md_table(box),
           "\nPer setting:\n\n", md_table(impact[imp_cols]),
           "\n## Difficulty and impact trend (`impact_difficulty.png`)\n", md_table(diff),
           "\nSlope of normalised impact per difficulty rank (positive: helps more on harder settings):\n\n",
           md_table(trend)]
    final = lc.sort_values("env_step").groupby(["variant", "task", "robot"]).tail(1)
    final = final.sort_values(["task", "robot", "mean"], ascending=[True, True, False])
    md += ["\n## Learning curves (`learning_curves.png`)\n",
           f"Variants: {', '.join(curves)}; without results: {', '.join(sorted(set(curves) - seen)) or 'none'}."
           " Last evaluation:\n\n", md_table(final[["variant", "task", "robot", "env_step", "mean", "std",
                                                     "n_seeds"]].reset_index(drop=True))]
    (out / "report.md").write_text("".join(md))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rdrl report", description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=pathlib.Path, help="result CSV files or directories")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="output directory")
    ap.add_argument("--curves", nargs="+", default=None, help="variants for learning curves")
    ap.add_argument("--pairing", choices=("seed", "mean"), default="seed", help="SAC baseline per seed or mean")
    args = ap.parse_args(argv)
    try:
        report(args.results, args.out, args.curves, args.pairing)
    except ReportError as e:
        print(f"rdrl report: error: {e}", file=sys.stderr)
        return 2
    print(f"rdrl report: wrote {args.out / 'report.md'} and figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
