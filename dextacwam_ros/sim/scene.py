"""The MuJoCo scene (MJCF text) generated from the layout: table, cube, two floating palms with capsule hands.

Frames follow the recorder (recorder/scenario.py): base_link x forward, y left, z up, table top at
z = 0. A palm body's frame is the EE frame: z = approach (wrist -> fingertips), y = palm normal (the
side the fingers curl towards), origin at the grasp point TOOL_OFFSET_M beyond the wrist. Each palm
has a free joint welded to a mocap body (the arm is abstracted away); its fingers have the layout's
hand joints, in order, driven by position actuators of the same names. A finger with n joints has an
abduction hinge at its base and n - 1 flexion hinges, one per capsule link. The distal link carries a
`<tactile>` sensor: a plate mesh of taxels on the pad (palm) side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.layout import Layout
from dextacwam_ros.recorder import kinematics as kin
from dextacwam_ros.recorder.render_camera import head_camera
from dextacwam_ros.recorder.scenario import CUBE_HALF_M, R_TOP_DOWN, TOOL_OFFSET_M

TABLE_CENTER = (0.45, 0.0)
TABLE_HALF = (0.35, 0.6)
HOME = {0: (0.28, 0.30, 0.28), 1: (0.28, -0.30, 0.28)}  # hand index -> EE home position (the recorder's)
FINGER_RADIUS_M = 0.009
PAD_HALF_WIDTH_M = 0.8 * FINGER_RADIUS_M
PAD_HALF_M = 0.001  # half thickness of the fingertip pad box
GEL_M = 0.001  # the gel: taxels lie this far outside the pad's rigid face (depth 0..GEL_M while in contact)
PLATE_Z_M = 0.001  # the builtin plate's z scale; the compiled plate sits this far below its geom position
# link lengths of a finger from its base, by number of flexion links (a 5-joint finger has a metacarpal link)
LINKS_M = {3: (0.035, 0.025, 0.022), 4: (0.02, 0.035, 0.025, 0.022)}
ABDUCTION_RAD = (-0.4, 0.6)
FLEXION_RAD = (-0.2, 1.7)
HAND_KP = 2.0  # N m / rad
CUBE_MASS_KG = 0.08
TABLE_FRICTION = 0.5  # its contacts use it (priority): a cube pushed at mid-height slides instead of tipping
PALM_MASS_KG = 0.4
FINGER_Y_M = kin.PALM_THICK_M / 2 - FINGER_RADIUS_M + 0.004  # the finger pads stand 4 mm proud of the palm
WRIST_CAM_FOV_SCALE = 0.5  # the recorder's wrist camera: f = 0.5 * width
HEAD_CAM_FOV_SCALE = 1.0
# push_hidden (sim/tasks.py): the cube is not rendered (alpha 0: no camera sees it or its contact) and starts on a
# fixed line in y at a seeded x over a range twice the push, so only touch tells where the push begins
HIDDEN_CUBE_X_RANGE_M = (0.36, 0.52)
HIDDEN_CUBE_Y_M = 0.16


# handover (sim/tasks.py): the cube starts on the left hand's side, HANDOVER_CUBE_DY_M off the recorder's placement
# (y 0.09-0.15), and is passed across the midline to HANDOVER_MID_Y_M, where the right hand takes it over
HANDOVER_CUBE_DY_M = -0.04
HANDOVER_MID_Y_M = -0.01


def hidden_cube_xy(seed: int) -> tuple[float, float]:
    """push_hidden's cube start (x, y) of a seed: x uniform in HIDDEN_CUBE_X_RANGE_M, y fixed."""
    lo, hi = HIDDEN_CUBE_X_RANGE_M
    return float(lo + (hi - lo) * np.random.default_rng([int(seed), 0x41D]).random()), HIDDEN_CUBE_Y_M


def task_cube_start(task: str, seed: int, recorder_xy: tuple[float, float], recorder_yaw: float) -> tuple[float, float, float]:
    """A task's cube start (x, y, yaw) for a seed, from the recorder's seeded placement of that seed."""
    if task == "push_hidden":  # square to the pads: a flat face meets them, whatever the seed
        return (*hidden_cube_xy(seed), 0.0)
    if task == "handover":
        return float(recorder_xy[0]), float(recorder_xy[1]) + HANDOVER_CUBE_DY_M, float(recorder_yaw)
    return float(recorder_xy[0]), float(recorder_xy[1]), float(recorder_yaw)


@dataclass(frozen=True)
class SceneNames:
    """MuJoCo element names of the layout's parts."""

    palm: dict[str, str]             # hand -> palm body
    mocap: dict[str, str]            # hand -> mocap (target) body
    tip: dict[tuple[str, str], str]  # (hand, finger) -> distal collision geom
    pad: dict[tuple[str, str], str]  # (hand, finger) -> tactile surface geom
    tactile: dict[tuple[str, str], str]  # (hand, finger) -> tactile sensor
    cameras: tuple[str, ...]
    hand_joints: tuple[str, ...]     # every hand joint (= actuator), layout order
    cube: str = "cube"
    table: str = "table"
    pad_mesh: str = "pad"


def scene_names(lay: Layout) -> SceneNames:
    ff = [(h, f) for h in lay.hands for f in lay.fingers]
    return SceneNames(
        palm={h: f"{h}_palm" for h in lay.hands}, mocap={h: f"{h}_target" for h in lay.hands},
        tip={k: f"{k[0]}_{k[1]}_tip" for k in ff}, pad={k: f"{k[0]}_{k[1]}_pad" for k in ff},
        tactile={k: f"{k[0]}_{k[1]}_tactile" for k in ff}, cameras=tuple(lay.cameras),
        hand_joints=tuple(lay.hand_joint_names))


def _v(a: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(f"{float(x):.6g}" for x in a)


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = se3.matrix_to_quat(R)
    return np.array([w, x, y, z])


def _cam_xyaxes(R_opt: np.ndarray) -> str:
    """MuJoCo camera axes (x right, y up, looking along -z) of an optical frame (x right, y down, z forward)."""
    return _v(np.concatenate([R_opt[:, 0], -R_opt[:, 1]]))


def _fovy_deg(hw: tuple[int, int], fov_scale: float) -> float:
    return float(np.degrees(2.0 * np.arctan((hw[0] / 2.0) / (fov_scale * hw[1]))))


def _finger_frames(n_joints: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(base position, rotation) of finger j's base frame in the EE frame: z' along the finger, y' = palm normal."""
    W = np.array([0.0, 0.0, -TOOL_OFFSET_M])
    if j == 0:  # thumb: from the side of the palm, pointing forward and across
        p = W + np.array([kin.PALM_HALF_WIDTH_M, 0.012, 0.03])
        z = np.array([0.55, 0.25, 0.8])
    else:
        p = W + np.array([(0.75 - 0.5 * (j - 1)) * kin.PALM_HALF_WIDTH_M, FINGER_Y_M, kin.PALM_LEN_M])
        z = np.array([0.0, 0.0, 1.0])
    z /= np.linalg.norm(z)
    y = np.array([0.0, 1.0, 0.0]) - np.dot([0.0, 1.0, 0.0], z) * z
    y /= np.linalg.norm(y)
    return p, np.stack([np.cross(y, z), y, z], axis=-1)


def _finger_xml(lay: Layout, names: SceneNames, h: str, j: int, f: str, joints: list[str], taxels: tuple[int, int]) -> str:
    n_flex = len(joints) - 1
    lengths = LINKS_M[n_flex]
    p, R = _finger_frames(len(joints), j)
    out = [f'<body name="{h}_{f}_base" pos="{_v(p)}" quat="{_v(_quat_wxyz(R))}">']
    depth = 1
    for k, L in enumerate(lengths):
        last = k == n_flex - 1
        body = f"{h}_{f}_distal" if last else f"{h}_{f}_link{k}"
        pos = "0 0 0" if k == 0 else f"0 0 {lengths[k - 1]:.6g}"
        out.append(f'<body name="{body}" pos="{pos}">')
        if k == 0:
            out.append(f'<joint name="{joints[0]}" axis="0 1 0" range="{_v(ABDUCTION_RAD)}"/>')
        # flexion: positive angles curl the finger towards +y (the palm normal)
        out.append(f'<joint name="{joints[k + 1]}" axis="-1 0 0" range="{_v(FLEXION_RAD)}"/>')
        r = FINGER_RADIUS_M
        if last:
            half = (L - r) / 2
            out.append(f'<geom class="link" type="capsule" fromto="0 0 0 0 0 {L - r:.6g}" size="{r}"/>')
            # the fingertip pad: a thin flat box on the palm side (+y), its rigid face at y = r. The taxel plate (built in the
            # xy-plane, normal z; turned so its normal is +y) lies GEL_M outside that face, spanning the finger's x (across)
            # and z (along): while the link touches something, a taxel's depth is how far the object pushes into the gel
            out.append(f'<geom name="{names.tip[(h, f)]}" class="tip" type="box" pos="0 {r - PAD_HALF_M:.6g} {half:.6g}" '
                       f'size="{PAD_HALF_WIDTH_M:.6g} {PAD_HALF_M} {half:.6g}"/>')
            out.append(f'<geom name="{names.pad[(h, f)]}" type="mesh" mesh="{names.pad_mesh}" contype="0" conaffinity="0" '
                       f'group="3" pos="0 {r + GEL_M + PLATE_Z_M:.6g} {half:.6g}" euler="-1.5707963 0 0"/>')
        else:
            out.append(f'<geom class="link" type="capsule" fromto="0 0 0 0 0 {L:.6g}" size="{r * 1.05:.6g}"/>')
        depth += 1
    out += ["</body>"] * depth
    return "\n".join(out)


def build_mjcf(lay: Layout, *, physics_dt_s: float = 0.001, taxels: tuple[int, int] = (8, 6),
               camera_hw: tuple[int, int] = (240, 320), table_rgb: tuple[int, int, int] = (150, 130, 105),
               cube_rgb: tuple[int, int, int] = (200, 60, 50), cube_xy: tuple[float, float] = (0.45, 0.16),
               cube_yaw: float = 0.0) -> str:
    """MJCF text of the scene for a layout (every layout camera, finger and hand joint by name)."""
    names = scene_names(lay)
    along, across = taxels
    L_pad = LINKS_M[3][-1] - FINGER_RADIUS_M
    rgb = lambda c: _v([*(np.asarray(c) / 255.0), 1.0])  # noqa: E731
    head = head_camera(camera_hw).T_world_cam
    xml = [f'''<mujoco model="dextacwam_sim">
<compiler angle="radian" autolimits="true"/>
<option timestep="{physics_dt_s:.6g}" integrator="implicitfast" cone="elliptic" impratio="5"/>
<visual><quality shadowsize="0" offsamples="0"/><global offwidth="{max(camera_hw[1], 64)}" offheight="{max(camera_hw[0], 64)}"/>
<headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/></visual>
<default>
  <joint damping="0.05" armature="0.0005"/>
  <position kp="{HAND_KP}" forcerange="-3 3"/>
  <geom friction="1 0.005 0.0001" solref="0.004 1"/>
  <default class="link"><geom contype="2" conaffinity="1" density="1000" rgba="0.85 0.72 0.62 1"/></default>
  <default class="tip">
    <geom contype="2" conaffinity="1" density="1000" rgba="0.95 0.85 0.75 1" solref="0.01 1" solimp="0.8 0.95 0.004"/>
  </default>
</default>
<asset>
  <mesh name="{names.pad_mesh}" builtin="plate" params="{across} {along}" scale="{PAD_HALF_WIDTH_M:.6g} {L_pad / 2:.6g} {PLATE_Z_M}"/>
</asset>
<worldbody>
  <light directional="true" pos="0.3 0 2" dir="-0.3 0 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
  <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.35 0.35 0.38 1"/>
  <geom name="{names.table}" type="box" pos="{TABLE_CENTER[0]} {TABLE_CENTER[1]} -0.02"
        size="{TABLE_HALF[0]} {TABLE_HALF[1]} 0.02" rgba="{rgb(table_rgb)}"
        priority="1" friction="{TABLE_FRICTION} 0.005 0.0001"/>
  <camera name="{lay.cameras[0]}" pos="{_v(head[:3, 3])}" xyaxes="{_cam_xyaxes(head[:3, :3])}"
          fovy="{_fovy_deg(camera_hw, HEAD_CAM_FOV_SCALE):.6g}"/>
  <body name="{names.cube}" pos="{cube_xy[0]:.6g} {cube_xy[1]:.6g} {CUBE_HALF_M}" euler="0 0 {cube_yaw:.6g}">
    <freejoint name="cube_free"/>
    <geom name="cube_geom" type="box" size="{CUBE_HALF_M} {CUBE_HALF_M} {CUBE_HALF_M}" mass="{CUBE_MASS_KG}" rgba="{rgb(cube_rgb)}"/>
  </body>''']
    R_wrist = se3.so3_exp(np.array([0.35, 0.0, 0.0]))  # the recorder's wrist camera, tilted towards the fingers
    for i, h in enumerate(lay.hands):
        pos = HOME.get(i, HOME[1])
        q = _quat_wxyz(R_TOP_DOWN)
        xml.append(f'<body name="{names.mocap[h]}" mocap="true" pos="{_v(pos)}" quat="{_v(q)}"/>')
        xml.append(f'<body name="{names.palm[h]}" pos="{_v(pos)}" quat="{_v(q)}">')
        xml.append(f'<freejoint name="{h}_palm_free"/>')
        half_len = kin.PALM_LEN_M / 2
        xml.append(f'<geom class="link" type="box" pos="0 0 {-TOOL_OFFSET_M + half_len:.6g}" '
                   f'size="{kin.PALM_HALF_WIDTH_M} {kin.PALM_THICK_M / 2} {half_len:.6g}" mass="{PALM_MASS_KG}"/>')
        if i + 1 < len(lay.cameras):
            cam = lay.cameras[i + 1]
            xml.append(f'<camera name="{cam}" pos="0 0.07 {-TOOL_OFFSET_M - 0.03:.6g}" xyaxes="{_cam_xyaxes(R_wrist)}" '
                       f'fovy="{_fovy_deg(camera_hw, WRIST_CAM_FOV_SCALE):.6g}"/>')
        hand_joints = list(lay.joints[f"{h}_hand"])
        start = 0
        for j, f in enumerate(lay.fingers):
            n = kin.HAND_JOINTS_PER_FINGER[j] if j < len(kin.HAND_JOINTS_PER_FINGER) else 4
            xml.append(_finger_xml(lay, names, h, j, f, hand_joints[start:start + n], taxels))
            start += n
        if start != len(hand_joints):
            raise ValueError(f"{h} hand: the fingers use {start} joints, the layout has {len(hand_joints)}")
        xml.append("</body>")
    xml.append("</worldbody>")
    xml.append("<equality>" + "".join(
        f'<weld body1="{names.mocap[h]}" body2="{names.palm[h]}" solref="0.01 1"/>' for h in lay.hands) + "</equality>")
    xml.append("<actuator>" + "".join(
        f'<position name="{jn}" joint="{jn}" inheritrange="1"/>' for jn in names.hand_joints) + "</actuator>")
    xml.append("<sensor>" + "".join(
        f'<tactile name="{names.tactile[k]}" geom="{names.pad[k]}" mesh="{names.pad_mesh}"/>' for k in names.tactile) + "</sensor>")
    xml.append("</mujoco>")
    return "\n".join(xml)
