"""``constants_{robot}.json``: controller, simulation, joint, link and task-object constants read off the live
ManiSkill objects (what the MJX ports take their numbers from). Runs under the ManiSkill venv, as
``generate_reference.py``.
"""

from __future__ import annotations

import json

import mani_skill
import numpy as np
import sapien
import torch
from maniskill_record import FIXTURES, REPO, ROBOTS, TASKS, joint_names, link_names, make_env, np1


def jsonable(x):
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, sapien.Pose):
        return {"p": jsonable(x.p), "q_wxyz": jsonable(x.q)}
    return x


def material_dict(m):
    return {"static_friction": m.static_friction, "dynamic_friction": m.dynamic_friction, "restitution": m.restitution}


def shape_dict(s):
    d = {"type": type(s).__name__, "local_pose": jsonable(s.local_pose), "material": material_dict(s.physical_material)}
    for attr in ("half_size", "radius", "half_length", "scale"):
        if hasattr(s, attr):
            d[attr] = jsonable(getattr(s, attr))
    if hasattr(s, "vertices"):
        v = np.asarray(s.vertices)
        d["n_vertices"] = int(v.shape[0])
        d["vertices_aabb"] = [v.min(0).tolist(), v.max(0).tolist()]
    try:
        d["collision_groups"] = list(s.collision_groups)
    except Exception:
        pass
    try:
        d["contact_offset"], d["rest_offset"] = s.contact_offset, s.rest_offset
        d["patch_radius"], d["min_patch_radius"] = s.patch_radius, s.min_patch_radius
    except Exception:
        pass
    return d


def body_dict(b):
    d = {"mass": b.mass, "inertia_diag": jsonable(b.inertia), "cmass_local_pose": jsonable(b.cmass_local_pose)}
    for attr in ("disable_gravity", "linear_damping", "angular_damping", "kinematic"):
        if hasattr(b, attr):
            d[attr] = jsonable(getattr(b, attr))
    d["collision_shapes"] = [shape_dict(s) for s in b.collision_shapes]
    return d


def gen_constants(robot):
    out = {
        "robot": robot,
        "robot_uids": ROBOTS[robot],
        "maniskill_version": mani_skill.__version__,
        "sapien_version": sapien.__version__,
    }
    env = make_env("PickCube-v1", robot)
    env.reset(seed=0)
    u = env.unwrapped
    a = u.agent
    art = a.robot
    out["sim_freq"], out["control_freq"] = u.sim_freq, u.control_freq
    out["sim_config"] = jsonable(u.sim_config.dict()) if hasattr(u.sim_config, "dict") else str(u.sim_config)
    out["joint_names"] = joint_names(u)
    out["link_names"] = link_names(u)
    out["joint_limits"] = jsonable(np1(art.get_qlimits()))
    out["root_pose_after_reset"] = jsonable(np1(art.pose.raw_pose))
    out["keyframes"] = {k: {"qpos": jsonable(v.qpos), "pose": jsonable(v.pose)} for k, v in a.keyframes.items()}
    out["ee_link_name"] = a.ee_link_name
    out["balance_passive_force_note"] = (
        "ManiSkill's CombinedController default balance_passive_force=True is "
        "implemented on CPU by disabling gravity on every robot link"
    )
    out["robot_links_gravity_disabled"] = [bool(link._objs[0].disable_gravity) for link in art.get_links()]
    # controllers
    ctrl = {}
    for uid, c in a.controller.controllers.items():
        cfg = c.config
        cd = {
            "class": type(c).__name__,
            "joint_names": [j.name for j in c.joints],
            "active_joint_indices": jsonable(c.active_joint_indices),
        }
        for f in (
            "lower",
            "upper",
            "stiffness",
            "damping",
            "force_limit",
            "friction",
            "normalize_action",
            "use_delta",
            "use_target",
            "interpolate",
            "drive_mode",
            "mimic",
        ):
            if hasattr(cfg, f):
                cd[f] = jsonable(getattr(cfg, f))
        cd["action_low"] = jsonable(c.single_action_space.low)
        cd["action_high"] = jsonable(c.single_action_space.high)
        if hasattr(c, "action_space_low"):
            cd["unnormalized_low"] = jsonable(c.action_space_low)
            cd["unnormalized_high"] = jsonable(c.action_space_high)
        ctrl[uid] = cd
    out["pd_joint_vel_controllers"] = ctrl
    out["action_space_low"] = jsonable(u.action_space.low)
    out["action_space_high"] = jsonable(u.action_space.high)
    # joints as PhysX reports them after the controller set the drives
    px_names = {id(link._objs[0]): link.name for link in art.get_links()}  # PhysX names are "scene-0-<robot>_<link>"

    def lname(link):
        return None if link is None else px_names.get(id(link), link.name)

    joints = {}
    for j in art.get_active_joints():
        pj = j._objs[0]
        joints[j.name] = {
            "type": pj.type,
            "stiffness": pj.stiffness,
            "damping": pj.damping,
            "force_limit": pj.force_limit,
            "friction": pj.friction,
            "armature": jsonable(pj.armature),
            "drive_mode": str(pj.drive_mode),
            "limits": jsonable(pj.limit),
            "parent_link": lname(pj.parent_link),
            "child_link": lname(pj.child_link),
            "pose_in_parent": jsonable(pj.pose_in_parent),
            "pose_in_child": jsonable(pj.pose_in_child),
        }
    out["active_joints"] = joints
    all_j = []
    for j in art.get_joints():
        pj = j._objs[0]
        all_j.append(
            {
                "name": j.name,
                "type": pj.type,
                "parent_link": lname(pj.parent_link),
                "child_link": lname(pj.child_link),
                "pose_in_parent": jsonable(pj.pose_in_parent),
                "pose_in_child": jsonable(pj.pose_in_child),
            }
        )
    out["all_joints"] = all_j
    out["links"] = {link.name: body_dict(link._objs[0]) for link in art.get_links()}
    out["articulation_solver"] = {}
    pa = art._objs[0]
    for attr in ("sleep_threshold", "solver_position_iterations", "solver_velocity_iterations"):
        if hasattr(pa, attr):
            out["articulation_solver"][attr] = jsonable(getattr(pa, attr))
    if robot == "xarm6":
        out["robotiq_closed_loop_note"] = (
            "the inner finger pad is tied to the inner knuckle by two PhysX drives "
            "(scene.create_drive) with all linear limits 0, created in "
            "XArm6Robotiq._after_loading_articulation; see the p_f/p_p offsets there"
        )
    env.close()
    # task objects
    tasks = {}
    for task in TASKS:
        env = make_env(task, robot)
        env.reset(seed=0)
        u = env.unwrapped
        td = {"obs_dim": int(env.observation_space.shape[-1]), "action_dim": int(u.action_space.shape[-1])}
        for name, actor in u.scene.actors.items():
            ad = {"body_type": actor.px_body_type}
            comp = actor._objs[0].find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
            if comp is not None:
                ad["collision_shapes"] = [shape_dict(s) for s in comp.collision_shapes]
                if hasattr(comp, "mass"):
                    ad.update(
                        {
                            "mass": comp.mass,
                            "inertia_diag": jsonable(comp.inertia),
                            "cmass_local_pose": jsonable(comp.cmass_local_pose),
                        }
                    )
                for attr in ("linear_damping", "angular_damping", "disable_gravity"):
                    if hasattr(comp, attr):
                        ad[attr] = jsonable(getattr(comp, attr))
            ad["pose_after_reset_seed0"] = jsonable(np1(actor.pose.raw_pose))
            td["actor__" + name] = ad
        for attr in (
            "cube_half_size",
            "goal_thresh",
            "goal_radius",
            "cube_spawn_half_size",
            "cube_spawn_center",
            "max_goal_height",
            "robot_init_qpos_noise",
        ):
            if hasattr(u, attr):
                td[attr] = jsonable(getattr(u, attr))
        td["reward_normalizer"] = {"PickCube-v1": 5, "PushCube-v1": 4, "StackCube-v1": 8}[task]
        tasks[task] = td
        env.close()
    out["tasks"] = tasks
    try:
        m = u.scene.px.default_physical_material if hasattr(u.scene.px, "default_physical_material") else None
        out["default_material"] = (
            material_dict(m) if m is not None else jsonable(u.sim_config.default_materials_config.dict())
        )
    except Exception:
        out["default_material"] = jsonable(u.sim_config.default_materials_config.dict())
    FIXTURES.mkdir(parents=True, exist_ok=True)
    path = FIXTURES / f"constants_{robot}.json"
    path.write_text(json.dumps(out, indent=1, default=str))
    print(f"wrote {path.relative_to(REPO)}")
