"""The inference node's buffered streams -> one observation at the tactile latents' stamp (ROS-free).

The observation time t_obs is the stamp of the newest latents (both hands of one capture, one
message). Every camera must have a frame within sync_tol_s of t_obs, the joint state likewise, and
the EE poses are interpolated at t_obs. Data stamped up to t_obs may still be in flight when the
latents arrive (or queued behind the node's callbacks): for input_wait_s after their arrival a
missing input answers WAITING (retry), afterwards the observation is refused with the stream named.
Latents that arrived before the request being answered are WAITING too (the answer is on its way).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from dextacwam_ros.core.errors import PoseUnavailable
from dextacwam_ros.core.observation import ObservationIncomplete, check_fresh, match_within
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

    t_obs: int                     # the latents' stamp
    latents: np.ndarray            # [hands, C, T_lat, h, w]
    frames: list[np.ndarray]       # per camera [H, W, 3] uint8
    q: np.ndarray                  # every joint, layout.all_joint_names order
    T: dict[str, np.ndarray]       # hand -> T_base_ee at t_obs
    latents_recv_ns: int           # when the latents arrived


WAITING = "WAITING"


class ObservationAssembler:
    """Stamp-ordered buffers of every input stream and the newest latents; assemble() for a request."""

    def __init__(self, layout: Layout, params: ObservationParams) -> None:
        self.layout = layout
        self.p = params
        self.tol_ns = int(params.sync_tol_s * 1e9)
        self._lock = threading.Lock()
        self.cameras = {v: StampBuffer[np.ndarray](90) for v in params.cameras}
        self.joints = StampBuffer[np.ndarray](120)
        self.poses = {h: PoseHistory() for h in layout.hands}
        self._latents: tuple[int, np.ndarray, int] | None = None  # (t_obs, latents, received at)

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
        """The newest latents replace any not yet used (one capture answers one request)."""
        with self._lock:
            self._latents = (int(t_ns), latents, int(recv_ns))

    # -- assembly (worker) --------------------------------------------------------------------
    def assemble(self, request_ns: int, now_ns: int) -> RawObservation:
        """The observation answering the request at request_ns; ObservationIncomplete (reason WAITING:
        retry) otherwise. The latents used are consumed, whether the observation is made or refused."""
        with self._lock:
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

    def _assemble_at(self, t_obs: int, latents: np.ndarray, recv: int, now_ns: int) -> RawObservation:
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
        return RawObservation(t_obs, latents, frames, q, T, recv)
