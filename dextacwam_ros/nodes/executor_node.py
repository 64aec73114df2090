"""executor_node: the 30 Hz chunk executor.

A dedicated thread ticks on a drift-free grid (core.timing.PeriodicSchedule) and asks the
ROS-free ChunkExecutor for the command of the scheduled tick time: the step of the newest valid
chunk that covers "now" (steps elapsed during inference are skipped), blended at chunk switches,
clamped per tick, held when no valid chunk covers now. Each chunk's anchor is the measured EE
pose interpolated at the chunk's observation time t0 (core.pose_history), the same function the
inference node used to build the state, so T_abs = T_anchor . T_rel uses ONE anchor per chunk.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.executor import ChunkExecutor, ExecStatus, ExecutorParams, Rejected
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.timing import PeriodicSchedule
from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node

_PARAM_DOCS = {
    "blend_steps": "ticks over which a chunk switch is blended (SE(3) lerp+slerp, joints lerp)",
    "max_chunk_age_s": "refuse a chunk whose observation is older than this on arrival",
    "max_future_s": "refuse a chunk stamped this far in the future (clock mismatch)",
    "max_trans_m_per_tick": "per-arm EE translation change per tick, m (clamped and counted)",
    "max_rot_rad_per_tick": "per-arm EE rotation change per tick, rad",
    "max_hand_rad_per_tick": "per hand joint change per tick, rad",
    "max_rel_trans_m": "refuse chunks with a relative translation above this, m",
    "max_rel_rot_rad": "refuse chunks with a relative rotation above this, rad",
    "hand_q_min": "hand joint lower limit, rad (refuse chunks outside)",
    "hand_q_max": "hand joint upper limit, rad",
    "se3_tol": "max deviation from a rigid transform for poses",
    "restart_jump_s": "clock jump backwards that resets the executor (bag restart)",
    "warmup_chunks": "holds before this many chunks were accepted count as warm-up (idle_ticks_warmup), not idle ticks",
    "state_timeout_s": "no joint state / EE pose this long: the robot's inputs stopped; holds then are not counted as idle ticks",
}


class ExecutorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("executor_node")
        lay = self.layout
        defaults = ExecutorParams().to_dict()
        params = {k: self.declare(k, v, _PARAM_DOCS.get(k, k)) for k, v in defaults.items()}
        self.params = ExecutorParams.from_dict(params)
        self.latency_matching = self.declare(
            "latency_matching", True,
            "true: play the step for now (skip steps elapsed during inference); false: play every chunk "
            "from step 0 on arrival (the authors' synchronous client, for comparison only)")
        self.pose_max_gap_s = self.declare("pose_max_gap_s", 0.1, "max gap between EE pose samples for the anchor")
        self.error_after_s = self.declare("error_after_s", 0.2, "holding without a valid chunk this long after playing is ERROR")
        self.pose_history_s = self.declare("pose_history_s", 5.0, "measured EE poses kept for anchor lookup, s")
        self.tick_priority = self.declare("tick_priority", 50, "SCHED_FIFO priority of the tick thread (0: normal scheduling)")
        self.exec = ChunkExecutor(lay, self.params)
        self.poses = {h: PoseHistory(max_age_ns=int(self.pose_history_s * 1e9)) for h in lay.hands}
        self._lock = threading.Lock()
        self._pending: dict[int, dict[str, Any]] = {}
        self._chunk_received: dict[int, int] = {}
        self._chunk_t0: dict[int, int] = {}
        self._first_played: set[int] = set()
        self._next_id = 0
        self._holding_since: int | None = None
        self._stop = threading.Event()

        self.pub_pose = {h: self.create_publisher(PoseStamped, lay.topic("ee_target", hand=h), COMMAND_QOS) for h in lay.hands}
        self.pub_hand = self.create_publisher(JointState, lay.topic("hand_joint_command"), COMMAND_QOS)
        self.create_subscription(MultiDOFJointTrajectory, lay.topic("chunk_arms"), lambda m: self._on_part("arms", m), CHUNK_QOS)
        self.create_subscription(JointTrajectory, lay.topic("chunk_hands"), lambda m: self._on_part("hands", m), CHUNK_QOS)
        for h in lay.hands:
            self.create_subscription(PoseStamped, lay.topic("ee_pose", hand=h), lambda m, h=h: self._on_pose(h, m), STATE_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        self.set_health("executor", ma.WARN, "waiting for the first chunk")
        self._thread = threading.Thread(target=self._loop, name="executor_tick", daemon=False)
        self._thread.start()

    # -- inputs -------------------------------------------------------------------------------
    def _on_pose(self, hand: str, msg: PoseStamped) -> None:
        try:
            T = ma.pose_to_matrix(msg)
        except ma.MsgAdapterError as exc:
            self.latency.count(f"ee_pose_{hand}.rejected")
            self.set_health(f"input/ee_pose_{hand}", ma.ERROR, str(exc), sticky=True)
            return
        with self._lock:
            verdict = self.poses[hand].add(stamp_ns(msg.header.stamp), T)
            if verdict == "ok":
                try:
                    self.exec.set_measured(hand, T, self.now_ns())
                except InputError as exc:
                    self.latency.count(f"ee_pose_{hand}.rejected")
                    self.set_health(f"input/ee_pose_{hand}", ma.ERROR, str(exc), sticky=True)
        if verdict != "ok":
            self.latency.count(f"ee_pose_{hand}.{verdict}")

    def _on_joints(self, msg: JointState) -> None:
        try:
            q = ma.joint_state_to_vector(msg, self.layout.hand_joint_names)
        except ma.MsgAdapterError as exc:
            self.latency.count("joint_states.rejected")
            self.set_health("input/joint_states", ma.ERROR, str(exc), sticky=True)
            return
        with self._lock:
            self.exec.set_measured_hand_q(q, self.now_ns())

    def _on_part(self, part: str, msg: Any) -> None:
        """Chunks come as two messages with one stamp; offer the chunk when both arrived."""
        t0 = stamp_ns(msg.header.stamp)
        now = self.now_ns()
        with self._lock:
            entry = self._pending.setdefault(t0, {"first_ns": now})
            entry[part] = msg
            if len(self._pending) > 4:  # a partner that never came: count and forget the oldest
                oldest = min(self._pending)
                if oldest != t0:
                    del self._pending[oldest]
                    self.latency.count("rejected.UNPAIRED")
            if "arms" not in entry or "hands" not in entry:
                return
            del self._pending[t0]
        self._offer(entry["arms"], entry["hands"], now)

    def _offer(self, arms: MultiDOFJointTrajectory, hands: JointTrajectory, now: int) -> None:
        lay = self.layout
        try:
            arr = ma.msgs_to_chunk(arms, hands, lay)
        except ma.MsgAdapterError as exc:
            self._rejected("MALFORMED", str(exc))
            return
        gap = int(self.pose_max_gap_s * 1e9)
        with self._lock:
            try:
                anchors = {h: self.poses[h].at(arr.t0_ns, gap, edge_tol_ns=lay.period_ns) for h in lay.hands}
            except Exception as exc:  # noqa: BLE001 - PoseUnavailable or similar: refuse, never guess an anchor
                self._rejected("NO_ANCHOR", f"no measured EE pose at t0: {exc}")
                return
            self._next_id += 1
            cid = self._next_id
            t_play = arr.t0_ns if self.latency_matching else now
            chunk = Chunk(t0_ns=t_play, rel_T=arr.rel_T, hand_targets=arr.hand_targets, chunk_id=cid, received_ns=now)
            res = self.exec.offer(chunk, anchors, now)
        if isinstance(res, Rejected):
            self._rejected(res.reason, res.detail)
            return
        self._chunk_received[cid] = now
        self._chunk_t0[cid] = arr.t0_ns
        self.latency.count("chunks_accepted")
        self.latency.record("chunk_age_on_arrival_ms", (now - arr.t0_ns) / 1e6)

    def _rejected(self, reason: str, detail: str) -> None:
        self.latency.count(f"rejected.{reason}")
        self.set_health("chunks", ma.WARN, f"chunk refused ({reason}): {detail}", sticky=True)

    # -- tick loop ------------------------------------------------------------------------------
    def _raise_priority(self) -> None:
        """Real-time scheduling for the tick thread where permitted; a short GIL switch interval so
        the tick thread gets the interpreter back within ~0.5 ms of waking."""
        sys.setswitchinterval(0.0005)
        if self.tick_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.tick_priority)))  # this thread only
            self.get_logger().info(f"tick thread: SCHED_FIFO priority {self.tick_priority}")
        except (PermissionError, OSError, AttributeError) as exc:
            self.get_logger().warning(f"tick thread: no real-time priority ({exc}); jitter may be higher")

    def _loop(self) -> None:
        self._raise_priority()
        period = self.layout.period_ns
        sched = PeriodicSchedule(period, self.now_ns())
        while not self._stop.is_set():
            now = self.now_ns()
            if not sched.is_due(now):
                # one sleep to the deadline: with SCHED_FIFO the wake-up is within ~0.1 ms; no
                # spinning (a spinning real-time thread would starve this process's spin thread)
                time.sleep(sched.sleep_ns(now) / 1e9)
                continue
            missed = sched.advance(now)
            if missed < 0:
                continue
            t_tick = sched.current_tick_ns()
            jitter_ms = abs(sched.jitter_ns(now)) / 1e6
            with self._lock:
                cmd = self.exec.tick(t_tick)
            self._publish(cmd, t_tick)
            self.latency.record("tick_jitter_ms", jitter_ms)
            if missed:
                self.latency.count("missed_ticks", missed)
            self._account(cmd, t_tick)

    def _publish(self, cmd: Any, t_tick: int) -> None:
        # Nothing is commanded before the first valid chunk: the robot is not driven by the stack
        # until the policy has produced something (afterwards a hold repeats the last command).
        if not cmd.has_command or cmd.status in (ExecStatus.NOT_READY, ExecStatus.HOLDING_NO_CHUNK):
            return
        lay = self.layout
        for h in lay.hands:
            self.pub_pose[h].publish(ma.matrix_to_pose_stamped(cmd.T_ee[h], t_tick, lay.base_frame))
        self.pub_hand.publish(ma.vector_to_joint_state(lay.hand_joint_names, cmd.hand_q, t_tick))

    def _account(self, cmd: Any, t_tick: int) -> None:
        now = self.now_ns()
        cid = cmd.chunk_id
        if cid is not None and cid not in self._first_played:
            self._first_played.add(cid)
            self.latency.record("chunk_to_first_command_ms", (now - self._chunk_received.pop(cid, now)) / 1e6)
            self.latency.record("obs_to_command_ms", (now - self._chunk_t0.pop(cid, now)) / 1e6)
        if cmd.status in (ExecStatus.PLAYING, ExecStatus.BLENDING):
            self._holding_since = None
            self.set_health("executor", ma.OK, f"playing chunk {cid}")
        elif cmd.status == ExecStatus.HOLDING_EXHAUSTED:
            self._holding_since = self._holding_since or t_tick
            held_s = (t_tick - self._holding_since) / 1e9
            level = ma.ERROR if held_s >= self.error_after_s else ma.WARN
            self.set_health("executor", level, "no valid chunk: holding the last command")
        elif cmd.status == ExecStatus.HOLDING_NO_CHUNK:
            self.set_health("executor", ma.WARN, "waiting for the first chunk: holding the measured pose")
        else:
            self.set_health("executor", ma.STALE, "no measured pose yet: no command")

    def extra_latency_values(self) -> dict[str, Any]:
        with self._lock:
            snap = self.exec.snapshot()
        return {k: int(v) for k, v in snap.items()}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    return run_node(ExecutorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
