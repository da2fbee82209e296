"""What a run shows while it runs: the logger (its progress bar, TensorBoard, W&B) and the
aggregate over seeds that the summary keeps."""

from __future__ import annotations

import pathlib
import sys


class RunLogger:
    """Progress bar + TensorBoard + optional W&B, fed by ``rdrl_jax.driver``'s ``on_eval`` records.

    Progress shows env steps/s and updates/s over all seeds of the last chunk, the ETA and the best seed's
    success; TensorBoard gets per-seed and mean (non-diverged) success/return, the update metrics and the
    rates. On resume the TensorBoard writer purges events after the resumed step, so curves do not double.
    """

    def __init__(
        self,
        out: pathlib.Path,
        description: str,
        total: int,
        lanes: int,
        *,
        tensorboard=True,
        wandb_args=None,
        start_step: int = 0,
        labels=None,
    ):
        self.out, self.description, self.total, self.lanes = out, description, total, lanes
        self.tensorboard, self.wandb_args, self.start_step = tensorboard, wandb_args, start_step
        self.labels = labels or [f"seed_{i}" for i in range(lanes)]
        self.tb = self.wb = None
        self.rates: list[tuple[float, float]] = []
        self.warned: set[int] = set()

    def __enter__(self):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        if self.tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(self.out / "tb"), purge_step=self.start_step or None)
        if self.wandb_args is not None:
            import wandb

            self.wb = wandb.init(**self.wandb_args)
        cols = [
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.completed:>9,.0f}/{task.total:,.0f}"),
            TextColumn("{task.fields[rate]}"),
            TextColumn("best seed {task.fields[best]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
        ]
        self.progress = Progress(*cols, transient=False, disable=not sys.stderr.isatty() and not _force_bar())
        self.progress.__enter__()
        self.task = self.progress.add_task(
            self.description, total=self.total, completed=self.start_step, rate="", best="-"
        )
        return self

    def __exit__(self, *exc):
        self.progress.__exit__(*exc)
        if self.tb is not None:
            self.tb.close()
        if self.wb is not None:
            self.wb.finish()
        return False

    def __call__(self, r) -> None:
        import numpy as np

        ok = ~np.asarray(r.diverged, bool)
        for i in np.nonzero(~ok)[0]:
            if int(i) not in self.warned:
                self.warned.add(int(i))
                self.progress.console.print(
                    f"[yellow]warning: {self.labels[i]} diverged at or before env step "
                    f"{r.env_step:,}; it is left out of the aggregates"
                )
        best = float(np.max(r.success[ok])) if ok.any() else float("nan")
        rate = ""
        if r.seconds > 0:
            steps_s = r.env_steps_in_chunk * self.lanes / r.seconds
            upd_s = r.updates_in_chunk * self.lanes / r.seconds
            self.rates.append((steps_s, upd_s))
            rate = f"{steps_s:,.0f} env-steps/s {upd_s:,.0f} updates/s"
        self.progress.update(self.task, completed=min(r.env_step, self.total), rate=rate, best=f"{best:.2f}")
        if self.progress.disable:  # no terminal (CI, a remote job's log): one plain line per evaluation
            print(
                f"{self.description}: {r.env_step:,}/{self.total:,} env steps  {rate or '-'}  "
                f"best seed {best:.2f}  mean {np.mean(r.success[ok]) if ok.any() else float('nan'):.2f}"
                + ("  [checkpoint]" if r.checkpointed else ""),
                flush=True,
            )
        scalars = {
            "eval/success_mean": float(np.mean(r.success[ok])) if ok.any() else float("nan"),
            **(
                {"eval/success_once_mean": float(np.mean(r.success_once[ok]))}
                if r.success_once is not None and ok.any()
                else {}
            ),
            "eval/return_mean": float(np.mean(r.ret[ok])) if ok.any() else float("nan"),
            "eval/success_best": best,
            "eval/diverged": int((~ok).sum()),
        }
        for i, label in enumerate(self.labels):
            scalars[f"eval_success/{label}"] = float(r.success[i])
            scalars[f"eval_return/{label}"] = float(r.ret[i])
        if r.metrics:
            for name, v in _flat_metrics(r.metrics).items():
                v = np.asarray(v, np.float64)[ok] if np.ndim(v) else np.asarray([v], np.float64)
                # A metric no non-diverged seed has a finite value of is left out, not logged as NaN.
                if np.isfinite(v).any():
                    scalars[f"train/{name}"] = float(np.nanmean(v))
        if self.rates and r.seconds > 0:
            scalars["perf/env_steps_per_s"], scalars["perf/updates_per_s"] = self.rates[-1]
        if self.tb is not None:
            for k, v in scalars.items():
                self.tb.add_scalar(k, v, r.env_step)
            self.tb.flush()
        if self.wb is not None:
            self.wb.log(scalars, step=r.env_step)


def _force_bar() -> bool:
    import os

    return os.environ.get("RDRL_PROGRESS", "") == "1"


def _flat_metrics(metrics, prefix=""):
    out = {}
    if isinstance(metrics, dict):
        for k, v in metrics.items():
            out.update(_flat_metrics(v, f"{prefix}{k}/" if isinstance(v, dict) else f"{prefix}{k}"))
        return out
    if hasattr(metrics, "_asdict"):
        return _flat_metrics(metrics._asdict(), prefix)
    return {prefix or "value": metrics}


def aggregate(curves, labels=None) -> dict:
    """Per-seed finals and aggregates over the seeds that did not diverge (with the left-out ones named).

    Success is success at the end of the rollout (AUC too, as the paper); ``final_success_once`` is the reference's
    other rate (success at any step), recorded beside it when the curves have it.
    """
    import numpy as np

    succ, ret = np.asarray(curves.success), np.asarray(curves.ret)
    div = np.asarray(curves.diverged, bool)
    ok = ~div
    labels = labels or [f"seed_{i}" for i in range(len(div))]
    agg = {}
    if ok.any():
        agg = {
            "final_success_mean": float(succ[ok, -1].mean()),
            "final_return_mean": float(ret[ok, -1].mean()),
            "best_success_mean": float(succ[ok].max(axis=1).mean()),
            "auc_success_mean": float(
                np.trapezoid(succ[ok], np.asarray(curves.env_step), axis=1).mean() / max(int(curves.env_step[-1]), 1)
            ),
        }
    once = getattr(curves, "success_once", None)
    if once is not None:
        once = np.asarray(once)
        agg["final_success_once"] = [float(x) for x in once[:, -1]]
        if ok.any():
            agg["final_success_once_mean"] = float(once[ok, -1].mean())
    return {
        "seeds": len(div),
        "seeds_in_aggregates": int(ok.sum()),
        "diverged_seeds": [labels[i] for i in np.nonzero(div)[0]],
        "final_success": [float(x) for x in succ[:, -1]],
        "final_return": [float(x) for x in ret[:, -1]],
        "best_success": [float(x) for x in succ.max(axis=1)],
        **agg,
    }
