"""The inference node's buffered streams -> one observation at the tactile latents' stamp (ROS-free).

The observation time t_obs is the stamp of the newest latents (both hands of one capture, one
message). Every camera must have a frame within sync_tol_s of t_obs, the joint state likewise, and
the EE poses are interpolated at t_obs. Data stamped up to t_obs may still be in flight when the
latents arrive (or queued behind the node's callbacks): for input_wait_s after their arrival a
missing input answers WAITING (retry), afterwards the observation is refused with the stream named.
Latents that arrived before the request being answered are WAITING too (the answer is on its way).

A vision-only model (tactile_mode "none", `tactile=False`) has no latents to wait for: t_obs is the stamp of
the newest camera frames (every camera within sync_tol_s of each other) not used before, the joint state and
EE poses are matched to it as above, and input_wait_s counts from the request. Latents pushed to it are
refused (ObservationIncomplete), never used or silently dropped.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from dextacwam_ros.core.errors import PoseUnavailable
from dextacwam_ros.core.lockstep import inputs_until, newest_pose_stamp
from dextacwam_ros.core.observation import ObservationIncomplete, check_fresh, match_within, newest_pair
from dextacwam_ros.core.params import param
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.stamp_order import Verdict
from dextacwam_ros.core.sync import StampBuffer
from dextacwam_ros.layout import Layout


@dataclass
class ObservationParams:
    """inference_node: which inputs make one observation."""

    cameras: list[str] = param(["head"], "camera views the model uses, in model order")
    sync_tol_s: float = param(0.034, "max |camera - tactile| and |joint state - tactile| stamp difference (one tactile frame period)")
    max_obs_age_s: float = param(0.8, "an observation older than this when inference starts is refused (STALE; "
                                 "includes tactile compression)")
    pose_max_gap_s: float = param(0.1, "max gap between EE pose samples to interpolate over")
    input_wait_s: float = param(0.15, "wait this long after the latents arrived for camera/joint/pose data up to t_obs still in flight")


@dataclass
class RawObservation:
    """One assembled observation, before the model: arrays in layout order."""

    t_obs: int                     # the latents' stamp (vision-only: the camera frames')
    latents: np.ndarray | None     # [hands, C, T_lat, h, w]; None for a vision-only model
    frames: list[np.ndarray]       # per camera [H, W, 3] uint8
    q: np.ndarray                  # every joint, layout.all_joint_names order
    T: dict[str, np.ndarray]       # hand -> T_base_ee at t_obs
    latents_recv_ns: int           # when the latents arrived (vision-only: when the observation was assembled)


WAITING = "WAITING"
NOT_USED = "NOT_USED"  # a tactile input given to a vision-only model


class ObservationAssembler:
    """Stamp-ordered buffers of every input stream and the newest latents; assemble() for a request."""

    def __init__(self, layout: Layout, params: ObservationParams, tactile: bool = True) -> None:
        """tactile: False for a vision-only model (no latents; t_obs from the cameras). The inference node sets
        it once the model is loaded, before it takes any request."""
        self.layout = layout
        self.p = params
        self.tactile = tactile
        self.tol_ns = int(params.sync_tol_s * 1e9)
        self._lock = threading.Lock()
        self.cameras = {v: StampBuffer[np.ndarray](90) for v in params.cameras}
        self.joints = StampBuffer[np.ndarray](120)
        self.poses = {h: PoseHistory() for h in layout.hands}
        self._latents: tuple[int, np.ndarray, int] | None = None  # (t_obs, latents, received at)
        self._last_t_obs = -1  # vision-only: the camera stamp of the last observation assembled

    # -- feeding (any thread) -----------------------------------------------------------------
    def push_frame(self, view: str, t_ns: int, rgb: np.ndarray) -> Verdict:
        with self._lock:
            return self.cameras[view].push(t_ns, rgb)

    def push_joints(self, t_ns: int, q: np.ndarray) -> Verdict:
        with self._lock:
            return self.joints.push(t_ns, q)

    def push_pose(self, hand: str, t_ns: int, T: np.ndarray) -> Verdict:
        with self._lock:
            return self.poses[hand].add(t_ns, T)

    def push_latents(self, t_ns: int, latents: np.ndarray, recv_ns: int) -> None:
        """The newest latents replace any not yet used (one capture answers one request). A vision-only
        assembler refuses them: ObservationIncomplete("tactile_latent", "NOT_USED")."""
        if not self.tactile:
            raise ObservationIncomplete("tactile_latent", NOT_USED, "the model has no tactile views (tactile_mode "
                                        "'none'): tactile latents are refused")
        with self._lock:
            self._latents = (int(t_ns), latents, int(recv_ns))

    def inputs_until(self) -> int | None:
        """The newest time at which every stream has a sample (each camera's frame, the joint states, each
        hand's EE pose): the oldest of their newest stamps; None while one has nothing (lock-step)."""
        with self._lock:
            buffers = [b.latest() for b in self.cameras.values()] + [self.joints.latest()]
            newest = [None if x is None else x[0] for x in buffers]
            return inputs_until(newest + [newest_pose_stamp(self.poses[h]) for h in self.layout.hands])

    def stale_cameras(self, now_ns: int) -> list[str]:
        """The cameras whose newest frame is missing or older than max_obs_age_s at now_ns, each as
        "camera/<view>: <why>": what else a refusal for missing latents should name (the latents' timeout is
        found first, and a camera that failed meanwhile would stay unnamed until the latents come back)."""
        limit = int(self.p.max_obs_age_s * 1e9)
        out = []
        with self._lock:
            for v in self.p.cameras:
                latest = self.cameras[v].latest()
                if latest is None:
                    out.append(f"camera/{v}: NO_DATA: nothing received yet")
                elif now_ns - latest[0] > limit:
                    out.append(f"camera/{v}: STALE: newest frame {(now_ns - latest[0]) / 1e6:.0f} ms old")
        return out

    # -- assembly (worker) --------------------------------------------------------------------
    def assemble(self, request_ns: int, now_ns: int) -> RawObservation:
        """The observation answering the request at request_ns; ObservationIncomplete (reason WAITING:
        retry) otherwise. The latents used are consumed, whether the observation is made or refused."""
        with self._lock:
            if not self.tactile:
                return self._assemble_from_cameras(request_ns, now_ns)
            if self._latents is None or self._latents[2] < request_ns:
                raise ObservationIncomplete("tactile_latent", WAITING, "no latents since the request")
            t_obs, latents, recv = self._latents
            try:
                obs = self._assemble_at(t_obs, latents, recv, now_ns)
            except ObservationIncomplete as exc:
                if exc.reason != WAITING:
                    self._latents = None
                raise
            self._latents = None
            return obs

    def _assemble_from_cameras(self, request_ns: int, now_ns: int) -> RawObservation:
        """Vision-only: the observation at the newest synchronised camera frames not used before (frames
        refused for another input are used up too); WAITING while input_wait_s has not passed since the request."""
        waiting = now_ns - request_ns < self.p.input_wait_s * 1e9
        names = [f"camera/{v}" for v in self.p.cameras]
        try:
            t_obs, _ = newest_pair([self.cameras[v] for v in self.p.cameras], names, self.tol_ns)
        except ObservationIncomplete as exc:
            if waiting:
                raise ObservationIncomplete(exc.stream, WAITING, "") from None
            raise
        check_fresh(t_obs, now_ns, int(self.p.max_obs_age_s * 1e9))
        if t_obs <= self._last_t_obs:
            if waiting:
                raise ObservationIncomplete(names[0], WAITING, "")
            raise ObservationIncomplete(names[0], "NO_NEW_FRAME", f"no camera frame since the last observation's "
                                        f"({(now_ns - t_obs) / 1e6:.0f} ms old)")
        try:
            obs = self._assemble_at(t_obs, None, request_ns, now_ns, recv_ns=now_ns)
        except ObservationIncomplete as exc:
            if exc.reason != WAITING:
                self._last_t_obs = t_obs  # refused frames are used up, as refused latents are
            raise
        self._last_t_obs = t_obs
        return obs

    def _assemble_at(self, t_obs: int, latents: np.ndarray | None, recv: int, now_ns: int,
                     recv_ns: int | None = None) -> RawObservation:
        """recv: when the inputs' wait (input_wait_s) began; recv_ns: RawObservation.latents_recv_ns (default recv)."""
        check_fresh(t_obs, now_ns, int(self.p.max_obs_age_s * 1e9))
        in_flight = now_ns - recv < self.p.input_wait_s * 1e9

        def need(buf: StampBuffer[Any], stream: str) -> Any:
            try:
                return match_within(buf, t_obs, self.tol_ns, stream).item
            except ObservationIncomplete:
                latest = buf.latest()
                if in_flight and (latest is None or latest[0] < t_obs):
                    raise ObservationIncomplete(stream, WAITING, "") from None
                raise

        frames = [need(self.cameras[v], f"camera/{v}") for v in self.p.cameras]
        q = need(self.joints, "joint_states")
        T = {}
        for h in self.layout.hands:
            try:
                T[h] = self.poses[h].at(t_obs, int(self.p.pose_max_gap_s * 1e9), edge_tol_ns=self.tol_ns)
            except PoseUnavailable as exc:
                if in_flight and exc.reason == "OUTSIDE_RANGE" and "after" in exc.detail:
                    raise ObservationIncomplete("ee_pose", WAITING, "") from None
                raise ObservationIncomplete(f"ee_pose/{h}", "UNAVAILABLE", str(exc)) from exc
        return RawObservation(t_obs, latents, frames, q, T, recv if recv_ns is None else recv_ns)
