"""The package's held-out validation sets by name, in one place without dependencies: ``parity`` reads it, and so
can a script under the ManiSkill interpreter. Each is a directory of ``envs/validation/`` that ``generate_holdout.py
--set NAME`` writes, with seeds no model setting was tuned on; ``python -m envs.validation --set-dir DIR`` reports a
set kept elsewhere (the three recorded after this one are in ``lab/validation/``)."""

HELD_OUT = (
    "holdout",  # new seeds (3000-5999), every xArm6 kind; the gripper models were tuned on its PushCube demos
)
# sim_to_sim.py's closed-loop episodes use reset seeds from 100,000 up (SEED_BASE): a new set stays below that
