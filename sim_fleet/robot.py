"""MuJoCo models of the quadruped scouts, built in code from the example-robot-data URDFs.

The URDF is the one pinocchio loads (``agent.kinematics.RobotModel.load(name).urdf_path`` once that
module exists, else the file of the installed example-robot-data distribution), so that the agent's
kinematics and the simulator agree (a test checks foot positions to 1 mm).

``make_robot_spec`` returns an editable ``mujoco.MjSpec`` (free joint on the base, torque motors with
the URDF effort limits, foot friction, IMU and foot touch sensors, lunar gravity, implicitfast, 2 ms);
``make_world_spec`` adds a terrain (``Terrain.add_to_spec``) or a flat plane; ``RobotInfo`` holds the
per-robot numbers the controller needs (ids, addresses, mass, leg length, standing height), read once
from the compiled model.
"""

from __future__ import annotations

import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np

FEET: tuple[str, ...] = ("FL", "FR", "RL", "RR")
LEG_PARTS: tuple[str, ...] = ("hip", "thigh", "calf")
LUNAR_G = 1.62  # m/s²
TIMESTEP_S = 0.002


class TerrainLike(Protocol):
    def add_to_spec(self, spec: mujoco.MjSpec, friction: float = 0.8) -> None: ...


@dataclass(frozen=True)
class RobotConstants:
    """Static description of one robot of the registry (names and nominal posture)."""

    name: str
    base_body: str  # the URDF root link: pinocchio's free-flyer frame
    stand_q: tuple[float, float, float]  # hip, thigh, calf (rad), nominal stance posture
    foot_radius_m: float | None = None  # replace the foot collision geoms by spheres of this radius

    def joint_name(self, foot: str, part: str) -> str:
        return f"{foot}_{part}_joint"

    def foot_body(self, foot: str) -> str:
        return f"{foot}_foot"


ROBOTS: dict[str, RobotConstants] = {
    "laikago": RobotConstants("laikago", "trunk", (0.0, 0.8, -1.5)),
    "a1": RobotConstants("a1", "base", (0.0, 0.8, -1.5)),
    "go2": RobotConstants("go2", "base", (0.0, 0.8, -1.5), foot_radius_m=0.022),
}


def _erd_robots_dir() -> Path:
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def urdf_path(name: str) -> Path:
    """The URDF file of robot ``name``: the agent's (pinocchio) file when available."""
    try:  # the agent's loader (RobotModel.load uses the same function)
        from agent.kinematics import urdf_path_of

        return Path(urdf_path_of(name))
    except ImportError:
        pass
    path = _erd_robots_dir() / f"{name}_description" / "urdf" / f"{name}.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"no URDF for robot {name!r} at {path}")
    return path


def urdf_effort_limits(path: Path) -> dict[str, float]:
    """Joint name -> effort limit (N·m) of the URDF's revolute joints."""
    out: dict[str, float] = {}
    for j in ET.parse(path).getroot().iter("joint"):
        lim = j.find("limit")
        if j.get("type") in ("revolute", "continuous") and lim is not None and lim.get("effort"):
            out[str(j.get("name"))] = float(str(lim.get("effort")))
    return out


def make_robot_spec(
    name: str = "laikago",
    gravity: float = LUNAR_G,
    foot_friction: float = 0.8,
    timestep: float = TIMESTEP_S,
) -> mujoco.MjSpec:
    """An editable MuJoCo spec of robot ``name`` (not yet compiled, no terrain)."""
    consts = ROBOTS[name]
    path = urdf_path(name)
    spec = mujoco.MjSpec.from_file(str(path))
    spec.compiler.fusestatic = False  # else the trunk is fused into the world body
    spec.compiler.discardvisual = True
    robots_dir = _erd_robots_dir()
    for mesh in spec.meshes:  # package://example-robot-data/robots/... -> absolute path
        if "robots/" in mesh.file and not Path(mesh.file).is_file():
            mesh.file = str(robots_dir / mesh.file.split("robots/", 1)[1])
    spec.modelname = name
    spec.option.gravity = [0.0, 0.0, -gravity]
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST

    base = spec.body(consts.base_body)
    base.add_freejoint(name="root")
    base.add_site(name="imu", pos=[0.0, 0.0, 0.0])

    for geom in spec.geoms:  # robot geoms touch the terrain only (no self-collision)
        geom.contype = 1
        geom.conaffinity = 0
    efforts = urdf_effort_limits(path)
    for foot in FEET:
        body = spec.body(consts.foot_body(foot))
        if consts.foot_radius_m is not None:
            for g in list(body.geoms):
                spec.delete(g)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[consts.foot_radius_m, 0, 0],
                          contype=1, conaffinity=0)
        for g in body.geoms:
            g.name = f"{foot}_foot_geom"
            g.friction = [foot_friction, 0.005, 0.0001]
            g.condim = 3
        radius = body.geoms[0].size[0]
        body.add_site(name=f"{foot}_foot_site", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                      size=[1.5 * radius, 0, 0])
        for part in LEG_PARTS:
            jname = consts.joint_name(foot, part)
            lim = efforts[jname]
            spec.add_actuator(name=f"{foot}_{part}_motor", target=jname,
                              trntype=mujoco.mjtTrn.mjTRN_JOINT, ctrllimited=True,
                              ctrlrange=[-lim, lim])
    sens = mujoco.mjtSensor
    site = mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(name="imu_acc", type=sens.mjSENS_ACCELEROMETER, objtype=site, objname="imu")
    spec.add_sensor(name="imu_gyro", type=sens.mjSENS_GYRO, objtype=site, objname="imu")
    spec.add_sensor(name="imu_quat", type=sens.mjSENS_FRAMEQUAT, objtype=site, objname="imu")
    for foot in FEET:
        spec.add_sensor(name=f"{foot}_touch", type=sens.mjSENS_TOUCH, objtype=site,
                        objname=f"{foot}_foot_site")
    return spec


def add_flat_ground(spec: mujoco.MjSpec, friction: float = 0.8) -> None:
    """A plain plane at z = 0 (used when no terrain object is given)."""
    spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[50, 50, 0.1],
                            friction=[friction, 0.005, 0.0001])


def make_world_spec(
    name: str = "laikago",
    terrain: TerrainLike | None = None,
    gravity: float = LUNAR_G,
    friction: float = 0.8,
) -> mujoco.MjSpec:
    """Robot + terrain in one spec (the terrain's geoms go into the robot spec's worldbody)."""
    spec = make_robot_spec(name, gravity=gravity, foot_friction=friction)
    if terrain is None:
        add_flat_ground(spec, friction)
    else:
        terrain.add_to_spec(spec, friction=friction)
    return spec


@dataclass(frozen=True)
class RobotInfo:
    """Numbers and indices of a compiled robot model, in the FL, FR, RL, RR leg order."""

    name: str
    mass_kg: float
    base_body: int
    foot_bodies: np.ndarray  # (4,) body ids
    foot_geoms: np.ndarray  # (4,) geom ids
    foot_radius_m: float
    qpos_adr: np.ndarray  # (4, 3) qpos addresses of hip, thigh, calf
    dof_adr: np.ndarray  # (4, 3) dof addresses
    act_ids: np.ndarray  # (4, 3) actuator ids
    tau_max: np.ndarray  # (4, 3) N·m
    hip_b: np.ndarray  # (4, 3) hip-joint positions in the base frame
    foot_stand_b: np.ndarray  # (4, 3) foot centres in the base frame at stand_q
    leg_length_m: float  # thigh + calf length
    stand_height_m: float  # base origin above the ground at stand_q (flat ground, level base)
    stand_q: np.ndarray  # (12,) qpos of the joints at stand, in MuJoCo order
    inertia_b: np.ndarray  # (3, 3) whole-body rotational inertia about the CoM at stand, base frame
    com_offset_b: np.ndarray  # (3,) CoM in the base frame at stand
    joint_names: tuple[str, ...]  # MuJoCo order of the 12 leg joints (qpos[7:])
    sensor_adr: dict[str, int]
    gravity: float

    @classmethod
    def from_model(cls, model: mujoco.MjModel, name: str) -> RobotInfo:
        c = ROBOTS[name]
        bid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        base = bid(c.base_body)
        foot_b = np.array([bid(c.foot_body(f)) for f in FEET])
        foot_g = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{f}_foot_geom")
                           for f in FEET])
        jid = [[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, c.joint_name(f, p))
                for p in LEG_PARTS] for f in FEET]
        qadr = np.array([[model.jnt_qposadr[j] for j in row] for row in jid])
        dadr = np.array([[model.jnt_dofadr[j] for j in row] for row in jid])
        aid = np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{f}_{p}_motor")
                         for p in LEG_PARTS] for f in FEET])
        tau_max = model.actuator_ctrlrange[aid, 1].copy()
        data = mujoco.MjData(model)
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        for leg in range(4):
            data.qpos[qadr[leg]] = c.stand_q
        mujoco.mj_forward(model, data)
        hip_b = data.xpos[model.jnt_bodyid[[row[0] for row in jid]]].copy()
        thigh_b = data.xpos[model.jnt_bodyid[[row[1] for row in jid]]]
        calf_b = data.xpos[model.jnt_bodyid[[row[2] for row in jid]]]
        feet_b = data.xpos[foot_b].copy()
        leg_len = float(np.mean(np.linalg.norm(calf_b - thigh_b, axis=1)
                                + np.linalg.norm(feet_b - calf_b, axis=1)))
        radius = float(model.geom_size[foot_g[0], 0])
        mass = float(model.body_subtreemass[base])
        com = data.subtree_com[base].copy()
        # whole-body inertia about the CoM (base frame = world at this pose)
        inertia = np.zeros((3, 3))
        for b in range(1, model.nbody):
            rot = data.ximat[b].reshape(3, 3)
            ib = rot @ np.diag(model.body_inertia[b]) @ rot.T
            d = data.xipos[b] - com
            inertia += ib + model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
        sadr = {model.sensor(i).name: int(model.sensor_adr[i]) for i in range(model.nsensor)}
        names = tuple(model.joint(j).name for j in range(model.njnt)
                      if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE)
        return cls(
            name=name, mass_kg=mass, base_body=base, foot_bodies=foot_b, foot_geoms=foot_g,
            foot_radius_m=radius, qpos_adr=qadr, dof_adr=dadr, act_ids=aid, tau_max=tau_max,
            hip_b=hip_b, foot_stand_b=feet_b, leg_length_m=leg_len,
            stand_height_m=float(-feet_b[:, 2].mean() + radius), stand_q=data.qpos[7:].copy(),
            inertia_b=inertia, com_offset_b=com, joint_names=names, sensor_adr=sadr,
            gravity=float(-model.opt.gravity[2]),
        )


def build_world(
    name: str = "laikago",
    terrain: TerrainLike | None = None,
    gravity: float = LUNAR_G,
    friction: float = 0.8,
) -> tuple[mujoco.MjModel, RobotInfo]:
    """Compile robot + terrain; return the model and its ``RobotInfo``."""
    model = make_world_spec(name, terrain, gravity, friction).compile()
    return model, RobotInfo.from_model(model, name)


def robot_names() -> list[str]:
    return list(ROBOTS)


def describe(info: RobotInfo) -> dict[str, Any]:
    """A small summary for logs."""
    return {"robot": info.name, "mass_kg": round(info.mass_kg, 3),
            "leg_length_m": round(info.leg_length_m, 3),
            "stand_height_m": round(info.stand_height_m, 3)}
