"""The one scene builder: Franka Panda (gymnasium-robotics assets), table, cameras, objects.

The Panda model files are read from the installed ``gymnasium_robotics`` package at run time
(they are Apache-2.0 but not ours to copy). Its ``assets.xml`` sets ``meshdir`` relative to the
*including* file, so the scene XML is written into a temporary directory that holds a
``franka_assets`` symlink to the package folder (an in-memory assets dict fails: collision and
visual meshes share base names).

Frames: the robot base sits at the world origin, so the world frame *is* the robot base frame
(x forward, y left, z up, metres). The table top is the plane z = 0.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_eam.envs.finger_pads import add_finger_pads, stiffen_finger_servos
from lerobot_eam.envs.grasp_geometry import GRIPPER_OPENING_M, OBJECT_HALF_SIZES_M
from lerobot_eam.envs.perspective import PerspectiveCamera
from lerobot_eam.envs.tasks import PATCH_THICKNESS_M, TASK_BLOCKS, goal_patch_half_m, is_pick_place
from lerobot_eam.marker_board import MarkerBoard
from lerobot_eam.workspace import IMAGE_SIZE_PX, Workspace

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
FINGER_MAX_OPENING_M = GRIPPER_OPENING_M / 2  # per finger; ctrl range of the finger actuators (0.04 m)

# TCP between the finger pads: 0.0429 m beyond site `end_effector` along its +z (measured in
# gymnasium-robotics' Panda model); `end_effector` sits at z = 0.210 in panda0_link7.
TCP_OFFSET_IN_LINK7_M = 0.210 + 0.0429

# Park pose: TCP at (0.142, 0, 0.474) m pointing down, whole arm outside the top camera's view.
PARK_QPOS = np.array([0.0, -1.25, 0.0, -2.45, 0.0, -0.3708, 0.0])

TABLE_TOP_Z_M = 0.0
TOP_CAMERA_HEIGHT_M = 1.5
# With the perspective camera as "top", the orthographic one stays in the scene under this name
# (a reference view of the same scene, e.g. for checking a rectification against it).
ORTHOGRAPHIC_CAMERA = "top_orthographic"
# The marker board (``markers=True``) is a visual-only box this thick on the table top: its printed
# surface, where the calibration points are, is this high above the table.
MARKER_BOARD_THICKNESS_M = 0.0005
MARKER_TEXTURE_PX_PER_SQUARE = 160

TARGET_RGBA = (0.85, 0.12, 0.1, 1.0)
TARGET_MASS_KG = 0.1
# Pick-and-place scenes (lerobot_eam.envs.tasks): the movable cubes beside the red target, blue then
# yellow, of the target's mass; the flat goal patch, green. The robot's visible geoms go to this
# geom group, which the home view's render hides (what the parked arm outside the view gives at reset).
BLOCK_RGBA = ((0.1, 0.35, 0.85, 1.0), (0.95, 0.8, 0.1, 1.0))
GOAL_PATCH_RGBA = (0.1, 0.7, 0.2, 1.0)
ROBOT_HIDEABLE_GROUP = 2
# Distractor colours: none of them is the target's red, so the task stays well defined.
DISTRACTOR_PALETTE = (
    (0.1, 0.35, 0.85, 1.0),
    (0.1, 0.7, 0.2, 1.0),
    (0.95, 0.8, 0.1, 1.0),
    (0.6, 0.2, 0.75, 1.0),
    (0.1, 0.75, 0.8, 1.0),
    (0.95, 0.5, 0.1, 1.0),
    (0.9, 0.9, 0.9, 1.0),
)


@dataclass(frozen=True)
class SceneSpec:
    """What to put into the scene.

    Attributes:
        workspace: the top camera is aligned to this rectangle (base frame).
        target_half_size_m: half extents (along object x, y, z) of the target box.
        num_distractors: number of distractor bodies (boxes and cylinders, sized at reset).
        include_objects: False builds the robot-only model the IK solver uses.
        wrist_camera: add an eye-in-hand camera on the hand.
        top_camera: the perspective camera named ``"top"`` (the orthographic one is then
            :data:`ORTHOGRAPHIC_CAMERA`); None: the orthographic camera is ``"top"``.
        markers: a calibration board lying on the table (visual only: nothing collides with it).
        blocks: movable 4 cm cubes ``block_<i>`` beside the target (pick-and-place tasks).
        goal_patch_half_m: half extents (x, y) of the flat, visual-only goal patch ``goal_patch``
            (posed at reset), metres; None: none.
        hideable_robot: put the robot's visible geoms into :data:`ROBOT_HIDEABLE_GROUP`, so that a
            render can leave the arm out.
        finger_pads: flat pads on the fingers' inner faces (:mod:`lerobot_eam.envs.finger_pads`), for holding
            an object through a transport and a wrist turn (pick-and-place scenes).
    """

    workspace: Workspace
    target_half_size_m: tuple[float, float, float] = OBJECT_HALF_SIZES_M["cube"]
    num_distractors: int = 0
    include_objects: bool = True
    wrist_camera: bool = False
    render_width_px: int = 256
    render_height_px: int = 256
    top_camera: PerspectiveCamera | None = None
    markers: MarkerBoard | None = None
    blocks: int = 0
    goal_patch_half_m: tuple[float, float] | None = None
    hideable_robot: bool = False
    finger_pads: bool = False

    @classmethod
    def for_env(cls, config) -> SceneSpec:
        """The scene of a :class:`~lerobot_eam.envs.configuration.PandaGraspConfig`."""
        ws = config.workspace
        return cls(
            workspace=ws,
            target_half_size_m=config.object_half_size_m,
            num_distractors=config.distractors,
            # The random start pose is checked against the wrist camera's view, rendered or not.
            wrist_camera=config.wrist_camera or config.start_pose == "random",
            render_width_px=config.render_size,
            render_height_px=config.render_size,
            top_camera=PerspectiveCamera.from_config(config),
            markers=env_marker_board(ws) if config.markers else None,
            blocks=TASK_BLOCKS.get(config.task, 0),
            goal_patch_half_m=goal_patch_half_m(config.task, config.object_half_size_m, OBJECT_HALF_SIZES_M["cube"]),
            hideable_robot=is_pick_place(config.task),
            finger_pads=is_pick_place(config.task),
        )


def env_marker_board(ws: Workspace) -> MarkerBoard:
    """The board ``markers=True`` lays on the table: the default layout, centred on the workspace."""
    cx, cy = ws.center_m
    return MarkerBoard(centre_x_m=cx, centre_y_m=cy, surface_z_m=TABLE_TOP_Z_M + MARKER_BOARD_THICKNESS_M)


def franka_assets_dir() -> str:
    """Directory of the Panda model files inside the installed gymnasium-robotics package."""
    # find_spec locates the package without importing it (its __init__ registers dozens of envs
    # and prints a deprecation banner).
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium-robotics is not installed: `pip install gymnasium-robotics>=1.4.2`")
    path = os.path.join(spec.submodule_search_locations[0], "envs", "assets", "kitchen_franka", "franka_assets")
    if not os.path.isfile(os.path.join(path, "chain.xml")):
        raise FileNotFoundError(
            f"Franka Panda model files not found at {path}: install gymnasium-robotics>=1.4.2 "
            "(`pip install gymnasium-robotics`)"
        )
    return path


def _top_camera_xml(ws: Workspace, name: str = "top") -> str:
    cx, cy = ws.center_m
    # Orthographic: fovy is the view *height* in metres, so the image is exactly the workspace.
    # xyaxes: at yaw 0 image right = base -y, image up = base +x; a yaw turns both about +z.
    yaw = ws.camera_yaw_rad
    right = (np.sin(yaw), -np.cos(yaw), 0.0)
    up = (np.cos(yaw), np.sin(yaw), 0.0)
    if abs(ws.size_m[0] - ws.size_m[1]) > 1e-9 or ws.height_px != ws.width_px:
        raise ValueError(
            "the top camera needs a square workspace and a square image (Assumption 1: the image is "
            f"exactly the workspace); got {ws.size_m} m and {ws.height_px}x{ws.width_px} px"
        )
    return (
        f'<camera name="{name}" mode="fixed" projection="orthographic" fovy="{ws.size_m[0]}" '
        f'pos="{cx} {cy} {TOP_CAMERA_HEIGHT_M}" '
        f'xyaxes="{right[0]:.9f} {right[1]:.9f} 0 {up[0]:.9f} {up[1]:.9f} 0"/>'
    )


def _perspective_camera_xml(camera: PerspectiveCamera, size_px: int) -> str:
    # MuJoCo renders the ideal pinhole over the field the recorded (distorted) image needs.
    _, fov = camera.render_geometry(size_px)
    pos = " ".join(f"{v:.9f}" for v in camera.position_m)
    quat = " ".join(f"{v:.12f}" for v in camera.mujoco_quat())
    return f'<camera name="top" mode="fixed" pos="{pos}" quat="{quat}" fovy="{fov:.9f}"/>'


def _cameras_xml(spec: SceneSpec) -> str:
    ws = spec.workspace
    if spec.top_camera is None:
        return _top_camera_xml(ws)
    return _perspective_camera_xml(spec.top_camera, ws.height_px) + _top_camera_xml(ws, ORTHOGRAPHIC_CAMERA)


def _marker_xml(board: MarkerBoard, texture_path: str) -> tuple[str, str]:
    """(asset, geom) XML of the board. The texture's columns run along the box's local +x and its
    rows up along local +y, so the box turns a quarter less than the board for the printed up to
    point along the board's yaw."""
    half_z = board.surface_z_m / 2 - TABLE_TOP_Z_M / 2
    asset = (
        f'<asset><texture name="marker_board" type="2d" file="{texture_path}"/>'
        '<material name="marker_board" texture="marker_board" specular="0" shininess="0" reflectance="0"/></asset>'
    )
    geom = (
        f'<geom name="marker_board" type="box" material="marker_board" contype="0" conaffinity="0" '
        f'pos="{board.centre_x_m} {board.centre_y_m} {TABLE_TOP_Z_M + half_z}" size="{board.side_m / 2} {board.side_m / 2} {half_z}" '
        f'euler="0 0 {np.radians(board.yaw_deg) - np.pi / 2:.12f}"/>'
    )
    return asset, geom


def _scene_xml(spec: SceneSpec, marker_texture_path: str | None = None) -> str:
    ws = spec.workspace
    marker_asset, marker_geom = _marker_xml(spec.markers, marker_texture_path) if spec.markers else ("", "")
    top_render_px = spec.top_camera.render_geometry(ws.height_px)[0] if spec.top_camera else 0
    objects = []
    if spec.include_objects:
        objects.append(_box_body_xml("target", ws.center_m, spec.target_half_size_m, TARGET_RGBA))
        for i in range(spec.blocks):
            # Parked off the table until reset places them, like the distractors.
            objects.append(_box_body_xml(f"block_{i}", (2.0 + 0.2 * i, -2.0), OBJECT_HALF_SIZES_M["cube"], BLOCK_RGBA[i]))
        if spec.goal_patch_half_m is not None:
            # Visual only (contype = conaffinity = 0): nothing rests on it or grasps it.
            px, py = spec.goal_patch_half_m
            objects.append(
                f'<geom name="goal_patch" type="box" size="{px} {py} {PATCH_THICKNESS_M / 2}" '
                f'pos="{ws.center_m[0]} {ws.center_m[1]} {TABLE_TOP_Z_M + PATCH_THICKNESS_M / 2}" '
                f'rgba="{" ".join(map(str, GOAL_PATCH_RGBA))}" contype="0" conaffinity="0"/>'
            )
        for i in range(spec.num_distractors):
            # Alternate boxes and cylinders; their sizes and colours are set at every reset.
            kind = "box" if i % 2 == 0 else "cylinder"
            size = "0.02 0.02 0.02" if kind == "box" else "0.02 0.02"
            # Park distractors far off the table until reset places them.
            objects.append(
                f'<body name="distractor_{i}" pos="{2.0 + 0.2 * i} 2.0 0.02">'
                f'<freejoint name="distractor_{i}_joint"/>'
                f'<geom name="distractor_{i}_geom" type="{kind}" size="{size}" rgba="0.5 0.5 0.5 1" mass="0.1"/>'
                f"</body>"
            )
    cx, cy = ws.center_m
    table_half = max(ws.size_m) / 2 + 0.15
    return f"""
<mujoco model="eam_panda_grasp">
  <include file="franka_assets/assets.xml"/>
  <compiler angle="radian" autolimits="true"/>
  <!-- Elliptic friction cone with impratio 10 is what keeps a grasped object from sliding out:
       with MuJoCo's default cone a held box slides out of the fingers, gravity compensation or
       not. -->
  <option timestep="0.002" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <visual>
    <!-- No shadows, no multisampling: software rendering is far cheaper, images stay crisp. -->
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(spec.render_width_px, ws.width_px, IMAGE_SIZE_PX, top_render_px)}" offheight="{max(spec.render_height_px, ws.height_px, IMAGE_SIZE_PX, top_render_px)}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  {marker_asset}
  <worldbody>
    <light name="sun" directional="true" pos="0.5 0 3" dir="0 0 -1" diffuse="0.4 0.4 0.4" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.25 0.25 0.28 1"/>
    <geom name="table" type="box" pos="{cx} {cy} {TABLE_TOP_Z_M - 0.02}" size="{table_half} {table_half} 0.02"
          rgba="0.42 0.40 0.37 1" friction="1.0 0.005 0.0001"/>
    <geom name="robot_stand" type="box" pos="0 0 -0.02" size="0.12 0.12 0.02" rgba="0.3 0.3 0.3 1"/>
    <body name="robot_base" pos="0 0 {TABLE_TOP_Z_M}">
      <include file="franka_assets/chain.xml"/>
    </body>
    {marker_geom}
    {_cameras_xml(spec)}
    <camera name="overview" mode="fixed" pos="{cx + 0.9} {cy - 0.9} 0.9" xyaxes="0.707 0.707 0 -0.35 0.35 0.87" fovy="45"/>
    {"".join(objects)}
  </worldbody>
  <include file="franka_assets/actuator.xml"/>
</mujoco>
"""


def _box_body_xml(name: str, centre_xy_m, half_size_m, rgba) -> str:
    """A free box body ``name`` (joint ``<name>_joint``, geom ``<name>_geom``) resting on the table."""
    hx, hy, hz = half_size_m
    return (
        f'<body name="{name}" pos="{centre_xy_m[0]} {centre_xy_m[1]} {TABLE_TOP_Z_M + hz}">'
        f'<freejoint name="{name}_joint"/>'
        f'<geom name="{name}_geom" type="box" size="{hx} {hy} {hz}" rgba="{" ".join(map(str, rgba))}" '
        f'mass="{TARGET_MASS_KG}" friction="1.0 0.005 0.0001" condim="4"/></body>'
    )


def set_box_size(
    model: mujoco.MjModel, geom: int, half_size_m, mass_kg: float | None = None, data: mujoco.MjData | None = None
) -> None:
    """Resize box geom ``geom`` of a compiled model to ``half_size_m`` (x, y, z), metres, consistently.

    MuJoCo reads a box's collision shape from ``geom_size``, but the broad phase uses
    ``geom_rbound`` / ``geom_aabb`` and the dynamics the body's inertia, all fixed at compile time:
    they are updated here. With ``mass_kg`` the geom is taken to be its body's only geom, centred
    on it: the body keeps that mass, its inertia becomes the box's, and ``mj_setConst`` recomputes
    the quantities derived from it. ``mj_setConst`` overwrites ``data`` (a scratch ``MjData`` if
    None): reset it afterwards.
    """
    half = np.asarray(half_size_m, dtype=np.float64)
    model.geom_size[geom] = half
    model.geom_rbound[geom] = float(np.linalg.norm(half))
    model.geom_aabb[geom, 3:] = half
    if mass_kg is not None:
        body = model.geom_bodyid[geom]
        sq = half**2
        model.body_mass[body] = mass_kg
        model.body_inertia[body] = mass_kg / 3.0 * np.array([sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1]])
        mujoco.mj_setConst(model, mujoco.MjData(model) if data is None else data)


def build_model(spec: SceneSpec) -> mujoco.MjModel:
    """Compile the scene into an ``MjModel`` (gravity-compensated robot, TCP site, cameras)."""
    assets = franka_assets_dir()
    with tempfile.TemporaryDirectory(prefix="eam_scene_") as tmp:
        os.symlink(assets, os.path.join(tmp, "franka_assets"))
        path = os.path.join(tmp, "scene.xml")
        texture = os.path.join(tmp, "marker_board.png") if spec.markers else None
        if texture:
            import cv2  # only a marker scene needs OpenCV

            cv2.imwrite(texture, spec.markers.image(MARKER_TEXTURE_PX_PER_SQUARE))
        with open(path, "w") as f:
            f.write(_scene_xml(spec, texture))
        mj_spec = mujoco.MjSpec.from_file(path)
        link7 = mj_spec.body("panda0_link7")
        # A site at the TCP lets IK and the metrics address it directly; same orientation as
        # `end_effector` (fingers open along its y axis).
        link7.add_site(name="tcp", pos=[0.0, 0.0, TCP_OFFSET_IN_LINK7_M], quat=_quat_z(-np.pi / 4), size=[0.005] * 3)
        if spec.wrist_camera:
            # Looks along the fingers (link7 +z), image up towards the hand's +x.
            link7.add_camera(name="wrist", pos=[0.06, 0.0, 0.14], quat=_wrist_quat(), fovy=70)
        if spec.finger_pads:
            add_finger_pads(mj_spec)
        for body in mj_spec.bodies:
            # Gravity compensation on the robot: without it the arm sags and the grasp slips.
            if body.name.startswith("panda0_"):
                body.gravcomp = 1.0
        model = mj_spec.compile()
    _stiffen_arm_servos(model)
    if spec.finger_pads:
        stiffen_finger_servos(model)
    if spec.hideable_robot:
        for g in range(model.ngeom):
            if model.body(model.geom_bodyid[g]).name.startswith("panda0_") and model.geom_group[g] == 0:
                model.geom_group[g] = ROBOT_HIDEABLE_GROUP
    return model


# The stock arm servos (kp 870/120, joint damping 100/10) lag the IK targets by centimetres at the
# speed limits and swing the hand off the straight line; these stiffer gains keep the TCP on the
# commanded line, so that the grasp lands where it was planned.
ARM_SERVO_KP = 3000.0
ARM_SERVO_KV = 100.0
ARM_JOINT_DAMPING = 20.0
ARM_FORCE_LIMITS_NM = (300.0,) * 4 + (100.0,) * 3


def _stiffen_arm_servos(model: mujoco.MjModel) -> None:
    for i, joint in enumerate(ARM_JOINTS):
        act = model.actuator(f"panda0_joint{i + 1}").id
        model.actuator_gainprm[act, 0] = ARM_SERVO_KP
        model.actuator_biasprm[act, 1] = -ARM_SERVO_KP
        model.actuator_biasprm[act, 2] = -ARM_SERVO_KV
        model.actuator_forcerange[act] = (-ARM_FORCE_LIMITS_NM[i], ARM_FORCE_LIMITS_NM[i])
        model.dof_damping[model.joint(joint).dofadr[0]] = ARM_JOINT_DAMPING


def _quat_z(angle_rad: float) -> np.ndarray:
    return np.array([np.cos(angle_rad / 2), 0.0, 0.0, np.sin(angle_rad / 2)])


def _wrist_quat() -> np.ndarray:
    # MuJoCo cameras look along their -z; flip about x so the camera looks along link7 +z.
    return np.array([0.0, 1.0, 0.0, 0.0])
