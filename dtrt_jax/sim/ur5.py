"""The UR5 (CB-series) arm built in code with `mujoco.MjSpec`, and its DH kinematics in JAX.

Kinematics are UR's published standard DH parameters; a joint i frame follows
``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, so q = 0 is the DH zero configuration and the base frame is
the world frame. Each MuJoCo link body sits at the DH frame i-1 and carries the hinge about its z axis; the
constant part ``Tz(d_i) Tx(a_i) Rx(alpha_i)`` is the pose of the next body in it. The site ``ee`` is the DH
tool frame (frame 6, the flange).

Below the flange: the FT300S force/torque sensor body (75 mm diameter, 37.5 mm), then the handle body, a
capsule the human grasps. The site ``ft`` is at the handle body's origin, the sensing plane, and the
``force``/``torque`` sensors there measure what the handle (and whatever pulls on it) exerts through the
sensor (MuJoCo's convention: the force the child subtree receives from its parent, in the site frame).

Masses are UR's published link masses; centres of mass are UR's published values (in the DH frame of each
link); inertias are those of solid cylinders of each link's size about its centre of mass (UR does not
publish them). Collision geometry is capsules (and one sphere for the sensor), and only the arm-vs-obstacle
pairs collide (contype/conaffinity), so MJX computes few contacts.

Obstacles are mocap bodies (pose in Data, so a batch of scenes vmaps over Data only): vertical capsules of
two classes (low, high); body ``obstacle{i}`` has class ``i % 2``.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import mujoco
import numpy as np

from dtrt_jax.config import UR5Config

# UR5 (CB3) standard DH parameters, m and rad (UR: "DH parameters for calculations of kinematics and
# dynamics").
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASS = (3.7, 8.393, 2.33, 1.219, 1.219, 0.1879)
# Centre of mass of each link in its own DH frame i (UR's published values), m.
LINK_COM = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
TORQUE_LIMIT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
"""N m per joint (base, shoulder, elbow: size 3 joints; wrists: size 1)"""
JOINT_RANGE = (-2 * math.pi, 2 * math.pi)
"""every UR5 joint turns +-360 deg"""
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINK_NAMES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)

# Real-geometry offsets along the joint axes that the DH model folds into d4 (0.13585 - 0.1197 + 0.093):
# the upper arm sits 0.136 m along the shoulder axis, the forearm 0.016 m.
_UPPER_ARM_OFFSET = 0.13585
_FOREARM_OFFSET = 0.13585 - 0.1197

FT_RADIUS = 0.0375
FT_THICKNESS = 0.0375

# Collision bits: the arm (contype 2) only meets obstacles (conaffinity 2); the floor is 4 when enabled.
_ARM_BITS = 2
_FLOOR_BITS = 4

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
"""the fixed tool orientation of the pHRC task: tool z axis pointing down (flange rotated pi about x)"""

Q_SEED = np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, -math.pi / 2])
"""a joint configuration on the elbow-up, wrist-down branch, used to seed the IK of a task's start"""

ARM_COLLISION_GEOMS = ("upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3", "ft_sensor", "handle")
HUMAN_WATCHED_GEOMS = ("wrist_1", "wrist_2", "wrist_3", "ft_sensor", "handle")
"""the parts whose extent along the path the simulated human watches while passing an obstacle"""


def tool_geometry(cfg: UR5Config = UR5Config()) -> dict[str, float]:
    """Dimensions the simulated human plans with: how far the tool reaches below the flange (along the tool
    axis, m) and the largest radius of the wrist/sensor/handle stack (m)."""
    below = FT_THICKNESS + cfg.handle_length + 2 * cfg.handle_radius
    return {"below": below, "radius": 0.045}


def _rx_quat(alpha: float) -> list[float]:
    return [math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0]


def _rx(alpha: float) -> np.ndarray:
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _cylinder_inertia(mass: float, radius: float, length: float, axis: np.ndarray) -> np.ndarray:
    """Inertia (3, 3) of a solid cylinder about its centre, its axis along the unit vector ``axis``."""
    i_ax = 0.5 * mass * radius**2
    i_perp = mass * (3 * radius**2 + length**2) / 12.0
    a = axis / np.linalg.norm(axis)
    return i_perp * np.eye(3) + (i_ax - i_perp) * np.outer(a, a)


def _set_inertia(body, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    body.mass = mass
    body.ipos = com
    body.fullinertia = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    body.explicitinertial = True


# Per link: (collision/visual capsule ends in body coordinates, radius, collides, inertia cylinder radius,
# inertia cylinder length, inertia axis in body coordinates). Body i sits at DH frame i-1 (rotated by q_i).
def _link_shapes() -> list[tuple]:
    d, a = DH_D, DH_A
    return [
        (((0, 0, 0), (0, 0, d[0])), 0.06, False, 0.06, 0.12, (0, 0, 1)),
        (((0, 0, _UPPER_ARM_OFFSET), (a[1], 0, _UPPER_ARM_OFFSET)), 0.055, True, 0.05, 0.425, (1, 0, 0)),
        (((0, 0, _FOREARM_OFFSET), (a[2], 0, _FOREARM_OFFSET)), 0.045, True, 0.04, 0.392, (1, 0, 0)),
        (((0, 0, _FOREARM_OFFSET - 0.02), (0, 0, d[3])), 0.045, True, 0.04, 0.12, (0, 0, 1)),
        (((0, 0, 0), (0, 0, d[4])), 0.045, True, 0.04, 0.12, (0, 0, 1)),
        (((0, 0, 0), (0, 0, d[5] - 0.02)), 0.04, True, 0.0375, 0.03, (0, 0, 1)),
    ]


def make_spec(n_obstacles: int | None = None, cfg: UR5Config = UR5Config()) -> mujoco.MjSpec:
    """The UR5 + FT sensor + handle + floor + obstacle bodies as an (uncompiled) `mujoco.MjSpec`."""
    n_obs = cfg.n_obstacles if n_obstacles is None else n_obstacles
    if n_obs < 0:
        raise ValueError(f"n_obstacles must be >= 0, got {n_obs}")
    spec = mujoco.MjSpec()
    spec.modelname = "ur5_phrc"
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.degree = False  # joint ranges below are in radians
    opt = spec.option
    opt.timestep = cfg.timestep
    integrators = {
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
    }
    if cfg.integrator not in integrators:
        raise ValueError(f"UR5Config.integrator must be one of {sorted(integrators)}, got {cfg.integrator!r}")
    opt.integrator = integrators[cfg.integrator]
    opt.iterations = cfg.solver_iterations
    opt.ls_iterations = cfg.ls_iterations
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    for name in ("kp", "kv", "armature", "joint_damping"):
        if len(getattr(cfg, name)) != 6:
            raise ValueError(f"UR5Config.{name} needs 6 values (one per joint), got {getattr(cfg, name)}")

    world = spec.worldbody
    world.add_light(pos=[0.5, -0.5, 2.0], dir=[-0.2, 0.2, -1.0], diffuse=[0.8, 0.8, 0.8])
    # looking back at the robot across the task, world y to the right of the image
    world.add_camera(name="overview", pos=[1.5, 0.0, 1.1], xyaxes=[0, 1, 0, -0.6, 0, 0.8])
    floor_bits = _FLOOR_BITS if cfg.collide_floor else 0
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2.0, 2.0, 0.05],
        rgba=[0.85, 0.85, 0.8, 1],
        contype=0,
        conaffinity=floor_bits,
        condim=1,
    )
    world.add_geom(
        name="base",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.075, 0.02, 0],
        pos=[0, 0, 0.02],
        rgba=[0.3, 0.3, 0.35, 1],
        contype=0,
        conaffinity=0,
    )

    parent = world
    grey, blue = [0.7, 0.7, 0.72, 1], [0.25, 0.45, 0.7, 1]
    shapes = _link_shapes()
    for i in range(6):
        pos = [0.0, 0.0, 0.0] if i == 0 else [DH_A[i - 1], 0.0, DH_D[i - 1]]
        quat = [1.0, 0.0, 0.0, 0.0] if i == 0 else _rx_quat(DH_ALPHA[i - 1])
        body = parent.add_body(name=LINK_NAMES[i], pos=pos, quat=quat)
        body.gravcomp = 1.0
        lim = TORQUE_LIMIT[i]
        body.add_joint(
            name=JOINT_NAMES[i],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=list(JOINT_RANGE),
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=cfg.armature[i],
            damping=cfg.joint_damping[i],
            actfrcrange=[-lim, lim],
            actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            actgravcomp=True,
        )
        (p0, p1), radius, collides, ir, il, iax = shapes[i]
        bits = _ARM_BITS if collides else 0
        body.add_geom(
            name=["shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3"][i],
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[*p0, *p1],
            size=[radius, 0, 0],
            rgba=blue if i in (0, 3, 5) else grey,
            contype=bits | (floor_bits if i >= 3 else 0),
            conaffinity=0,
            condim=1,
        )
        # UR's CoM is given in DH frame i, which is at (a_i, 0, d_i) rotated by Rx(alpha_i) in this body.
        com = np.array([DH_A[i], 0.0, DH_D[i]]) + _rx(DH_ALPHA[i]) @ np.array(LINK_COM[i])
        _set_inertia(body, LINK_MASS[i], com, _cylinder_inertia(LINK_MASS[i], ir, il, np.array(iax, float)))
        parent = body

    # DH tool frame (frame 6) is at (a_6, 0, d_6) = (0, 0, d6) in the wrist-3 body, alpha_6 = 0.
    flange = [0.0, 0.0, DH_D[5]]
    parent.add_site(name="ee", pos=flange, size=[0.01, 0, 0], rgba=[1, 0, 0, 1])
    ft = parent.add_body(name="ft_sensor", pos=flange)
    # The controller knows its payload (sensor + handle), as a UR controller's payload setting does.
    ft.gravcomp = 1.0
    _set_inertia(
        ft,
        cfg.ft_mass,
        np.array([0, 0, FT_THICKNESS / 2]),
        _cylinder_inertia(cfg.ft_mass, FT_RADIUS, FT_THICKNESS, np.array([0.0, 0.0, 1.0])),
    )
    ft.add_geom(
        name="ft_sensor",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[FT_RADIUS, 0, 0],
        pos=[0, 0, FT_THICKNESS / 2],
        rgba=[0.15, 0.15, 0.15, 1],
        contype=_ARM_BITS | floor_bits,
        conaffinity=0,
        condim=1,
    )
    handle = ft.add_body(name="handle", pos=[0.0, 0.0, FT_THICKNESS])
    handle.gravcomp = 1.0
    hl, hr = cfg.handle_length, cfg.handle_radius
    _set_inertia(
        handle,
        cfg.handle_mass,
        np.array([0, 0, hr + hl / 2]),
        _cylinder_inertia(cfg.handle_mass, hr, hl + 2 * hr, np.array([0.0, 0.0, 1.0])),
    )
    handle.add_geom(
        name="handle",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, hr, 0, 0, hr + hl],
        size=[hr, 0, 0],
        rgba=[0.9, 0.55, 0.1, 1],
        contype=_ARM_BITS | floor_bits,
        conaffinity=0,
        condim=1,
    )
    handle.add_site(name="ft", pos=[0, 0, 0], size=[0.008, 0, 0], rgba=[0, 1, 0, 1])
    handle.add_site(name="grasp", pos=[0, 0, hr + hl / 2], size=[0.008, 0, 0], rgba=[0, 0, 1, 1])
    spec.add_sensor(
        name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft"
    )
    spec.add_sensor(
        name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft"
    )

    # Joint position servos: torque = kp (ctrl - q) - kv qd (the caller adds kv/kp * qd_cmd to ctrl for a
    # velocity feed-forward). Gravity compensation goes through the actuators (actgravcomp), and the joint's
    # actfrcrange clamps servo + gravity torque to UR's limits.
    for i in range(6):
        act = spec.add_actuator(name=f"servo_{JOINT_NAMES[i]}", target=JOINT_NAMES[i])
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm = [cfg.kp[i]] + [0.0] * 9
        act.biasprm = [0.0, -cfg.kp[i], -cfg.kv[i]] + [0.0] * 7
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    r = cfg.obstacle_radius
    for i in range(n_obs):
        half = cfg.obstacle_half_length[i % 2]
        ob = world.add_body(name=f"obstacle{i}", pos=[0.0, 0.0, -10.0], mocap=True)
        ob.add_geom(
            name=f"obstacle{i}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[r, half, 0],
            rgba=[0.8, 0.2, 0.2, 1] if i % 2 else [0.9, 0.6, 0.2, 1],
            contype=0,
            conaffinity=_ARM_BITS,
            condim=1,
        )
    return spec


def make_model(n_obstacles: int | None = None, cfg: UR5Config = UR5Config()) -> mujoco.MjModel:
    """Compile the UR5 pHRC model (see the module docstring); ``n_obstacles`` defaults to the config's."""
    return make_spec(n_obstacles, cfg).compile()


class ModelIndex:
    """Ids and addresses in a compiled model that the simulator reads (plain ints / numpy arrays)."""

    def __init__(self, m: mujoco.MjModel):
        def bid(name):
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if i < 0:
                raise ValueError(f"model has no body {name!r}")
            return i

        def gid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.ee_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
        self.ft_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft")
        self.grasp_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "grasp")
        self.handle_body = bid("handle")
        self.force_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")])
        self.torque_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")])
        self.handle_mass = float(m.body_subtreemass[self.handle_body])
        self.arm_geoms = np.array([gid(n) for n in ARM_COLLISION_GEOMS])
        self.n_obstacles = int(m.nmocap)
        self.obstacle_geoms = np.array([gid(f"obstacle{i}") for i in range(self.n_obstacles)], dtype=int)
        self.obstacle_radius = (
            np.array(m.geom_size[self.obstacle_geoms, 0]) if self.n_obstacles else np.zeros(0)
        )
        self.obstacle_half = (
            np.array(m.geom_size[self.obstacle_geoms, 1]) if self.n_obstacles else np.zeros(0)
        )
        self.kp = np.array(m.actuator_gainprm[:, 0])
        self.kv = -np.array(m.actuator_biasprm[:, 2])


# --------------------------------------------------------------------------------------------------------
# DH kinematics in JAX (the robot controller's own model: what a real UR5 controller computes from encoders)
# --------------------------------------------------------------------------------------------------------


def _dh_transform(q, d, a, alpha):
    """Rz(q) Tz(d) Tx(a) Rx(alpha) as a (4, 4) array."""
    cq, sq = jnp.cos(q), jnp.sin(q)
    ca, sa = math.cos(alpha), math.sin(alpha)
    zero, one = jnp.zeros_like(q), jnp.ones_like(q)
    return jnp.stack(
        [
            jnp.stack([cq, -sq * ca, sq * sa, a * cq]),
            jnp.stack([sq, cq * ca, -cq * sa, a * sq]),
            jnp.stack([zero, sa * one, ca * one, d * one]),
            jnp.stack([zero, zero, zero, one]),
        ]
    )


def dh_frames(q: jnp.ndarray) -> jnp.ndarray:
    """Frames 0..6 of the DH chain: q (6,) rad -> (7, 4, 4), frame 0 = base = world."""
    frames = [jnp.eye(4, dtype=q.dtype)]
    for i in range(6):
        frames.append(frames[-1] @ _dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]))
    return jnp.stack(frames)


def fk(q: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Tool (flange) pose: q (6,) -> (position (3,) m, rotation (3, 3))."""
    t = dh_frames(q)[-1]
    return t[:3, 3], t[:3, :3]


def fk_jacobian(q: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Tool pose and geometric Jacobian: q (6,) -> (p (3,), R (3, 3), J (6, 6)), J = [J_v; J_w] with column
    i = [z_{i-1} x (p - o_{i-1}); z_{i-1}] (world frame)."""
    frames = dh_frames(q)
    p, rot = frames[-1, :3, 3], frames[-1, :3, :3]
    z = frames[:6, :3, 2]
    o = frames[:6, :3, 3]
    jv = jnp.cross(z, p[None, :] - o)
    return p, rot, jnp.concatenate([jv.T, z.T], axis=0)


def orientation_error(rot: jnp.ndarray, rot_des: jnp.ndarray) -> jnp.ndarray:
    """Rotation-vector-like error (3,) that drives ``rot`` to ``rot_des``: 0.5 sum_i r_i x r_des_i (small-angle
    exact to first order; the task holds the orientation, so errors stay small)."""
    return 0.5 * jnp.sum(jnp.cross(rot.T, rot_des.T), axis=0)


def dls_ik_step(
    q: jnp.ndarray, p_des: jnp.ndarray, rot_des: jnp.ndarray, damping: float, iterations: int
) -> jnp.ndarray:
    """Damped-least-squares differential IK: ``iterations`` updates dq = J^T (J J^T + lambda^2 I)^-1 e with
    e = [p_des - p(q); orientation error], warm-started at q (6,). Returns q (6,)."""
    eye = jnp.eye(6, dtype=q.dtype)
    for _ in range(iterations):
        p, rot, jac = fk_jacobian(q)
        err = jnp.concatenate([p_des - p, orientation_error(rot, rot_des)])
        q = q + jac.T @ jnp.linalg.solve(jac @ jac.T + (damping**2) * eye, err)
    return q


def solve_ik(
    p_des: jnp.ndarray, rot_des: jnp.ndarray, q_seed: jnp.ndarray, iterations: int = 60, damping: float = 1e-3
) -> jnp.ndarray:
    """Full IK by iterated DLS from a seed (used once per episode for the start configuration)."""
    import jax

    def body(_, q):
        return dls_ik_step(q, p_des, rot_des, damping, 1)

    return jax.lax.fori_loop(0, iterations, body, q_seed)
