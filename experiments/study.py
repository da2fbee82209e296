"""Studies and the results ledger: the study runs as small arms whose tables accumulate in ``results/``.

A *study* is a small TOML file (``experiments/studies/*.toml``): variants x settings x seeds x one step budget
x one demo file. An *arm* is one variant in one setting with the study's seeds, steps and demos: the unit that
runs as one ``rdrl train`` job and is filed in the ledger as soon as it finishes, so work continues across
time-limited jobs and machines instead of restarting.

Ledger layout, per arm (``arm_paths``)::

    results/<study>/<task>-<robot>/<variant>.csv    the tidy table rdrl report reads
    results/<study>/<task>-<robot>/<variant>.json   how it was made: command, git commit, demo file hash,
                                                    device, precision, wall-clock, env-steps/s, updates/s

An arm's record counts only if it matches the study's current definition (seeds, steps, demo hash); a study
that changes its step budget or demos should get a new name (``..._v2``) rather than mixing arms.

An arm too long for the device time at hand runs seed by seed: its *parts* (``Arm.part(k)``: seed k of the
arm's seeds, with the key it has in the whole arm) are filed as ``<variant>.seed<k>.csv/.json`` and merged into
the arm's own table and record once every seed is in (``experiments.seed_parts``).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import pathlib
import re
import subprocess
import tomllib

from experiments.errors import CliError

REPO = pathlib.Path(__file__).resolve().parents[1]
STUDIES = REPO / "experiments" / "studies"
LEDGER = REPO / "results"
STUDY_KEYS = {
    "name",
    "description",
    "variants",
    "settings",
    "seeds",
    "seed",
    "steps",
    "demos",
    "demos_sha256",
    "train_args",
    "matmul_precision",
}
PRECISIONS = ("float32", "tensorfloat32", "bfloat16", "default")
PART_TAG = ".seed"  # a part's files and run directory: <variant>.seed<k>


@dataclasses.dataclass(frozen=True)
class Arm:
    """One variant in one setting, with the study's seeds, steps and demo file."""

    study: str
    variant: str
    task: str
    robot: str
    seeds: int
    steps: int
    seed: int = 0
    demos: str | None = None  # path relative to the repository root
    demos_sha256: str | None = None
    train_args: tuple = ()  # the study's extra rdrl train flags: they change results, so they are identity
    lane: int | None = None  # a part: only seed ``lane`` of the ``seeds`` (None: the whole arm)

    @property
    def uses_demos(self) -> bool:
        """Every variant but plain SAC reads the demos (prefill, aux-BC, pretraining, the mixers' BC prior)."""
        from rdrl_jax.variants.names import SAC

        return self.variant != SAC and self.demos is not None

    @property
    def setting(self) -> str:
        return f"{self.task}-{self.robot}"

    @property
    def label(self) -> str:
        return f"{self.setting}/{self.name}"

    @property
    def name(self) -> str:
        """The variant, or ``<variant>.seed<k>`` for a part: the ledger files' and run directory's name."""
        return self.variant if self.lane is None else f"{self.variant}{PART_TAG}{self.lane}"

    @property
    def run_seeds(self) -> int:
        """Seeds in the arm's program: all of them, or the one of a part."""
        return self.seeds if self.lane is None else 1

    def part(self, k: int) -> Arm:
        if not 0 <= k < self.seeds:
            raise CliError(f"{self.label}: seed index {k} is not one of its {self.seeds} seeds (0 .. {self.seeds - 1})")
        return dataclasses.replace(self, lane=k)

    @property
    def whole(self) -> Arm:
        return dataclasses.replace(self, lane=None)

    def identity(self) -> dict:
        """What must match for a ledger record to count as this arm (or part)."""
        ident = {
            "study": self.study,
            "variant": self.variant,
            "task": self.task,
            "robot": self.robot,
            "seeds": self.seeds,
            "seed": self.seed,
            "steps": self.steps,
            "demos_sha256": self.demos_sha256 if self.uses_demos else None,
            "train_args": list(self.train_args),
        }
        return ident if self.lane is None else {**ident, "seed_index": self.lane}


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    variants: tuple
    settings: tuple  # (task, robot) pairs
    seeds: int
    steps: int
    seed: int = 0
    demos: str | None = None
    demos_sha256: str | None = None
    description: str = ""
    train_args: tuple = ()  # extra rdrl train flags every arm gets, e.g. ("--compute-dtype", "float32")
    matmul_precision: str = "tensorfloat32"  # jax_default_matmul_precision of every arm, recorded per arm
    path: pathlib.Path | None = None

    def arms(self) -> list[Arm]:
        """Every arm, in the study's order: settings outer, variants inner (the queue order)."""
        return [
            Arm(self.name, v, t, r, self.seeds, self.steps, self.seed, self.demos, self.demos_sha256, self.train_args)
            for t, r in self.settings
            for v in self.variants
        ]


def sha256(path: pathlib.Path | str, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def load_study(path: str | pathlib.Path) -> Study:
    """Reads and checks a study file; a name without ``/`` or ``.toml`` is looked up in experiments/studies."""
    from experiments.sweep import parse_setting
    from rdrl_jax.variants.names import parse

    p = pathlib.Path(path)
    if not p.suffix and not p.exists():
        p = STUDIES / f"{path}.toml"
    if not p.is_file():
        known = ", ".join(sorted(f.stem for f in STUDIES.glob("*.toml"))) or "none"
        raise CliError(f"--study {path}: no such study file (studies in {STUDIES.relative_to(REPO)}: {known})")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise CliError(f"{p}: not valid TOML ({e})") from None
    unknown = set(raw) - STUDY_KEYS
    if unknown:
        raise CliError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}; valid: {', '.join(sorted(STUDY_KEYS))}")
    for key in ("name", "variants", "settings", "seeds", "steps"):
        if key not in raw:
            raise CliError(f"{p}: missing key {key!r}")
    if raw["variants"] == "all":  # the paper's whole grid, SAC first
        from rdrl_jax.variants import list_variants

        raw["variants"] = list_variants()
    if not isinstance(raw["variants"], list):
        raise CliError(f'{p}: variants must be a list of variant names or "all"')
    for v in raw["variants"]:
        try:
            parse(v)
        except ValueError as e:
            raise CliError(f"{p}: variant {v!r}: {str(e).splitlines()[0]}") from None
    if len(set(raw["variants"])) != len(raw["variants"]):
        raise CliError(f"{p}: a variant is listed twice")
    for key in ("seeds", "steps"):
        if not isinstance(raw[key], int) or raw[key] < 1:
            raise CliError(f"{p}: {key} must be a positive integer, got {raw[key]!r}")
    extra = raw.get("train_args", [])
    if not all(isinstance(a, str) for a in extra):
        raise CliError(f"{p}: train_args must be a list of strings (rdrl train flags)")
    precision = raw.get("matmul_precision", "tensorfloat32")
    if precision not in PRECISIONS:
        raise CliError(f"{p}: matmul_precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return Study(
        name=raw["name"],
        matmul_precision=precision,
        variants=tuple(raw["variants"]),
        settings=tuple(parse_setting(s) for s in raw["settings"]),
        seeds=raw["seeds"],
        steps=raw["steps"],
        seed=raw.get("seed", 0),
        demos=raw.get("demos"),
        demos_sha256=raw.get("demos_sha256"),
        description=raw.get("description", ""),
        train_args=tuple(extra),
        path=p,
    )


def check_demos(study: Study, arm: Arm | None = None) -> pathlib.Path | None:
    """The study's demo file, present and with the pinned hash; CliError otherwise (None when ``arm`` needs none)."""
    if study.demos is None or (arm is not None and not arm.uses_demos):
        return None
    path = REPO / study.demos
    if not path.is_file():
        raise CliError(
            f"study {study.name}: demo file {study.demos} is missing (the study file's comments and "
            "docs/usage.md say how to make it)"
        )
    if study.demos_sha256 and sha256(path) != study.demos_sha256:
        raise CliError(
            f"study {study.name}: {study.demos} does not have the pinned sha256 {study.demos_sha256[:12]}"
            "...; regenerate it with the recorded command or start a new study"
        )
    return path


# --- the ledger -----------------------------------------------------------------------------------------


def arm_paths(arm: Arm, ledger: pathlib.Path = LEDGER) -> tuple[pathlib.Path, pathlib.Path]:
    base = ledger / arm.study / arm.setting
    return base / f"{arm.name}.csv", base / f"{arm.name}.json"


def is_part_table(path: pathlib.Path) -> bool:
    """Whether a ledger table is one seed part's (``Arm.part``), not yet merged into its arm's."""
    return re.search(re.escape(PART_TAG) + r"\d+\.csv$", path.name) is not None


def write_atomic(path: pathlib.Path, data: str | bytes) -> None:
    """Writes ``path`` whole or not at all (a temporary file beside it, renamed): the ledger never holds half a
    table or record."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data) if isinstance(data, bytes) else tmp.write_text(data)
    os.replace(tmp, path)


def run_dir(arm: Arm, runs: pathlib.Path) -> pathlib.Path:
    """The arm's (or part's) ``rdrl train`` directory under ``runs``: its checkpoints, curves and stretch log."""
    return runs / arm.study / arm.setting / arm.name


def read_record(arm: Arm, ledger: pathlib.Path = LEDGER) -> dict | None:
    """The arm's ledger record if it exists and matches the arm's identity, else None."""
    table, meta = arm_paths(arm, ledger)
    if not (table.is_file() and meta.is_file()):
        return None
    try:
        record = json.loads(meta.read_text())
    except json.JSONDecodeError:
        return None
    return record if record.get("arm") == arm.identity() else None


def filed_parts(arm: Arm, ledger: pathlib.Path = LEDGER) -> list[int]:
    """The seeds of ``arm`` whose part (``experiments.seed_parts``) is in the ledger with a matching record."""
    return [k for k in range(arm.seeds) if read_record(arm.part(k), ledger) is not None]


def status(study: Study, ledger: pathlib.Path = LEDGER) -> tuple[list[Arm], list[Arm], list[Arm]]:
    """(done, stale, missing): stale arms have a record made under another definition (steps, seeds, demos)."""
    done, stale, missing = [], [], []
    for arm in study.arms():
        table, meta = arm_paths(arm, ledger)
        if read_record(arm, ledger) is not None:
            done.append(arm)
        elif table.exists() or meta.exists():
            stale.append(arm)
        else:
            missing.append(arm)
    return done, stale, missing


def git_state() -> dict:
    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    if os.environ.get("RDRL_GIT_COMMIT"):  # a copy of the tree elsewhere (a GPU machine) may carry stale git data
        return {"git_commit": os.environ["RDRL_GIT_COMMIT"], "git_dirty": None, "git_commit_from": "RDRL_GIT_COMMIT"}
    commit = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": commit, "git_dirty": bool(dirty) if dirty is not None else None}


def file_arm(
    arm: Arm,
    run_dir: pathlib.Path,
    command: list[str],
    ledger: pathlib.Path = LEDGER,
    extra: dict | None = None,
    config=None,
) -> tuple[pathlib.Path, pathlib.Path]:
    """Copies a finished run's table into the ledger with its sidecar (atomically: table, then record); ``config``:
    the arm's run config (``rdrl_jax.config.RunConfig``, ``arm_run.arm_config``), kept whole in the record."""
    import jax

    summary = json.loads((run_dir / "summary.json").read_text())
    if summary.get("env_steps", 0) < arm.steps:
        raise CliError(
            f"{run_dir}: the run reached {summary.get('env_steps')} of {arm.steps} env steps; "
            "finish it (--resume) before filing it"
        )
    table, meta = arm_paths(arm, ledger)
    table.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(table, (run_dir / "curves.csv").read_bytes())
    dev = jax.devices()[0]
    record = {
        "arm": arm.identity(),
        "command": command,
        **({} if config is None else {"config": config.as_dict()}),
        **git_state(),
        "demos": None
        if not arm.uses_demos
        else {"path": arm.demos, "sha256": arm.demos_sha256, **(summary.get("config", {}).get("demos") or {})},
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "devices": summary.get("devices"),
        "matmul_precision": str(jax.config.jax_default_matmul_precision or "default"),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax": jax.__version__,
        "wall_s": summary.get("wall_s_total", summary.get("wall_s")),
        "prepare_s": summary.get("prepare_s"),
        "env_steps_per_s": summary.get("env_steps_per_s_all_seeds"),
        "updates_per_s": summary.get("updates_per_s_all_seeds"),
        "auc_success_per_seed": summary.get("auc_success"),
        "final_success": summary.get("final_success"),
        "filed": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **(extra or {}),
    }
    write_atomic(meta, json.dumps(record, indent=2, default=str))
    return table, meta


def arms_table(study: Study, ledger: pathlib.Path = LEDGER):
    """One row per arm of ``study``: its ledger state and, for filed arms, AUC over seeds, wall-clock, device."""
    import numpy as np
    import pandas as pd

    done, stale, _ = status(study, ledger)
    rows = []
    for arm in study.arms():
        rec = read_record(arm, ledger) or {}
        auc = np.asarray(rec.get("auc_success_per_seed") or [], float)
        parts = filed_parts(arm, ledger) if not rec else []
        state = "filed" if arm in done else "stale" if arm in stale else "missing"
        rows.append(
            {
                "arm": arm.label,
                "state": f"{len(parts)}/{arm.seeds} seeds" if parts else state,
                "seeds": len(auc) or None,
                "auc_mean": round(float(auc.mean()), 1) if auc.size else None,
                "auc_std": round(float(auc.std()), 1) if auc.size else None,
                # the AUC as a fraction of the span's (success 1 from step 0): comparable across budgets
                "auc_frac": round(float(auc.mean()) / arm.steps, 3) if auc.size else None,
                "final_success": None
                if not rec.get("final_success")
                else round(float(np.mean(rec["final_success"])), 3),
                "wall_min": None if rec.get("wall_s") is None else round(rec["wall_s"] / 60.0, 1),
                "env_steps_per_s": rec.get("env_steps_per_s"),
                "updates_per_s": rec.get("updates_per_s"),
                "device": rec.get("device"),
            }
        )
    table = pd.DataFrame(rows)
    table["seeds"] = table["seeds"].astype("Int64")
    return table


SAC = "none-none-none-none"
PREFILL_BC = "demos-prefill-bc-none"


def ranking_text(table) -> str:
    """The filed arms ranked by mean AUC, beside the paper's claim (prefill + BC among the best, SAC last)."""
    filed = table[table.state == "filed"].sort_values("auc_mean", ascending=False)
    if filed.empty:
        return "No arm is filed yet."
    names = [a.split("/", 1)[1] for a in filed.arm]
    text = "Ranking by mean AUC: " + " > ".join(f"`{n}` ({f:.3f})" for n, f in zip(names, filed.auc_frac)) + "."
    claims = []
    if SAC in names and len(names) > 1:
        rank = names.index(SAC) + 1
        claims.append(
            f"SAC is last of {len(names)}, as the paper has it"
            if rank == len(names)
            else f"SAC ranks {rank} of {len(names)}: the paper has it last"
        )
    if PREFILL_BC in names and len(names) > 2:
        rank = names.index(PREFILL_BC) + 1
        claims.append(f"`{PREFILL_BC}` ranks {rank} of {len(names)} (the paper: among the best)")
    elif PREFILL_BC not in names:
        claims.append(f"`{PREFILL_BC}` (the paper: among the best) is not filed yet")
    return text + (" " + "; ".join(claims) + "." if claims else "")


def report_section(study_name: str, ledger: pathlib.Path | None):
    """The report section of a study's arms: which are in the ledger (with AUC over seeds), which are missing."""
    from experiments.report_render import Section

    s = load_study(study_name)
    table = arms_table(s, ledger or LEDGER)
    missing = table[table.state != "filed"].arm.tolist()

    def section(a) -> Section:  # a: the report's Analysis (unused: the ledger is the source)
        text = (
            f"Study `{s.name}`: {s.seeds} seeds x {s.steps:,} env steps per arm"
            + (f", demos `{s.demos}`" if s.demos else "")
            + f". {len(table) - len(missing)} of {len(table)} "
            "arms filed; AUC is the trapezoid of evaluation success over env steps, per seed, then mean and "
            "std over seeds; auc_frac is the mean AUC over the span's, the area success 1 from step 0 would "
            "give."
        )
        todo = (
            f"Missing: {', '.join(missing)} (`rdrl plan --study {s.name}` estimates them)."
            if missing
            else "Every arm is filed."
        )
        shown = table.astype(object).where(table.notna(), "-")
        return Section(f"Study {s.name}", [text + "\n", shown, "\n" + ranking_text(table) + "\n", "\n" + todo + "\n"])

    return section
