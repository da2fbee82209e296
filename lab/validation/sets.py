"""Every set of recorded ManiSkill demos by name, for the lab's investigations: the package's two
(``envs/validation/fixtures``, the set the ports were developed against, and ``envs/validation/holdout``) and the
three held-out sets recorded after them, kept here. Each held-out set was written by
``envs/validation/generate_holdout.py --set NAME --out-dir DIR``; ``lab/notes/xarm6_gripper.md`` says what was
judged on which.

No dependencies: the scripts that run under the ManiSkill interpreter import it by path (``import sets``), the MJX
side as ``lab.validation.sets``.
"""

from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE = HERE.parents[1] / "envs" / "validation"

LAB_HELD_OUT = (
    "holdout2",  # seeds +10,000 over holdout's; its stiffer cube-table pair and the later what-ifs judged on it
    "holdout3",  # seeds +20,000, recorded after all of that: not tuned on
    "holdout4",  # seeds +30,000: the xArm6 demos of every task only, recorded after the last model change
)
# the package's held-out set first (seeds 3000-5999, every xArm6 kind; the gripper models were tuned on its PushCube
# demos), then the lab's
HELD_OUT_SETS = {"holdout": PACKAGE / "holdout", **{name: HERE / name for name in LAB_HELD_OUT}}
HELD_OUT = tuple(HELD_OUT_SETS)
# every set of recorded demos: the held-out sets and the fixtures the ports were tuned on
DEMO_SETS = {**HELD_OUT_SETS, "fixtures": PACKAGE / "fixtures"}
