"""The shared tabletop scene and its MJX physics (ManiSkill's ``TableSceneBuilder`` + cubes).

Scene facts (ManiSkill 3.0.1, ``utils/scene_builder/table/scene_builder.py``, ``utils/building``):
  * the table's collision box has its top at z = 0 and spans x in [-1.329, 1.089], y in [-0.6045, 0.6045]
    (half sizes 1.209, 0.6045 after the 90 degree yaw, centred at x = -0.12).  We model its top as a plane
    at z = 0: the cubes and the gripper never leave the table in these tasks, and plane-box contacts are far
    cheaper in MJX than box-box.  (ManiSkill's ground plane at z = -0.92 is therefore irrelevant.)
  * cubes: half size 0.02, density 1000 -> 0.064 kg, SAPIEN's default material (friction 0.3).
  * fingers: ManiSkill's "gripper" material, friction 2.0.  PhysX combines frictions by averaging, so a
    finger-cube contact has friction (2.0 + 0.3) / 2 = 1.15; we set that on the explicit contact pair.
  * 100 Hz physics (dt = 0.01), 20 Hz control -> 5 substeps per env step.

Speed: every collision geom has contype = conaffinity = 0 and contacts are listed as explicit ``<pair>``s:
finger tips / palm vs each cube, cube vs table, cube vs cube, finger tips / palm vs table.  MJX evaluates
every candidate pair every substep, so this list *is* the collision cost.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco

from envs.robots.base import RobotSpec, fmt

CUBE_HALF_SIZE = 0.02
CUBE_MASS = 1000.0 * (2 * CUBE_HALF_SIZE) ** 3  # 0.064 kg
DEFAULT_FRICTION = 0.3
FINGER_FRICTION = 2.0
SIM_DT = 0.01
SUBSTEPS = 5


@dataclasses.dataclass(frozen=True)
class PhysicsOptions:
    """MJX solver/contact knobs.  The defaults are the cheapest setting found that passes every parity gate
    on both robots (``envs/validation/physics_settings.json``): 2 Newton / 2 line-search iterations and the 24
    deepest contacts.  On an H100 they made PickCube-Panda at 4096 envs 2.26x faster than 4 / 8 with all 56
    contacts (217k vs 96k env steps/s, ``benchmarks/results/env_throughput.json``).

    Attributes:
      iterations / ls_iterations: Newton solver iterations and line-search iterations.
      solver: "Newton" or "CG".
      cone: "pyramidal" (cheaper in MJX) or "elliptic" (isotropic friction, as PhysX's; the xArm6 scenes start from
        it through ``RobotSpec.physics_defaults``: lab/notes/xarm6_gripper.md).
      impratio: MuJoCo's ratio of frictional to normal constraint impedance. With elliptic cones, above 1 it
        makes friction stiffer than the soft normal contact, i.e. less creep of a held cube through the pads
        (PhysX friction does not creep; see lab/notes/xarm6_gripper.md).  With
        pyramidal cones MJX divides every pyramid edge's regulariser by it (``_efc_contact_pyramidal``), so the
        normal direction stiffens with the friction (measured: *The drift follows the squeeze* in those notes).
      finger_condim: 3 (sliding friction) or 4 (adds torsional friction, cf. PhysX patch friction on the
        Panda fingers: ``patch_radius=0.1``).
      torsional: torsional friction length for condim 4.
      solref / solimp: contact softness (MuJoCo soft contacts; PhysX contacts are rigid, so we keep them
        stiff: time constant 2 dt, the smallest MuJoCo allows).
      table_contacts_for_gripper: also collide finger tips and palm with the table.
      max_contact_points: keep only this many contacts per step, the deepest (MJX's
        ``max_contact_points`` numeric; -1 keeps all). Fewer contacts mean fewer constraint rows to solve;
        contacts beyond the ones touching are inactive anyway, so a limit above the number that can
        touch at once changes nothing.
      sticky_grasp: apply the robot's sticking-friction model for a cube held between both pads where the robot
        has one (``RobotSpec.sticky_grasp``: the xArm6's Robotiq; ``envs.tasks.grasp``); False: MuJoCo's
        soft friction alone.
      grasp_drift: apply the robot's squeeze-driven arm load where it has one (``RobotSpec.grasp_drift``: the
        xArm6); False: none.
      finger_solimp / table_solimp: the solimp of the finger-cube and the cube-table pairs alone (empty: ``solimp``).
        What-if knobs for the pads-on-top PushCube contacts (lab/notes/xarm6_gripper.md, *holdout2*): PhysX's pads
        yield into the cube while its table holds, which asks for softer finger-cube than cube-table contacts.
      finger_solref / table_solref: the same pairs' solref (time constant, damping ratio; empty: ``solref``), the
        damping side of the same what-if (*Pads jammed on the table*).
      loop_solimp / loop_solref: the softness of the robot's closed-linkage equalities (the Robotiq's four-bar
        ``connect``s; empty: the robot's own, near-rigid).  loop_yield_above: radians; a linkage side further than
        this off its manifold is left to the equality alone, where every substep projects the others back onto it
        (``LinkageServo.project``).  0 (the default): every side is projected; with a soft loop, a threshold lets a
        loaded four-bar yield as PhysX's does (*A yielding loop*); 1e-9 projects none.
      gripper_table_solreffriction: the solref of the friction rows of the gripper-table pairs (MuJoCo's pair
        ``solreffriction``; empty: their solref). Negative numbers set stiffness / damping directly, e.g.
        ``0:-1000``: a sliding friction ten times more damped than the default (b ~ 101 / s), towards PhysX's
        rigid friction (*A yielding loop*: MJX's pads slide on the table with ~0.2 N per newton of load, PhysX's 1.15).
    """

    iterations: int = 2
    ls_iterations: int = 2
    solver: str = "Newton"
    cone: str = "pyramidal"
    impratio: float = 1.0
    finger_condim: int = 3
    torsional: float = 0.005
    solref: tuple = (0.02, 1.0)
    solimp: tuple = (0.95, 0.99, 0.001, 0.5, 2.0)
    table_contacts_for_gripper: bool = True
    max_contact_points: int = 24
    sticky_grasp: bool = True
    grasp_drift: bool = True
    finger_solimp: tuple = ()
    table_solimp: tuple = ()
    finger_solref: tuple = ()
    table_solref: tuple = ()
    loop_solimp: tuple = ()
    loop_solref: tuple = ()
    loop_yield_above: float = 0.0
    gripper_table_solreffriction: tuple = ()

    def __post_init__(self):
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"bad physics setting cone={self.cone!r}: want 'pyramidal' or 'elliptic'")
        if not self.impratio > 0:
            raise ValueError(f"bad physics setting impratio={self.impratio!r}: want a ratio > 0")
        for kind, size, fields in (("solimp", 5, "dmin:dmax:width:mid:power"), ("solref", 2, "timeconst:dampratio")):
            # the per-pair and loop ones may be empty: the global one (the robot's own for the loop)
            for name in (kind, f"finger_{kind}", f"table_{kind}", f"loop_{kind}"):
                value = getattr(self, name)
                if len(value) not in ((size,) if name == kind else (0, size)):
                    raise ValueError(f"bad physics setting {name}={value!r}: want {size} numbers ({fields})")
        if len(self.gripper_table_solreffriction) not in (0, 2):
            raise ValueError(
                f"bad physics setting gripper_table_solreffriction={self.gripper_table_solreffriction!r}: "
                "want 2 numbers (timeconst:dampratio, or -stiffness:-damping)"
            )
        if not self.loop_yield_above >= 0:
            raise ValueError(f"bad physics setting loop_yield_above={self.loop_yield_above!r}: want radians >= 0")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


_BOOL_WORDS = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


def parse_physics(text: str) -> dict:
    """``"iterations=2,ls_iterations=2"`` -> {"iterations": 2, "ls_iterations": 2}: PhysicsOptions overrides
    for command lines (tuples as ``solref=0.02:1.0``); unknown names or values of the wrong type raise
    ``ValueError``."""
    fields = {f.name: f for f in dataclasses.fields(PhysicsOptions)}
    defaults, out = PhysicsOptions(), {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"bad physics setting {item!r}: want NAME=VALUE with NAME one of {', '.join(fields)}")
        kind = type(getattr(defaults, key))
        try:
            if kind is bool:
                out[key] = _BOOL_WORDS[value.lower()]
            elif kind is tuple:  # solref=0.02:1.0
                out[key] = tuple(float(x) for x in value.split(":"))
            else:
                out[key] = kind(value)
        except (ValueError, KeyError):
            raise ValueError(f"bad physics setting {item!r}: {key} takes a {kind.__name__}") from None
    PhysicsOptions(**out)  # and whatever PhysicsOptions itself rejects
    return out


def _pair(
    g1: str,
    g2: str,
    friction: float,
    condim: int,
    opts: PhysicsOptions,
    torsional: float = 0.005,
    solimp: tuple = (),
    solref: tuple = (),
    solreffriction: tuple = (),
) -> str:
    return (
        f'<pair geom1="{g1}" geom2="{g2}" condim="{condim}" '
        f'friction="{fmt((friction, friction, torsional, 1e-4, 1e-4))}" '
        f'solref="{fmt(solref or opts.solref)}" solimp="{fmt(solimp or opts.solimp)}"'
        + (f' solreffriction="{fmt(solreffriction)}"' if solreffriction else "")
        + "/>"
    )


def build_scene_xml(robot: RobotSpec, cubes: Sequence[str], opts: PhysicsOptions, goal: bool = True) -> str:
    """MJCF for robot + table plane + free cubes (+ a mocap goal marker, which lives in ``mjx.Data`` so
    that brax's ``AutoResetWrapper`` restores it together with the physics)."""
    finger_mu = 0.5 * (FINGER_FRICTION + DEFAULT_FRICTION)
    cube_bodies = "".join(
        f'<body name="{c}" pos="0 0 {CUBE_HALF_SIZE}"><freejoint name="{c}"/>'
        f'<geom name="{c}" type="box" size="{fmt([CUBE_HALF_SIZE] * 3)}" mass="{CUBE_MASS:.10g}" '
        f'contype="0" conaffinity="0" rgba="{"1 0 0 1" if i == 0 else "0 1 0 1"}"/></body>'
        for i, c in enumerate(cubes)
    )
    goal_body = (
        '<body name="goal" mocap="true"><site name="goal" size="0.025" rgba="0 1 0 0.3"/></body>' if goal else ""
    )
    pairs = []
    fingers = [g for gs in robot.finger_geoms for g in gs]
    for c in cubes:
        pairs.append(_pair(c, "table", DEFAULT_FRICTION, 3, opts, solimp=opts.table_solimp, solref=opts.table_solref))
        for g in fingers:
            pairs.append(
                _pair(g, c, finger_mu, opts.finger_condim, opts, opts.torsional, opts.finger_solimp, opts.finger_solref)
            )
        for g in robot.gripper_geoms:
            pairs.append(_pair(g, c, DEFAULT_FRICTION, 3, opts))
    for i, a in enumerate(cubes):
        for b in cubes[i + 1 :]:
            pairs.append(_pair(a, b, DEFAULT_FRICTION, 3, opts))
    if opts.table_contacts_for_gripper:
        gt = opts.gripper_table_solreffriction
        for g in fingers:
            pairs.append(_pair(g, "table", finger_mu, 3, opts, solreffriction=gt))
        for g in robot.gripper_geoms:
            pairs.append(_pair(g, "table", DEFAULT_FRICTION, 3, opts, solreffriction=gt))
    return f"""<mujoco model="{robot.name}_{"_".join(cubes)}">
  <compiler angle="radian" autolimits="true"/>
  {f"<asset>{robot.mjcf_asset()}</asset>" if robot.mjcf_asset else ""}
  <option timestep="{SIM_DT}" integrator="Euler" solver="{opts.solver}" iterations="{opts.iterations}"
          ls_iterations="{opts.ls_iterations}" cone="{opts.cone}" impratio="{opts.impratio:g}" gravity="0 0 -9.81">
    <flag eulerdamp="disable" frictionloss="disable" actuation="disable"
          clampctrl="disable" refsafe="enable" contact="enable"/>
  </option>
  <worldbody>
    <geom name="table" type="plane" size="0 0 1" contype="0" conaffinity="0" rgba="0.8 0.7 0.6 1"/>
    <frame pos="{fmt(robot.base_pos)}">{robot.mjcf_body()}</frame>
    {cube_bodies}
    {goal_body}
  </worldbody>
  {f"<equality>{robot.mjcf_equality()}</equality>" if robot.mjcf_equality else ""}
  {
        f'<custom><numeric name="max_contact_points" data="{opts.max_contact_points}"/></custom>'
        if opts.max_contact_points > 0
        else ""
    }
  <contact>
    {chr(10).join("    " + p for p in pairs)}
  </contact>
</mujoco>"""


def build_model(
    robot: RobotSpec, cubes: Sequence[str], opts: PhysicsOptions = PhysicsOptions(), goal: bool = True
) -> mujoco.MjModel:
    """Compiles the scene MJCF into a ``mujoco.MjModel`` (MJX takes it from there); ``opts.loop_solimp`` /
    ``loop_solref`` replace the softness of every equality (the robot's closed linkages are the scene's only ones)."""
    m = mujoco.MjModel.from_xml_string(build_scene_xml(robot, cubes, opts, goal))
    if opts.loop_solimp:
        m.eq_solimp[:] = opts.loop_solimp
    if opts.loop_solref:
        m.eq_solref[:] = opts.loop_solref
    return m
