"""SimRobot: the MuJoCo scene stepped at the layout rate, commanded like the robot, observed like the robot.

ROS-free. One `step()` is one control frame (1 / rate_hz): the mocap targets move towards the
commanded EE poses (speed-limited, as an arm controller would), then MuJoCo integrates the frame in
physics steps. `observe()` renders the cameras, turns each fingertip's taxel depths into a
fingertip image through the recorder's TactileRenderer, sums contact forces into per-finger
wrenches, and gives /joint_states values: the arm joints from the recorder's closed-form arm
(recorder.kinematics.arm_joint_angles) at the measured palm pose, the hand joints from the physics.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must be set before mujoco is imported

import mujoco  # noqa: E402

from dextacwam_ros.core import se3  # noqa: E402
from dextacwam_ros.layout import Layout, load_layout  # noqa: E402
from dextacwam_ros.recorder import kinematics as kin  # noqa: E402
from dextacwam_ros.recorder.render_tactile import TactileRenderer  # noqa: E402
from dextacwam_ros.recorder.scenario import CUBE_HALF_M, R_TOP_DOWN, Contact, draw_params  # noqa: E402
from dextacwam_ros.sim.config import SimParams  # noqa: E402
from dextacwam_ros.sim.scene import HOME, build_mjcf, scene_names, task_cube_start  # noqa: E402

# MuJoCo's warning texts come here instead of a MUJOCO_LOG.TXT in the working directory (process-wide)
WARNINGS: deque[str] = deque(maxlen=20)
mujoco.set_mju_user_warning(lambda text: WARNINGS.append(str(text)))

# MuJoCo warnings that mean the physics diverged (the episode is reset)
_BLOWUP_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                    mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL)
COUNTERS = ("refused_nonfinite", "refused_workspace", "refused_unknown", "hand_clamped", "blowup_resets")


@dataclass
class Observation:
    """What the robot's sensors report at one frame (sim time t_ns since the episode start)."""

    frame: int
    t_ns: int
    cameras: dict[str, np.ndarray]                  # view -> RGB uint8 (H, W, 3)
    tactile: dict[tuple[str, str], np.ndarray]      # (hand, finger) -> mono8 (H, W)
    contacts: dict[tuple[str, str], Contact]        # what the fingertip images were rendered from
    wrenches: dict[tuple[str, str], np.ndarray]     # [fx fy fz tx ty tz] in the pad frame, on the finger
    joint_names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    ee: dict[str, np.ndarray]                       # hand -> measured EE pose (4x4, base frame)
    cube: np.ndarray                                # cube pose (4x4)
    taxel_depth: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)  # raw sensor depth (m)


def home_pose(hand_index: int) -> np.ndarray:
    return se3.make_pose(R_TOP_DOWN, np.array(HOME.get(hand_index, HOME[1])))


class SimRobot:
    """The simulated bimanual robot of one layout (seeded, deterministic)."""

    def __init__(self, params: SimParams | None = None, layout: Layout | None = None, render_cameras: bool = True) -> None:
        self.p = p = params or SimParams()
        self.lay = lay = layout or load_layout()
        self.names = scene_names(lay)
        chosen = tuple(c for c in p.cameras if c) or tuple(lay.cameras[:1])
        self.cameras = chosen if render_cameras else ()
        unknown = [c for c in self.cameras if c not in lay.cameras]
        if unknown:
            raise ValueError(f"cameras {unknown} are not layout cameras {list(lay.cameras)}")
        self.hw = (int(p.camera_height), int(p.camera_width))
        self.xml = build_mjcf(lay, physics_dt_s=p.physics_dt_s, taxels=(int(p.taxels[0]), int(p.taxels[1])), camera_hw=self.hw)
        self.model = m = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(m)
        self.frame_ns = lay.period_ns
        self.n_sub = max(1, int(round(lay.period_s / m.opt.timestep)))  # physics steps per frame (on average)
        self._renderer: mujoco.Renderer | None = None  # made by the first observe(): its GL context is that thread's
        ids = lambda kind, n: mujoco.mj_name2id(m, kind, n)  # noqa: E731
        self._palm = {h: ids(mujoco.mjtObj.mjOBJ_BODY, self.names.palm[h]) for h in lay.hands}
        self._mocap = {h: int(m.body_mocapid[ids(mujoco.mjtObj.mjOBJ_BODY, self.names.mocap[h])]) for h in lay.hands}
        self._palm_qadr = {h: int(m.jnt_qposadr[ids(mujoco.mjtObj.mjOBJ_JOINT, f"{h}_palm_free")]) for h in lay.hands}
        self._cube_qadr = int(m.jnt_qposadr[ids(mujoco.mjtObj.mjOBJ_JOINT, "cube_free")])
        self._cube_body = ids(mujoco.mjtObj.mjOBJ_BODY, self.names.cube)
        self._cube_geom = ids(mujoco.mjtObj.mjOBJ_GEOM, "cube_geom")
        self._table_geom = ids(mujoco.mjtObj.mjOBJ_GEOM, self.names.table)
        # geom -> hand, for every geom of a hand (the palm is a free body: its subtree's root)
        palm_hand = {self._palm[h]: h for h in lay.hands}
        self._geom_hand = {g: palm_hand[int(m.body_rootid[m.geom_bodyid[g]])] for g in range(m.ngeom)
                           if int(m.body_rootid[m.geom_bodyid[g]]) in palm_hand}
        jids = [ids(mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.names.hand_joints]
        self._hand_qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._hand_dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._act = np.array([ids(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in self.names.hand_joints])
        self._ctrl_lo, self._ctrl_hi = m.actuator_ctrlrange[self._act, 0].copy(), m.actuator_ctrlrange[self._act, 1].copy()
        self.fingers = [(h, f) for h in lay.hands for f in lay.fingers]
        self._tip = {k: ids(mujoco.mjtObj.mjOBJ_GEOM, self.names.tip[k]) for k in self.fingers}
        self._distal = {k: int(m.geom_bodyid[g]) for k, g in self._tip.items()}
        body_finger = {b: k for k, b in self._distal.items()}
        # every colliding geom of a distal link counts towards its finger's wrench
        self._geom_finger = {g: body_finger[int(m.geom_bodyid[g])] for g in range(m.ngeom)
                             if int(m.geom_bodyid[g]) in body_finger and m.geom_contype[g] | m.geom_conaffinity[g]}
        self._pad = {k: ids(mujoco.mjtObj.mjOBJ_GEOM, self.names.pad[k]) for k in self.fingers}
        g0 = self._pad[self.fingers[0]]
        self._pad_origin = m.geom_pos[g0].copy()  # in the distal body frame (same for every finger)
        sens = {k: ids(mujoco.mjtObj.mjOBJ_SENSOR, self.names.tactile[k]) for k in self.fingers}
        self._sens_adr = {k: int(m.sensor_adr[s]) for k, s in sens.items()}
        mesh = ids(mujoco.mjtObj.mjOBJ_MESH, self.names.pad_mesh)
        verts = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]].astype(np.float64)
        self.n_taxels = len(verts)
        th, tw = lay.tactile_native_hw
        span = lambda a: (a - a.min()) / max(a.max() - a.min(), 1e-12)  # noqa: E731
        # taxels in the distal body frame (the compiler re-centres mesh geoms: go through geom_pos / geom_quat)
        Rg = se3.quat_to_matrix(_xyzw(m.geom_quat[g0]))
        body = verts @ Rg.T + m.geom_pos[g0]
        # taxel -> sensor pixel: along the finger (body z) -> image u, across (body x) -> image v
        self._taxel_uv = np.stack([span(body[:, 2]) * (tw - 1), span(body[:, 0]) * (th - 1)], axis=-1)
        self._uv_center = ((tw - 1) / 2.0, (th - 1) / 2.0)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._arm_center = [kin.arm_joint_angles(home_pose(i), i) for i in range(len(lay.hands))]
        self.episode = 0
        self.reset(int(p.seed))

    # -- episodes ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Start an episode: home poses, open hands, the seed's cube pose and colours and sensor looks."""
        m, d, lay = self.model, self.data, self.lay
        self.seed = int(self.p.seed if seed is None else seed)
        ep = draw_params("handover", self.seed, 10.0, lay)  # the recorder's seeded scene parameters
        self.episode_params = ep
        hidden = self.p.task == "push_hidden"
        m.geom_rgba[self._cube_geom] = [*(np.asarray(ep.cube_rgb) / 255.0), 0.0 if hidden else 1.0]  # alpha 0: not rendered
        cx, cy, yaw = task_cube_start(self.p.task, self.seed, ep.cube_xy, ep.cube_yaw_rad)
        m.geom_rgba[self._table_geom, :3] = np.asarray(ep.table_rgb) / 255.0
        mujoco.mj_resetData(m, d)
        self.cmd_T: dict[str, np.ndarray] = {}
        for i, h in enumerate(lay.hands):
            T = home_pose(i)
            self.cmd_T[h] = T
            self._set_free(self._palm_qadr[h], T)
            d.mocap_pos[self._mocap[h]] = T[:3, 3]
            d.mocap_quat[self._mocap[h]] = _wxyz(T[:3, :3])
        self._set_free(self._cube_qadr, se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, yaw])),
                                                      np.array([cx, cy, CUBE_HALF_M])))
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        self._warn0 = [int(d.warning[w].number) for w in _BLOWUP_WARNINGS]
        self.tactile_renderers = {k: TactileRenderer(lay.tactile_native_hw, self.seed * 100 + lay.finger_index(*k))
                                  for k in self.fingers}
        self.frame = 0
        self._prev_arm: np.ndarray | None = None
        self.cube_touched: set[str] = set()  # the hands that have touched the cube since the reset (step())
        self.episode += 1

    def _set_free(self, qadr: int, T: np.ndarray) -> None:
        self.data.qpos[qadr:qadr + 3] = T[:3, 3]
        self.data.qpos[qadr + 3:qadr + 7] = _wxyz(T[:3, :3])

    # -- commands ------------------------------------------------------------------------------
    def set_ee_target(self, hand: str, T: np.ndarray) -> bool:
        """Command one palm's EE pose (4x4, base frame). Non-finite, non-rigid or out-of-workspace targets are
        refused (counted, not applied); returns whether it was taken."""
        if hand not in self.cmd_T:
            self.counters["refused_unknown"] += 1
            return False
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not se3.is_valid_se3(T):
            self.counters["refused_nonfinite"] += 1
            return False
        lo, hi = np.asarray(self.p.workspace_min), np.asarray(self.p.workspace_max)
        if np.any(T[:3, 3] < lo) or np.any(T[:3, 3] > hi):
            self.counters["refused_workspace"] += 1
            return False
        self.cmd_T[hand] = T.copy()
        return True

    def set_hand_targets(self, names: list[str] | tuple[str, ...], q: np.ndarray) -> bool:
        """Command hand joints by name. A non-finite value refuses the whole command; unknown names refuse it;
        targets beyond a joint's range are clamped to it (counted)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if len(names) != q.size:
            self.counters["refused_unknown"] += 1
            return False
        if not np.all(np.isfinite(q)):
            self.counters["refused_nonfinite"] += 1
            return False
        index = {n: i for i, n in enumerate(self.names.hand_joints)}
        idx = [index.get(str(n), -1) for n in names]
        if min(idx, default=0) < 0:
            self.counters["refused_unknown"] += 1
            return False
        idx_a = np.array(idx, dtype=int)
        clipped = np.clip(q, self._ctrl_lo[idx_a], self._ctrl_hi[idx_a])
        if np.any(clipped != q):
            self.counters["hand_clamped"] += 1
        self.data.ctrl[self._act[idx_a]] = clipped
        return True

    # -- time ----------------------------------------------------------------------------------
    def step(self) -> bool:
        """Advance one control frame. Returns False when the physics blew up (the episode was reset, counted)."""
        m, d = self.model, self.data
        # physics steps of this frame: the simulated time stays on the frame grid (33, 33, 34 ms, ... at 30 Hz)
        per = self.lay.period_s / m.opt.timestep
        n = max(1, int(round((self.frame + 1) * per)) - int(round(self.frame * per)))
        dt_frame = n * m.opt.timestep
        for h in self.lay.hands:
            mid = self._mocap[h]
            T_now = se3.make_pose(se3.quat_to_matrix(_xyzw(d.mocap_quat[mid])), d.mocap_pos[mid].copy())
            T_next, _ = se3.step_towards(T_now, self.cmd_T[h], self.p.max_ee_speed_mps * dt_frame,
                                         self.p.max_ee_angular_speed_rps * dt_frame)
            d.mocap_pos[mid] = T_next[:3, 3]
            d.mocap_quat[mid] = _wxyz(T_next[:3, :3])
        mujoco.mj_step(m, d, nstep=n)
        warn = [int(d.warning[w].number) for w in _BLOWUP_WARNINGS]
        if warn != self._warn0 or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            self.counters["blowup_resets"] += 1
            self.reset(self.seed)
            return False
        self._note_cube_contacts()
        self.frame += 1
        return True

    def _note_cube_contacts(self) -> None:
        """Add the hands whose geoms touch the cube after this frame's physics to cube_touched."""
        d, cube = self.data, self._cube_geom
        for i in range(d.ncon):
            g1, g2 = int(d.contact[i].geom1), int(d.contact[i].geom2)
            other = g2 if g1 == cube else g1 if g2 == cube else -1
            if other in self._geom_hand:
                self.cube_touched.add(self._geom_hand[other])

    @property
    def t_ns(self) -> int:
        return self.frame * self.frame_ns

    # -- sensors ---------------------------------------------------------------------------------
    def ee_pose(self, hand: str) -> np.ndarray:
        b = self._palm[hand]
        return se3.make_pose(self.data.xmat[b].reshape(3, 3).copy(), self.data.xpos[b].copy())

    def cube_pose(self) -> np.ndarray:
        b = self._cube_body
        return se3.make_pose(self.data.xmat[b].reshape(3, 3).copy(), self.data.xpos[b].copy())

    def _pad_frame(self, k: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
        """Pad frame (rotation, origin): z = outward pad normal, x = along the finger, y = z cross x."""
        b = self._distal[k]
        Rb = self.data.xmat[b].reshape(3, 3)
        z, x = Rb[:, 1], Rb[:, 2]  # the distal link's y (pad normal) and z (along the finger)
        return np.stack([x, np.cross(z, x), z], axis=-1), self.data.xpos[b] + Rb @ self._pad_origin

    def wrenches(self) -> dict[tuple[str, str], np.ndarray]:
        """Per-finger wrench of the contact forces on each distal link, in its pad frame (force on the finger)."""
        m, d = self.model, self.data
        out = {k: np.zeros(6) for k in self.fingers}
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            for g, sign in ((int(c.geom1), -1.0), (int(c.geom2), 1.0)):
                k = self._geom_finger.get(g)
                if k is None:
                    continue
                mujoco.mj_contactForce(m, d, i, f6)
                # contact frame rows: normal (geom1 -> geom2), tangents; the force acts on geom2, -force on geom1
                F = sign * (c.frame.reshape(3, 3).T @ f6[:3])
                R, o = self._pad_frame(k)
                r = c.pos - o
                out[k][:3] += R.T @ F
                out[k][3:] += R.T @ np.cross(r, F)
        return out

    def taxel_depth(self, k: tuple[str, str]) -> np.ndarray:
        a = self._sens_adr[k]
        return self.data.sensordata[a:a + self.n_taxels].copy()

    def contact_of(self, depth: np.ndarray, wrench: np.ndarray) -> Contact:
        """The renderer's contact: centre = depth-weighted taxel centroid; pressure = gel indentation (largest taxel
        depth over the full depth) times the normal force over the full force; shear from the pad-frame tangential
        force (the sensor's slip speeds are unsigned, so they cannot give the shear's direction)."""
        dmax = float(depth.max()) if depth.size else 0.0
        fn = max(0.0, -float(wrench[2]))
        if dmax <= 0.0 or fn <= 0.0:
            return Contact(center_uv=self._uv_center)
        w = depth / depth.sum()
        cu, cv = (w[:, None] * self._taxel_uv).sum(0)
        s = self.p.shear_px_per_n
        pressure = min(1.0, dmax / self.p.tactile_full_depth_m) * min(1.0, fn / self.p.tactile_full_force_n)
        return Contact(pressure=float(pressure), center_uv=(float(cu), float(cv)),
                       shear_uv=(float(s * wrench[0]), float(s * wrench[1])))

    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.lay.all_joint_names)

    def observe(self, images: bool = True) -> Observation:
        """Every sensor of the current frame (images=False skips the cameras and fingertip images)."""
        d, lay = self.data, self.lay
        ee = {h: self.ee_pose(h) for h in lay.hands}
        cams: dict[str, np.ndarray] = {}
        if images and self.cameras:
            if self._renderer is None:
                self._renderer = mujoco.Renderer(self.model, self.hw[0], self.hw[1])
            for v in self.cameras:
                self._renderer.update_scene(d, camera=v)
                cams[v] = self._renderer.render().copy()
        wr = self.wrenches()
        depth = {k: self.taxel_depth(k) for k in self.fingers}
        contacts = {k: self.contact_of(depth[k], wr[k]) for k in self.fingers}
        tac = {k: self.tactile_renderers[k].render(contacts[k], self.frame) for k in self.fingers} if images else {}
        # on the branch around the home pose's angles: no 2 pi flips of the wrist roll, which sits at pi there
        arm = np.concatenate([kin.arm_joint_angles(ee[h], i, self._arm_center[i]) for i, h in enumerate(lay.hands)])
        arm_v = np.zeros_like(arm) if self._prev_arm is None else (arm - self._prev_arm) * (1e9 / self.frame_ns)
        self._prev_arm = arm
        q = np.concatenate([arm, d.qpos[self._hand_qadr]])
        dq = np.concatenate([arm_v, d.qvel[self._hand_dadr]])
        eff = np.concatenate([np.zeros_like(arm), d.actuator_force[self._act]])
        return Observation(self.frame, self.t_ns, cams, tac, contacts, wr, self.joint_names(), q, dq, eff, ee,
                           self.cube_pose(), depth)

    def close(self) -> None:
        """Free the renderer (from the thread that observed)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = se3.matrix_to_quat(R)
    return np.array([w, x, y, z])


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])
