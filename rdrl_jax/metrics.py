"""Rainbow-DemoRL's evaluation metrics over result tables (pure pandas/numpy; no file I/O, no plotting).

A results table has one row per evaluation: ``variant, task, robot, seed, env_step, eval_success,
eval_return, diverged``. A *run* is one (variant, task, robot, seed); a *setting* is one (task, robot).

* **AUC** (paper, Sec. on metrics): area under the evaluation-success curve against online env steps,
  trapezoid rule over the evaluation points, in env-step units (success 1 for 10k steps -> 10,000).
* **SEI** (sample-efficiency improvement): per setting, the improvement of a variant over SAC,
  (AUC_x - AUC_SAC) / AUC_SAC averaged over the variant's seeds; sign-preserving normalisation per setting
  (:func:`sign_normalise`); then the mean over settings. SAC scores 0.
* **Per-component impact**: AUC_with - AUC_without over every pair of variants differing only by one
  component (:func:`without`), averaged over pairs, sign-normalised per setting across components.
* **Difficulty**: settings ranked by the env steps SAC's mean success curve needs to reach its peak.

Diverged runs (any row with ``diverged`` true) are dropped from every aggregate with a warning, and every
aggregate carries the number of seeds (``n_seeds``) it rests on. Variant names outside the paper's grammar
take part in AUC/SEI/ranking but not in strategy groups or component pairs.
"""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np
import pandas as pd

from rdrl_jax.variants.names import MIXERS, PRETRAINS, SAC, Variant, parse

COLUMNS = ("variant", "task", "robot", "seed", "env_step", "eval_success", "eval_return", "diverged")
SETTING = ["task", "robot"]
RUN = ["variant", "task", "robot", "seed"]
COMPONENTS = ("rollout", "prefill", "auxbc", *PRETRAINS[1:], *MIXERS[1:])


def check_columns(df: pd.DataFrame) -> None:
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"results table lacks column(s) {', '.join(missing)}; need {', '.join(COLUMNS)}")


def _as_bool(col: pd.Series) -> pd.Series:
    if col.dtype == bool:
        return col
    text = col.astype(str).str.strip().str.lower()
    return text.isin(["true", "1", "1.0", "yes", "t"])


def drop_diverged(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Split off every run with any ``diverged`` row; warn naming them. Returns (kept rows, dropped runs)."""
    check_columns(df)
    bad = df.assign(diverged=_as_bool(df["diverged"])).groupby(RUN, sort=True)["diverged"].any()
    bad = bad[bad].reset_index()[RUN]
    if len(bad):
        names = ", ".join(f"{r.variant}/{r.task}/{r.robot}/seed {r.seed}" for r in bad.itertuples())
        warnings.warn(f"excluding {len(bad)} diverged run(s) from aggregates: {names}", stacklevel=2)
        keep = df.merge(bad.assign(_bad=True), on=RUN, how="left")["_bad"].isna().to_numpy()
        df = df[keep]
    return df, bad


def auc_table(df: pd.DataFrame, horizon: dict[tuple[str, str], float] | None = None) -> pd.DataFrame:
    """AUC per run (diverged runs dropped). Repeated env_steps within a run are averaged first.

    ``horizon`` optionally maps (task, robot) -> last env_step to integrate to, so that runs of unequal
    length in one setting are compared over the same span. Columns: RUN + auc, n_evals, first_step, last_step.
    """
    df, _ = drop_diverged(df)
    rows = []
    for key, run in df.groupby(RUN, sort=True):
        curve = run.groupby("env_step")["eval_success"].mean().sort_index()
        if horizon is not None and (key[1], key[2]) in horizon:
            curve = curve[curve.index <= horizon[(key[1], key[2])]]
        x, y = curve.index.to_numpy(float), curve.to_numpy(float)
        area = float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2.0)) if len(x) > 1 else 0.0
        rows.append((*key, area, len(x), x[0] if len(x) else np.nan, x[-1] if len(x) else np.nan))
    return pd.DataFrame(rows, columns=[*RUN, "auc", "n_evals", "first_step", "last_step"])


def mean_auc(aucs: pd.DataFrame) -> pd.DataFrame:
    """Mean and std of AUC over seeds per (variant, setting), with n_seeds."""
    g = aucs.groupby(["variant", *SETTING], sort=True)["auc"]
    return pd.DataFrame({"auc": g.mean(), "auc_std": g.std(ddof=0), "n_seeds": g.size()}).reset_index()


def sign_normalise(values) -> np.ndarray:
    """Sign-preserving normalisation: positives / best positive -> (0, 1], negatives / |worst| -> [-1, 0).

    Zeros stay 0 and NaN stays NaN; with no positives (or no negatives) that side is simply empty, so e.g.
    all-negative values land in [-1, 0) with the worst at -1. Ties at the extreme all get exactly +-1.
    """
    x = np.asarray(values, dtype=float)
    out = np.where(np.isnan(x), np.nan, 0.0)
    pos, neg = x > 0, x < 0
    if pos.any():
        out[pos] = x[pos] / x[pos].max()
    if neg.any():
        out[neg] = x[neg] / -x[neg].min()
    return out


def improvement_over_sac(aucs: pd.DataFrame, pairing: Literal["seed", "mean"] = "seed") -> pd.DataFrame:
    """Per setting and variant, the mean over the variant's seeds of (AUC_x,s - b_s) / b_s (a fraction).

    Baseline choice: with ``pairing="seed"`` b_s is SAC's AUC for the same seed s when SAC has that seed
    and it is > 0, else SAC's mean AUC over its seeds in that setting; ``pairing="mean"`` always uses the
    mean. When SAC's mean AUC is 0 the ratio is infinite; such a setting is flagged ``sac_zero`` and
    uses the absolute difference AUC_x - 0 instead, which after the per-setting normalisation is the limit
    of the ratio (a common positive denominator cancels). Settings without SAC are dropped with a warning.
    Columns: variant, task, robot, improvement, n_seeds, n_paired, sac_seeds, sac_zero.
    """
    rows = []
    for (task, robot), s in aucs.groupby(SETTING, sort=True):
        sac = s[s.variant == SAC].set_index("seed")["auc"]
        if sac.empty:
            warnings.warn(f"no SAC ({SAC}) runs in setting {task}/{robot}: no SEI there", stacklevel=2)
            continue
        base_mean = float(sac.mean())
        for variant, runs in s.groupby("variant", sort=True):
            paired = runs.seed.isin(sac.index[sac > 0]) if pairing == "seed" else np.zeros(len(runs), bool)
            base = np.where(paired, sac.reindex(runs.seed).to_numpy(), base_mean)
            if variant == SAC:
                imp = 0.0
            elif base_mean == 0:
                imp = float(runs.auc.mean())
            else:
                imp = float(np.mean((runs.auc.to_numpy() - base) / base))
            rows.append((variant, task, robot, imp, len(runs), int(np.sum(paired)), len(sac), base_mean == 0))
    cols = ["variant", *SETTING, "improvement", "n_seeds", "n_paired", "sac_seeds", "sac_zero"]
    return pd.DataFrame(rows, columns=cols)


def sei(aucs: pd.DataFrame, pairing: Literal["seed", "mean"] = "seed") -> tuple[pd.DataFrame, pd.DataFrame]:
    """SEI. Returns (per-setting table with ``normalised``, per-variant summary sorted best first).

    The per-variant summary averages ``normalised`` over the settings where the variant has runs:
    columns variant, sei, sei_std, n_settings, n_seeds (total over settings), min_seeds. Note that the
    normalisation is relative to the variants present in each setting.
    """
    per = improvement_over_sac(aucs, pairing)
    per["normalised"] = per.groupby(SETTING)["improvement"].transform(sign_normalise) if len(per) else []
    g = per.groupby("variant")
    summary = pd.DataFrame(
        {
            "sei": g.normalised.mean(),
            "sei_std": g.normalised.std(ddof=0),
            "n_settings": g.size(),
            "n_seeds": g.n_seeds.sum(),
            "min_seeds": g.n_seeds.min(),
        }
    )
    summary = summary.reset_index().sort_values(["sei", "variant"], ascending=[False, True], ignore_index=True)
    return per, summary


def try_parse(name: str) -> Variant | None:
    try:
        return parse(name)
    except ValueError:
        return None


def combination(name: str) -> str | None:
    """Strategy combination label of a variant name: "SAC", "A", "B", "C", "A+B", ..., "A+B+C"; None if unknown."""
    v = try_parse(name)
    return None if v is None else ("+".join(sorted(v.strategies)) or "SAC")


def without(v: Variant, component: str) -> Variant | None:
    """The pairing rule: ``v`` with ``component`` switched off, or None if v lacks it or no valid partner.

    * ``rollout`` (data source, rollout vs demos): rollout -> demos, all else equal.
    * ``prefill`` / ``auxbc``: clear that flag; if no usage is left, the source becomes ``none`` too (data
      that is not used is no data source), e.g. demos-prefill-bc-none -> none-none-bc-none.
    * a pretraining method: -> pretraining ``none``; rollout variants have no partner (rollouts come from the
      pretrained policy, so rollout-*-none-* does not exist).
    * a mixer: -> mixer ``none``.
    The partner must itself satisfy the grammar's validity rules.
    """
    if component == "rollout":
        w = v._replace(source="demos") if v.source == "rollout" else None
    elif component in ("prefill", "auxbc"):
        w = v._replace(**{component: False}) if getattr(v, component) else None
        if w is not None and not (w.prefill or w.auxbc):
            w = w._replace(source="none")
    elif component in PRETRAINS[1:]:
        w = v._replace(pretrain="none") if v.pretrain == component else None
    elif component in MIXERS[1:]:
        w = v._replace(mixer="none") if v.mixer == component else None
    else:
        raise ValueError(f"unknown component {component!r}; valid: {', '.join(COMPONENTS)}")
    return w if w is not None and w.valid else None


def impact_pairs(aucs: pd.DataFrame) -> pd.DataFrame:
    """Every (setting, component, with, without) pair present, with delta = meanAUC_with - meanAUC_without."""
    means = mean_auc(aucs)
    rows = []
    for (task, robot), s in means.groupby(SETTING, sort=True):
        by_name = s.set_index("variant")
        for name in by_name.index:
            v = try_parse(name)
            for comp in COMPONENTS if v is not None else ():
                w = without(v, comp)
                if w is not None and w.name in by_name.index:
                    a, b = by_name.loc[name], by_name.loc[w.name]
                    rows.append(
                        (
                            task,
                            robot,
                            comp,
                            name,
                            w.name,
                            a.auc - b.auc,
                            min(a.n_seeds, b.n_seeds),
                            a.n_seeds + b.n_seeds,
                        )
                    )
    cols = [*SETTING, "component", "with", "without", "delta", "min_seeds", "n_runs"]
    return pd.DataFrame(rows, columns=cols)


def component_impact(aucs: pd.DataFrame) -> pd.DataFrame:
    """Per setting and component: mean delta over pairs, sign-normalised across components in the setting.

    Columns: task, robot, component, impact (AUC units), normalised, n_pairs, min_seeds, n_runs.
    """
    pairs = impact_pairs(aucs)
    g = pairs.groupby([*SETTING, "component"], sort=True)
    out = pd.DataFrame(
        {"impact": g.delta.mean(), "n_pairs": g.size(), "min_seeds": g.min_seeds.min(), "n_runs": g.n_runs.sum()}
    ).reset_index()
    out["normalised"] = out.groupby(SETTING)["impact"].transform(sign_normalise) if len(out) else []
    return out[[*SETTING, "component", "impact", "normalised", "n_pairs", "min_seeds", "n_runs"]]


def difficulty(df: pd.DataFrame, min_peak: float = 0.1) -> pd.DataFrame:
    """Rank settings by the env steps SAC's mean success curve (over seeds) needs to first reach its peak.

    Rank 1 is the easiest. A setting where SAC's peak mean success stays below ``min_peak`` counts as unsolved
    (``steps_to_peak`` inf, hardest): otherwise a flat noisy curve that never learns would "peak" early and
    rank as easy (``min_peak=0`` gives the bare definition). Ties in steps are broken by the lower peak
    being harder, then by name. Settings without SAC runs are omitted.
    Columns: task, robot, steps_to_peak, peak_success, n_seeds, rank.
    """
    df, _ = drop_diverged(df)
    rows = []
    for (task, robot), s in df[df.variant == SAC].groupby(SETTING, sort=True):
        curve = s.groupby(["seed", "env_step"])["eval_success"].mean().groupby("env_step").mean().sort_index()
        peak = float(curve.max())
        first = curve.index[np.argmax(np.isclose(curve.to_numpy(), peak, atol=1e-12))]
        steps = float(first) if peak > 0 and peak >= min_peak else np.inf
        rows.append((task, robot, steps, peak, s.seed.nunique()))
    out = pd.DataFrame(rows, columns=[*SETTING, "steps_to_peak", "peak_success", "n_seeds"])
    out = out.sort_values(
        ["steps_to_peak", "peak_success", "task", "robot"], ascending=[True, False, True, True], ignore_index=True
    )
    out["rank"] = np.arange(1, len(out) + 1)
    return out


def impact_trend(impact: pd.DataFrame, diff: pd.DataFrame) -> pd.DataFrame:
    """Per component: least-squares slope of normalised impact against difficulty rank, and the correlation.

    A positive slope means the component helps more on harder settings. NaN where < 2 ranked settings.
    """
    merged = impact.merge(diff[[*SETTING, "rank"]], on=SETTING)
    rows = []
    for comp, s in merged.groupby("component", sort=False):
        x, y = s["rank"].to_numpy(float), s["normalised"].to_numpy(float)
        ok = len(np.unique(x)) >= 2
        slope = float(np.polyfit(x, y, 1)[0]) if ok else np.nan
        corr = float(np.corrcoef(x, y)[0, 1]) if ok and np.std(y) > 0 else np.nan
        rows.append((comp, slope, corr, len(s)))
    out = pd.DataFrame(rows, columns=["component", "slope_per_rank", "correlation", "n_settings"])
    return out.set_index("component").reindex([c for c in COMPONENTS if c in set(out.component)]).reset_index()


def learning_curves(df: pd.DataFrame, variants: list[str]) -> pd.DataFrame:
    """Mean, std, min and max of eval_success over seeds per (variant, setting, env_step) (diverged dropped)."""
    df, _ = drop_diverged(df)
    df = df[df.variant.isin(variants)]
    per_seed = df.groupby([*RUN, "env_step"])["eval_success"].mean().reset_index()
    g = per_seed.groupby(["variant", *SETTING, "env_step"], sort=True)["eval_success"]
    return pd.DataFrame(
        {"mean": g.mean(), "std": g.std(ddof=0), "min": g.min(), "max": g.max(), "n_seeds": g.size()}
    ).reset_index()
