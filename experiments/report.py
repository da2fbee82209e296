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
``report.html``           one self-contained page (no network): the same tables, the figures inline
========================  ======================================================================

Partial results are fine: absent variants and settings are listed, and a figure is drawn only when the
results can fill it (the SEI figures need SAC and another variant in one setting, the impact figures two
variants differing in one component); report.md lists the figures not drawn and the runs that would fill
them. AUCs in one setting are taken over a common span: up to the shortest run's last evaluation there.

The report is a list of sections (:data:`SECTIONS`: functions of the :class:`Analysis`, each returning a
:class:`Section` or a list of them), rendered alike into report.md and report.html; add a part of the
report by adding a function to that list.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import warnings

import pandas as pd

from envs import ROBOTS, TASKS
from experiments.report_figures import COMBOS, curves_plot, impact_box, impact_difficulty, sei_bars
from experiments.report_render import Figure, Section, md_table, render_html, render_md
from experiments.study import is_part_table
from rdrl_jax import metrics as M
from rdrl_jax.variants.names import SAC, all_variants


class ReportError(Exception):
    """Bad input: reported as one line, exit status 2."""


def load(paths: list[pathlib.Path]) -> tuple[pd.DataFrame, list[pathlib.Path]]:
    files = []
    for p in map(pathlib.Path, paths):
        if p.is_dir():
            found = sorted(p.rglob("*.csv"))
            # a study arm run seed by seed (experiments.seed_parts) counts once its parts are merged into its table
            parts = [f for f in found if is_part_table(f)]
            if parts:
                names = ", ".join(f.name for f in parts)
                print(f"note: {len(parts)} seed part(s) of unfinished arms left out ({names})")
            files += [f for f in found if f not in parts]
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
                print(
                    f"warning: {f}: {int(off_default.sum())} rows at non-default hyperparameters (--hparams) "
                    "left out of the report"
                )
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


# --- the analysis, the figures it can fill, the sections of report.md / report.html -----------------------


@dataclasses.dataclass
class Analysis:
    """Everything the sections read: the inputs, the metric tables of :mod:`rdrl_jax.metrics`, the figures."""

    df: pd.DataFrame
    files: list
    clean: pd.DataFrame
    diverged: pd.DataFrame
    horizon: dict
    ragged: list
    aucs: pd.DataFrame
    per: pd.DataFrame
    summary: pd.DataFrame
    impact: pd.DataFrame
    diff: pd.DataFrame
    trend: pd.DataFrame
    notes: list
    pairing: str
    curves: list
    lc: pd.DataFrame
    figures: dict = dataclasses.field(default_factory=dict)

    @property
    def settings(self) -> list:
        return sorted(set(zip(self.clean.task, self.clean.robot)))

    @property
    def by_combo(self) -> dict:
        return {c: self.summary[self.summary.combination == c] for c in COMBOS}

    @property
    def single(self) -> pd.DataFrame:
        return self.summary[self.summary.combination.isin(["A", "B", "C"])]

    @property
    def best(self) -> pd.DataFrame:
        return pd.concat([t.head(1) for t in self.by_combo.values()], ignore_index=True)


def analyse(results: list[pathlib.Path], curves: list[str] | None = None, pairing: str = "seed") -> Analysis:
    df, files = load(results)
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
    if curves is None:
        curves = [SAC] + [v for v in summary.variant if v != SAC][:3]
    return Analysis(
        df,
        files,
        clean,
        diverged,
        horizon,
        ragged,
        aucs,
        per,
        summary,
        impact,
        diff,
        trend,
        notes,
        pairing,
        list(curves),
        M.learning_curves(clean, curves),
    )


def _example(combination: str) -> str:
    return next(v.name for v in all_variants() if M.combination(v.name) == combination)


def draw_figures(a: Analysis, out: pathlib.Path) -> dict:
    """Draws each figure whose data is there; returns {file: Figure} for all of them, written or not."""
    figs = {}

    def figure(file, title, needs, fillable, draw):
        f = Figure(file, title, needs)
        if fillable:
            draw(out / file)
            f.written = True
        elif (out / file).exists():
            (out / file).unlink()  # a figure of an earlier report in this directory would no longer match
        figs[file] = f

    names = {"A": "data", "B": "pretraining", "C": "mixers"}
    figure(
        "sei_single.png",
        "Single strategies (A: data, B: pretraining, C: mixers)",
        "SAC and a single-strategy variant in one setting (A: e.g. demos-prefill-none-none, B: "
        "none-none-bc-none, C: none-none-none-ibrl)",
        not a.single.empty,
        lambda p: sei_bars(a.single, p, "Single strategies (A: data, B: pretraining, C: mixers)"),
    )
    for c in ("A+B", "A+C", "B+C", "A+B+C"):
        kinds = " + ".join(names[k] for k in c.split("+"))
        figure(
            f"sei_top10_{c.replace('+', '')}.png",
            f"Top ten {c} hybrids",
            f"SAC and {'an' if c[0] == 'A' else 'a'} {c} hybrid ({kinds}, e.g. {_example(c)}) in one setting",
            not a.by_combo[c].empty,
            lambda p, c=c: sei_bars(a.by_combo[c].head(10), p, f"Top ten {c} hybrids"),
        )
    non_sac = a.summary[a.summary.variant != SAC]
    figure(
        "sei_best.png",
        "Best variant of each combination",
        "SAC and at least one other variant in one setting",
        not non_sac.empty,
        lambda p: sei_bars(a.best, p, "Best variant of each combination"),
    )
    figure(
        "sei_ranking.png",
        "Every variant ranked by SEI",
        "SAC and at least one other variant in one setting",
        not non_sac.empty,
        lambda p: sei_bars(a.summary, p, "Every variant ranked by SEI"),
    )
    figure(
        "impact_box.png",
        "Per-component impact over settings",
        "two variants that differ in one component, in one setting (e.g. SAC and demos-prefill-none-none for "
        "prefill, demos-prefill-none-none and demos-prefill-bc-none for bc)",
        not a.impact.empty,
        lambda p: impact_box(a.impact, p),
    )
    ranked = a.impact.merge(a.diff[[*M.SETTING, "rank"]], on=M.SETTING)
    figure(
        "impact_difficulty.png",
        "Component impact against task difficulty",
        "component impact (as for impact_box.png) in at least two settings, each with SAC runs",
        len(set(zip(ranked.task, ranked.robot))) >= 2,
        lambda p: impact_difficulty(a.impact, a.diff, p),
    )
    figure(
        "learning_curves.png",
        "Learning curves",
        "runs of the --curves variants (default: SAC and the three best by SEI)",
        not a.lc.empty,
        lambda p: curves_plot(a.lc, p),
    )
    return figs


def _fig_ref(a: Analysis, file: str) -> str:
    return f" (`{file}`)" if a.figures[file].written else ""


def intro_section(a: Analysis) -> Section:
    seen = set(a.clean.variant)
    text = (
        f"{len(a.files)} CSV file(s), {len(a.df)} rows, {a.aucs.groupby(M.RUN).ngroups} runs kept, "
        f"{len(a.diverged)} diverged run(s) excluded, {len(seen)} variant(s), {len(a.settings)} setting(s). "
        f"SAC baseline pairing: `{a.pairing}` (see `rdrl_jax.metrics.improvement_over_sac`). "
        "`n_settings`/`n_seeds`: settings and runs (seeds summed over settings) behind each number; "
        "`min_seeds`: fewest seeds in any one setting.\n"
    )
    return Section("Rainbow-DemoRL report", [text], level=1)


def figures_section(a: Analysis) -> Section:
    written = [f for f in a.figures.values() if f.written]
    skipped = [f for f in a.figures.values() if not f.written]
    blocks = [
        f"{len(written)} of {len(a.figures)} figures drawn: {', '.join(f'`{f.file}`' for f in written) or 'none'}.\n"
    ]
    if skipped:
        blocks.append(
            "\nNot drawn, because the results cannot fill them yet (the runs that would):\n\n"
            + "".join(f"- `{f.file}` ({f.title}): needs {f.needs}.\n" for f in skipped)
        )
    return Section("Figures", blocks)


def coverage_section(a: Analysis) -> Section:
    aucs, per, horizon, settings = a.aucs, a.per, a.horizon, a.settings
    seen = set(a.clean.variant)
    known = {v.name for v in all_variants()}
    md = [
        md_table(
            pd.DataFrame(
                [
                    (
                        t,
                        r,
                        horizon[(t, r)],
                        aucs[(aucs.task == t) & (aucs.robot == r)].variant.nunique(),
                        int(((aucs.task == t) & (aucs.robot == r) & (aucs.variant == SAC)).sum()),
                    )
                    for t, r in settings
                ],
                columns=["task", "robot", "AUC span (env steps)", "variants", "SAC seeds"],
            )
        )
    ]
    if a.ragged:
        md.append(
            "\nRuns of unequal length in "
            + ", ".join(f"{t}/{r}" for t, r in a.ragged)
            + ": AUCs there are cut at the shortest run's last evaluation.\n"
        )
    missing_settings = [f"{t}/{r}" for t in TASKS for r in ROBOTS if (t, r) not in settings]
    md.append(
        f"\nMissing settings (of the paper's {len(TASKS) * len(ROBOTS)}): {', '.join(missing_settings) or 'none'}.\n"
    )
    absent = sorted(known - seen)
    md.append(f"\nVariants with no results ({len(absent)} of {len(known)}): {', '.join(absent) or 'none'}.\n")
    partial = [
        (f"{t}/{r}", ", ".join(sorted(seen - set(aucs[(aucs.task == t) & (aucs.robot == r)].variant))))
        for t, r in settings
    ]
    if any(n for _, n in partial):
        md.append(
            "\nPresent variants missing from a setting:\n\n"
            + "".join(f"- {s}: {names}\n" for s, names in partial if names)
        )
    no_sac = [f"{t}/{r}" for t, r in settings if (t, r) not in set(zip(per.task, per.robot))]
    zero = sorted({f"{t}/{r}" for t, r, z in zip(per.task, per.robot, per.sac_zero) if z})
    if no_sac:
        md.append(f"\nSettings without SAC runs (no SEI there): {', '.join(no_sac)}.\n")
    if zero:
        md.append(
            f"\nSAC's AUC is 0 in {', '.join(zero)}: the improvement there is the absolute AUC gain "
            "(the limit of the ratio after normalisation).\n"
        )
    unknown = sorted(seen - known)
    if unknown:
        md.append(f"\nNames outside the paper's grammar (in SEI/ranking only): {', '.join(unknown)}.\n")
    return Section("Coverage", md)


def warnings_section(a: Analysis) -> list:
    return [Section("Warnings", ["".join(f"- {n}\n" for n in a.notes)])] if a.notes else []


SEI_COLUMNS = ["variant", "combination", "sei", "sei_std", "n_settings", "n_seeds", "min_seeds"]


def sei_sections(a: Analysis) -> list:
    cols = SEI_COLUMNS
    out = [
        Section(
            f"SEI of single strategies{_fig_ref(a, 'sei_single.png')}", ["sei_single.png", md_table(a.single[cols])]
        )
    ]
    for c in ("A+B", "A+C", "B+C", "A+B+C"):
        file = f"sei_top10_{c.replace('+', '')}.png"
        out.append(Section(f"Top ten {c} hybrids{_fig_ref(a, file)}", [file, md_table(a.by_combo[c].head(10)[cols])]))
    out += [
        Section(f"Best of each combination{_fig_ref(a, 'sei_best.png')}", ["sei_best.png", md_table(a.best[cols])]),
        Section(
            f"Ranking of every variant{_fig_ref(a, 'sei_ranking.png')}", ["sei_ranking.png", md_table(a.summary[cols])]
        ),
    ]
    wide = a.per.pivot_table(index="variant", columns=["task", "robot"], values="normalised")
    wide.columns = [f"{t}/{r}" for t, r in wide.columns]
    out.append(Section("Normalised improvement per setting", [md_table(wide.reset_index())], level=3))
    return out


def impact_sections(a: Analysis) -> list:
    impact = a.impact
    g = impact.groupby("component", sort=False)
    box = pd.DataFrame(
        {
            "mean": g.normalised.mean(),
            "median": g.normalised.median(),
            "min": g.normalised.min(),
            "max": g.normalised.max(),
            "n_settings": g.size(),
            "n_pairs": g.n_pairs.sum(),
            "min_seeds": g.min_seeds.min(),
        }
    )
    box = box.reindex([c for c in M.COMPONENTS if c in box.index]).rename_axis("component").reset_index()
    imp_cols = ["task", "robot", "component", "impact", "normalised", "n_pairs", "min_seeds", "n_runs"]
    return [
        Section(
            f"Per-component impact{_fig_ref(a, 'impact_box.png')}",
            [
                "impact_box.png",
                "Impact: mean over pairs (with, without) of meanAUC_with - meanAUC_without, in AUC units; "
                "pairing rule in `rdrl_jax.metrics.without`; `normalised` is sign-normalised across components "
                "per setting. Summary over settings (the boxes):\n\n",
                md_table(box),
                "\nPer setting:\n\n",
                md_table(impact[imp_cols]),
            ],
        ),
        Section(
            f"Difficulty and impact trend{_fig_ref(a, 'impact_difficulty.png')}",
            [
                "impact_difficulty.png",
                md_table(a.diff),
                "\nSlope of normalised impact per difficulty rank (positive: helps more on harder settings):\n\n",
                md_table(a.trend),
            ],
        ),
    ]


def curves_section(a: Analysis) -> Section:
    seen = set(a.clean.variant)
    final = a.lc.sort_values("env_step").groupby(["variant", "task", "robot"]).tail(1)
    final = final.sort_values(["task", "robot", "mean"], ascending=[True, True, False])
    return Section(
        f"Learning curves{_fig_ref(a, 'learning_curves.png')}",
        [
            "learning_curves.png",
            f"Variants: {', '.join(a.curves)}; without results: {', '.join(sorted(set(a.curves) - seen)) or 'none'}."
            " Last evaluation:\n\n",
            md_table(final[["variant", "task", "robot", "env_step", "mean", "std", "n_seeds"]].reset_index(drop=True)),
        ],
    )


# The report, in order: each entry maps the Analysis to a Section or a list of them. Add a part of the report by
# appending (or inserting) a function here; it appears in report.md and report.html alike.
SECTIONS = [
    intro_section,
    figures_section,
    coverage_section,
    warnings_section,
    sei_sections,
    impact_sections,
    curves_section,
]


def build_sections(a: Analysis, sections=None) -> list[Section]:
    built = []
    for make in SECTIONS if sections is None else sections:
        s = make(a)
        built += s if isinstance(s, list) else [s]
    return built


def report(
    results: list[pathlib.Path],
    out: pathlib.Path,
    curves: list[str] | None = None,
    pairing: str = "seed",
    sections=None,
) -> Analysis:
    """Writes the figures the results can fill, ``report.md`` and ``report.html`` into ``out``.

    ``sections``: the builders of the report's parts, in order (default :data:`SECTIONS`).
    """
    a = analyse(results, curves, pairing)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    a.figures = draw_figures(a, out)
    built = build_sections(a, sections)
    (out / "report.md").write_text(render_md(built, a.figures))
    (out / "report.html").write_text(render_html(built, a.figures, out))
    return a


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rdrl report", description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=pathlib.Path, help="result CSV files or directories")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="output directory")
    ap.add_argument(
        "--curves",
        nargs="+",
        default=None,
        help="variants for the learning curves (default: SAC and the three best by SEI)",
    )
    ap.add_argument(
        "--pairing",
        choices=("seed", "mean"),
        default="seed",
        help="SAC baseline per seed or SAC's mean over seeds (default %(default)s)",
    )
    ap.add_argument(
        "--study",
        default=None,
        help="a study (experiments/studies/NAME.toml): add a section listing its arms, filed or missing, "
        "from the results ledger (default: none)",
    )
    ap.add_argument(
        "--ledger",
        type=pathlib.Path,
        default=None,
        help="results ledger for --study (default: the repository's results/)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from experiments.errors import CliError
        from experiments.study import report_section

        extra = [] if args.study is None else [report_section(args.study, args.ledger)]
        a = report(args.results, args.out, args.curves, args.pairing, sections=SECTIONS + extra)
    except (CliError, ReportError) as e:
        print(f"rdrl report: error: {e}", file=sys.stderr)
        return 2
    drawn = [f.file for f in a.figures.values() if f.written]
    skipped = len(a.figures) - len(drawn)
    print(
        f"rdrl report: wrote {args.out / 'report.html'}, {args.out / 'report.md'} and {len(drawn)} figure(s)"
        + (
            f"; {skipped} not drawn, the results cannot fill them yet (report.md says which runs would)"
            if skipped
            else ""
        )
    )
    return 0


if __name__ == "__main__":
    from experiments.errors import pipe_safe

    sys.exit(pipe_safe(main))
