"""Investigations of the MJX ports against ManiSkill that each answered one question (the evidence is in
``lab/notes/xarm6_gripper.md``), and the held-out sets recorded after the product's own (``sets``).

The reusable harness they build on stays in the package: ``envs.validation`` (``python -m envs.validation``, the
parity measurements, the ManiSkill recorders, the sim-to-sim check).
"""
