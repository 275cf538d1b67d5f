"""The TCP pose of a recorded frame, for ``python -m datasets_gen label``: read from a Cartesian state, or
computed by forward kinematics from joint positions through an MJCF model (``mujoco.mj_kinematics``).

Conventions (the env's, :mod:`lerobot_eam.envs.features`): the MJCF model's world frame *is* the
robot base frame (x forward, y left, z up, metres; the table top is z = 0); the TCP frame's +z
is the approach axis (straight down at a top-down grasp) and its yaw is the heading of its +x axis
in the base plane, radians (the fingers close along its y axis). A Cartesian state is one whose
dimensions are named ``x``, ``y``, ``z``, ``yaw`` (the generator's ``--record tcp``).

Without ``--mjcf``, a dataset the generator recorded with ``--record joints`` uses the repository's
own Panda model (``lerobot_eam.envs.scene``: joints ``robot:panda0_joint1..7``, site ``tcp``), so
the sim's datasets need no flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CARTESIAN_FIELDS = ("x", "y", "z", "yaw")
# A close whose TCP approach axis is further than this from straight down is no top-down grasp:
# EAM's (x, y, z, yaw) label cannot describe it (and its yaw is ill-defined near horizontal).
MAX_TILT_DEG = 30.0
BUILTIN_PANDA = "the repository's Panda model (lerobot_eam.envs.scene)"
JOINT_UNITS = ("rad", "deg")


class KinematicsError(ValueError):
    """The state cannot be turned into TCP poses (no usable MJCF, unknown joints or site); names the flag."""


@dataclass
class CartesianState:
    """TCP poses read from a state whose dimensions ``x, y, z, yaw`` are at ``dims``."""

    dims: tuple[int, int, int, int]
    source: str = "observation.state (Cartesian: x, y, z, yaw)"

    def pose(self, state: np.ndarray, check: bool = True) -> tuple[np.ndarray | None, str]:
        """[x, y, z, yaw] (base frame, m, rad) of one state vector, or (None, why not)."""
        p = np.asarray(state, dtype=np.float64)[list(self.dims)]
        if not np.all(np.isfinite(p)):
            return None, f"non-finite TCP state {p.tolist()}"
        return p, ""

    def describe(self) -> dict:
        return {"state": "cartesian", "dims": list(self.dims)}


@dataclass
class JointKinematics:
    """TCP poses by forward kinematics of ``model``: state dimension ``dims[i]`` is the position of joint
    ``joints[i]`` (rad or m; ``scale`` converts the state's unit), the TCP is ``offset_m`` from site ``site``
    (in its frame)."""

    model: object  # mujoco.MjModel
    joints: list[str]
    dims: list[int]
    site: str
    offset_m: np.ndarray
    source: str
    scale: np.ndarray = field(default=None)  # per joint: state value -> qpos (deg -> rad for hinges)

    def __post_init__(self) -> None:
        import mujoco

        m = self.model
        self._data = mujoco.MjData(m)
        self._adr = np.array([m.joint(j).qposadr[0] for j in self.joints])
        self._site = m.site(self.site).id
        limited = [bool(m.jnt_limited[m.joint(j).id]) for j in self.joints]
        self._ranges = [tuple(m.jnt_range[m.joint(j).id]) if lim else None for j, lim in zip(self.joints, limited, strict=True)]
        if self.scale is None:
            self.scale = np.ones(len(self.joints))

    def pose(self, state: np.ndarray, check: bool = True) -> tuple[np.ndarray | None, str]:
        """[x, y, z, yaw] (base frame, m, rad) of the TCP at one state vector, or (None, why not); ``check``:
        refuse joints outside their range and a TCP not pointing down (:data:`MAX_TILT_DEG`)."""
        import mujoco

        q = np.asarray(state, dtype=np.float64)[self.dims] * self.scale
        if not np.all(np.isfinite(q)):
            return None, f"non-finite joint positions {q.tolist()}"
        for name, value, rng in zip(self.joints, q, self._ranges, strict=True):
            # A real joint never leaves its range: a value outside it is another unit or another joint.
            if check and rng is not None and not rng[0] - 1e-3 <= value <= rng[1] + 1e-3:
                return None, (f"joint {name} = {value:.4g} is outside its range [{rng[0]:.4g}, {rng[1]:.4g}] in the MJCF "
                              "(another unit? --joint-units; another joint? --joints)")
        d = self._data
        d.qpos[:] = self.model.qpos0
        d.qpos[self._adr] = q
        mujoco.mj_kinematics(self.model, d)
        rot = d.site_xmat[self._site].reshape(3, 3)
        pos = d.site_xpos[self._site] + rot @ self.offset_m
        tilt = math.degrees(math.acos(float(np.clip(-rot[2, 2], -1.0, 1.0))))
        if check and tilt > MAX_TILT_DEG:
            return None, (f"the TCP's approach axis is {tilt:.0f} deg from straight down (at most {MAX_TILT_DEG:g}: EAM "
                          "labels top-down grasps; or --tcp-site is not a frame whose +z is the approach axis)")
        return np.array([pos[0], pos[1], pos[2], math.atan2(rot[1, 0], rot[0, 0])]), ""

    def describe(self) -> dict:
        return {"state": "joints", "mjcf": self.source, "joints": list(self.joints), "dims": [int(i) for i in self.dims],
                "tcp_site": self.site, "tcp_offset_m": [float(v) for v in self.offset_m]}


def cartesian_dims(state_names: list[str]) -> tuple[int, int, int, int] | None:
    """The indices of ``x, y, z, yaw`` among a state's dimension names, None unless all four are there."""
    if not all(n in state_names for n in CARTESIAN_FIELDS):
        return None
    return tuple(state_names.index(n) for n in CARTESIAN_FIELDS)


def builtin_panda_model():
    """The robot-only model of the env (the IK's): the Panda, its ``tcp`` site, no objects."""
    from lerobot_eam.envs.scene import SceneSpec, build_model
    from lerobot_eam.workspace import Workspace

    return build_model(SceneSpec(workspace=Workspace(), include_objects=False))


def load_mjcf(path: str):
    """``mujoco.MjModel`` of an MJCF file; a file that does not load is a :class:`KinematicsError` naming ``--mjcf``."""
    import mujoco

    p = Path(path)
    if not p.is_file():
        raise KinematicsError(f"--mjcf {path}: no such file; pass the robot's MJCF model (an .xml whose world frame is the "
                              "robot base frame)")
    try:
        return mujoco.MjModel.from_xml_path(str(p))
    except (ValueError, OSError) as e:
        raise KinematicsError(f"--mjcf {path} does not load in MuJoCo ({str(e).strip().splitlines()[0]}): fix the file or "
                              "pass another --mjcf") from None


def joint_kinematics(model, source: str, state_names: list[str], joints: str | None, site: str, offset_m: str,
                     units: str = "rad") -> JointKinematics:
    """:class:`JointKinematics` of ``model`` for a state named ``state_names``.

    ``joints``: comma-separated MJCF joint names of the state's first dimensions, in order; None: every
    state dimension named after a joint of the model (also with a ``.pos`` suffix, LeRobot's robots'
    naming). ``offset_m``: ``"dx,dy,dz"``, the TCP in ``site``'s frame, m. ``units``: the state's
    hinge-joint unit, ``rad`` or ``deg`` (slide joints are metres).
    """
    import mujoco

    hinge_type, slide_type = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
    movable = [model.joint(i).name for i in range(model.njnt) if int(model.jnt_type[i]) in (hinge_type, slide_type)]
    if joints:
        wanted = [j.strip() for j in joints.split(",") if j.strip()]
        unknown = [j for j in wanted if j not in movable]
        if unknown:
            raise KinematicsError(f"--joints {joints}: {unknown} are no hinge or slide joints of the MJCF model "
                                  f"({source}); its joints: {', '.join(movable)}")
        if len(wanted) > len(state_names):
            raise KinematicsError(f"--joints names {len(wanted)} joints but observation.state has {len(state_names)} "
                                  "dimensions: name one joint per leading state dimension")
        dims = list(range(len(wanted)))
    else:
        pairs = [(i, n.removesuffix(".pos") if n not in movable else n) for i, n in enumerate(state_names)]
        pairs = [(i, n) for i, n in pairs if n in movable]
        if not pairs:
            raise KinematicsError(
                f"no observation.state dimension is named after a joint of the MJCF model ({source}; state: "
                f"{', '.join(state_names)}; model joints: {', '.join(movable)}): pass --joints with the model's "
                "joint names of the state's first dimensions, in order (e.g. --joints joint1,joint2,...)")
        dims, wanted = [i for i, _ in pairs], [n for _, n in pairs]
    if site not in [model.site(i).name for i in range(model.nsite)]:
        sites = ", ".join(model.site(i).name for i in range(model.nsite)) or "none"
        raise KinematicsError(f"--tcp-site {site}: the MJCF model ({source}) has no such site (its sites: {sites}); pass "
                              "the site at (or --tcp-offset-m from) the grasp point between the fingers")
    try:
        offset = np.array([float(v) for v in offset_m.split(",")], dtype=np.float64)
    except ValueError:
        offset = np.zeros(0)
    if offset.shape != (3,):
        raise KinematicsError(f"--tcp-offset-m must be 'dx,dy,dz' in metres (the TCP in --tcp-site's frame), got {offset_m!r}")
    if units not in JOINT_UNITS:
        raise KinematicsError(f"--joint-units must be one of {JOINT_UNITS}, got {units!r}")
    hinge = np.array([int(model.jnt_type[model.joint(j).id]) == hinge_type for j in wanted])
    scale = np.where(hinge & (units == "deg"), math.pi / 180, 1.0)
    return JointKinematics(model, wanted, dims, site, offset, source, scale)


__all__ = [
    "BUILTIN_PANDA",
    "CARTESIAN_FIELDS",
    "MAX_TILT_DEG",
    "CartesianState",
    "JointKinematics",
    "KinematicsError",
    "builtin_panda_model",
    "cartesian_dims",
    "joint_kinematics",
    "load_mjcf",
]
