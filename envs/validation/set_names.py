"""The held-out validation sets by name, in one place without dependencies: ``parity`` (the JAX side)
and the scripts that run under the ManiSkill interpreter (``maniskill_chaos``, ``maniskill_contacts``) all read it,
so a new set is one line here.  Each is a directory of ``envs/validation/`` that ``generate_holdout.py --set NAME``
writes; ``NOTES_xarm6_gripper.md`` says what was judged on which."""

HELD_OUT = (
    "holdout",  # new seeds (3000-5999), every xArm6 kind; the gripper models were tuned on its PushCube demos
    "holdout2",  # seeds +10,000; its stiffer cube-table pair and the later what-ifs judged on it
    "holdout3",  # seeds +20,000, recorded after all of that: not tuned on
    "holdout4",  # seeds +30,000: the xArm6 demos of every task only, recorded after the last model change
)
# sim_to_sim.py's closed-loop episodes use reset seeds from 100,000 up (SEED_BASE): a new set stays below that
