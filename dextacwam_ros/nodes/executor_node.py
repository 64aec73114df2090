"""executor_node: the 30 Hz chunk executor.

A dedicated thread ticks on a drift-free grid (core.timing.PeriodicSchedule) and asks the
ROS-free ChunkExecutor for the command of the scheduled tick time: the step of the newest valid
chunk that covers "now" (steps elapsed during inference are skipped), blended at chunk switches,
clamped per tick, held when no valid chunk covers now. Each chunk's anchor is the measured EE
pose interpolated at the chunk's observation time t0 (core.pose_history), the same function the
inference node used to build the state, so T_abs = T_anchor . T_rel uses ONE anchor per chunk.

With `lockstep` (core.lockstep.ExecutorGate) a tick waits for the frame's measured state (EE poses, joint
states), for the inference node's grant of the frame before it and for every chunk that grant announces; a
chunk observed at t0 is held back and offered at the tick at t0 + lockstep_latency_s (whole frames); each
tick, once done, grants its time to sim_node with its count of ticks that published a command. The measured
state is then timed by its stamp, not by its arrival.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core import realtime
from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.chunk_intake import ChunkPairer, ExecutorNodeParams, FirstCommandLatency, HoldHealth
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.executor import ChunkExecutor, ExecStatus, ExecutorParams, Rejected, switch_values
from dextacwam_ros.core.lockstep import ExecutorGate, LockstepLatencyParams, LockstepParams, inputs_until, latency_frames, newest_pose_stamp
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.rtc import SwitchParams
from dextacwam_ros.core.run_report import command_gap_ticks
from dextacwam_ros.core.timing import PeriodicSchedule
from dextacwam_ros.nodes.common import CHUNK_QOS, RECORD_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node

SIM_TIME_POLL_S = 0.002  # with use_sim_time: the longest wall-clock sleep between looks at the clock


class ExecutorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("executor_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.params, self.node_params = cfg[ExecutorParams], cfg[ExecutorNodeParams]
        self.exec = ChunkExecutor(lay, self.params, cfg[SwitchParams].policy)  # the stack-wide switch_policy
        self.poses = {h: PoseHistory(max_age_ns=int(self.node_params.pose_history_s * 1e9)) for h in lay.hands}
        self._lock = threading.Lock()
        self.pairer = ChunkPairer()
        self.first_command = FirstCommandLatency()
        self.hold = HoldHealth(self.node_params.error_after_s)
        self._next_id = 0
        self._stop = threading.Event()
        self.ls = cfg[LockstepParams]
        self.gate = (ExecutorGate(latency_frames(cfg[LockstepLatencyParams].lockstep_latency_s, lay.period_ns), lay.period_ns)
                     if self.ls.lockstep else None)
        self.pub_grant = self.lockstep_publisher() if self.ls.lockstep else None
        self.command_ticks = 0  # ticks that published a command
        self.last_command_ns: int | None = None  # stamp of the last published command
        self.joints_stamp: int | None = None  # the newest joint states' stamp (lock-step: the measured state's frame)
        if self.ls.lockstep:
            self.lockstep_subscription(self._on_grant)

        self.pub_pose = {h: self.create_publisher(PoseStamped, lay.topic("ee_target", hand=h), RECORD_QOS) for h in lay.hands}
        self.pub_hand = self.create_publisher(JointState, lay.topic("hand_joint_command"), RECORD_QOS)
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
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("ee_pose", hand=hand), f"ee_pose_{hand}", f"input/ee_pose_{hand}"):
            return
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
                    # lock-step: the frame's time, not when it came (which depends on the machine)
                    self.exec.set_measured(hand, T, stamp_ns(msg.header.stamp) if self.gate is not None else self.now_ns())
                except InputError as exc:
                    self.latency.count(f"ee_pose_{hand}.rejected")
                    self.set_health(f"input/ee_pose_{hand}", ma.ERROR, str(exc), sticky=True)
        if verdict != "ok":
            self.latency.count(f"ee_pose_{hand}.{verdict}")

    def _on_joints(self, msg: JointState) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("joint_states"), "joint_states", "input/joint_states"):
            return
        try:
            q = ma.joint_state_to_vector(msg, self.layout.hand_joint_names)
        except ma.MsgAdapterError as exc:
            self.latency.count("joint_states.rejected")
            self.set_health("input/joint_states", ma.ERROR, str(exc), sticky=True)
            return
        t = stamp_ns(msg.header.stamp)
        with self._lock:
            self.exec.set_measured_hand_q(q, t if self.gate is not None else self.now_ns())
            self.joints_stamp = t if self.joints_stamp is None else max(self.joints_stamp, t)

    def _on_part(self, part: str, msg: Any) -> None:
        """Chunks come as two messages with one stamp; offer the chunk when both arrived."""
        now = self.now_ns()
        with self._lock:
            unpaired = self.pairer.unpaired
            entry = self.pairer.offer(part, stamp_ns(msg.header.stamp), msg)
            if self.pairer.unpaired > unpaired:  # a partner that never came
                self.latency.count("rejected.UNPAIRED", self.pairer.unpaired - unpaired)
        if entry is not None:
            if self.gate is not None:  # lock-step: offered at the tick that plays it (_offer_due)
                with self._lock:
                    self.gate.hold(stamp_ns(msg.header.stamp), entry)
                return
            self._offer(entry["arms"], entry["hands"], now)

    def _on_grant(self, node: str, t_ns: int, chunks: int | None) -> None:
        if node == "inference_node" and self.gate is not None:
            with self._lock:
                self.gate.on_grant(t_ns, chunks)

    def _lockstep_wait(self, t_next: int, since: float) -> bool:
        """Lock-step: True while the tick at t_next must wait (for at most lockstep_stall_s on the wall clock)."""
        assert self.gate is not None
        with self._lock:
            inputs = inputs_until([self.joints_stamp] + [newest_pose_stamp(self.poses[h]) for h in self.layout.hands])
            why = self.gate.may_tick(t_next, inputs)
            if why is None:
                return False
            if time.monotonic() - since <= self.ls.lockstep_stall_s:
                return True
            self.gate.announced = self.gate.received  # go on without it: counted, the episode is not exact
        self.lockstep_stall(self.ls.lockstep_stall_s, why)
        return False

    def _offer_due(self, t_tick: int) -> None:
        assert self.gate is not None
        with self._lock:
            due = self.gate.due(t_tick)
        for entry in due:
            self._offer(entry["arms"], entry["hands"], t_tick)

    def _offer(self, arms: MultiDOFJointTrajectory, hands: JointTrajectory, now: int) -> None:
        lay = self.layout
        try:
            arr = ma.msgs_to_chunk(arms, hands, lay)
        except ma.MsgAdapterError as exc:
            self._rejected("MALFORMED", str(exc))
            return
        gap = int(self.node_params.pose_max_gap_s * 1e9)
        with self._lock:
            try:
                anchors = {h: self.poses[h].at(arr.t0_ns, gap, edge_tol_ns=lay.period_ns) for h in lay.hands}
            except Exception as exc:  # noqa: BLE001 - PoseUnavailable or similar: refuse, never guess an anchor
                self._rejected("NO_ANCHOR", f"no measured EE pose at t0: {exc}")
                return
            self._next_id += 1
            cid = self._next_id
            t_play = arr.t0_ns if self.node_params.latency_matching else now
            chunk = Chunk(t0_ns=t_play, rel_T=arr.rel_T, hand_targets=arr.hand_targets, chunk_id=cid, received_ns=now)
            res = self.exec.offer(chunk, anchors, now)
        if isinstance(res, Rejected):
            self._rejected(res.reason, res.detail)
            return
        with self._lock:
            self.first_command.accepted(cid, now, arr.t0_ns)
        self.latency.count("chunks_accepted")
        self.latency.record("chunk_age_on_arrival_ms", (now - arr.t0_ns) / 1e6)

    def _rejected(self, reason: str, detail: str) -> None:
        self.latency.count(f"rejected.{reason}")
        self.set_health("chunks", ma.WARN, f"chunk refused ({reason}): {detail}", sticky=True)

    # -- tick loop ------------------------------------------------------------------------------
    def _raise_priority(self) -> None:
        """Real-time scheduling for the tick thread (stack.NodeSpec, core.realtime); a short GIL switch
        interval so the tick thread gets the interpreter back within ~0.5 ms of waking."""
        sys.setswitchinterval(0.0005)
        prio, why = realtime.apply("thread")
        if why:
            self.get_logger().warning(f"tick thread: {why}; jitter may be higher")
        elif prio:
            self.get_logger().info(f"tick thread: SCHED_FIFO priority {prio}")

    def _loop(self) -> None:
        self._raise_priority()
        period = self.layout.period_ns
        sched: PeriodicSchedule | None = None
        clock = self.get_clock()
        waiting_since: float | None = None  # lock-step: since when the due tick waits
        while not self._stop.is_set():
            # use_sim_time: ticks follow /clock, which may run slower or faster than the wall clock, so the
            # thread sleeps in short wall-clock steps; and the grid starts only once a /clock has arrived
            sim = bool(getattr(clock, "ros_time_is_active", False))
            now = self.now_ns()
            if sim and now == 0:
                time.sleep(SIM_TIME_POLL_S)
                continue
            if sched is None:
                sched = PeriodicSchedule(period, now)
            if not sched.is_due(now):
                # one sleep to the deadline: with SCHED_FIFO the wake-up is within ~0.1 ms; no
                # spinning (a spinning real-time thread would starve this process's spin thread)
                wait_s = sched.sleep_ns(now) / 1e9
                time.sleep(min(wait_s, SIM_TIME_POLL_S) if sim else wait_s)
                continue
            if self.gate is not None:
                waiting_since = waiting_since or time.monotonic()
                if self._lockstep_wait(sched.next_deadline_ns(), waiting_since):
                    time.sleep(SIM_TIME_POLL_S)
                    continue
                waiting_since = None
            missed = sched.advance(now)
            if missed < 0:
                continue
            t_tick = sched.current_tick_ns()
            jitter_ms = abs(sched.jitter_ns(now)) / 1e6
            if self.gate is not None:
                self._offer_due(t_tick)
            with self._lock:
                cmd = self.exec.tick(t_tick)
            self._publish(cmd, t_tick)
            self.latency.record("tick_jitter_ms", jitter_ms)
            if missed:
                self.latency.count("missed_ticks", missed)
            self._account(cmd, t_tick)
            if self.gate is not None:  # after the accounting: until the grant the clock stays at t_tick
                self.gate.ticked = True
                self.publish_grant(self.pub_grant, t_tick, self.command_ticks)

    def _publish(self, cmd: Any, t_tick: int) -> None:
        # Nothing is commanded before the first valid chunk: the robot is not driven by the stack
        # until the policy has produced something (afterwards a hold repeats the last command).
        if not cmd.has_command or cmd.status in (ExecStatus.NOT_READY, ExecStatus.HOLDING_NO_CHUNK):
            return
        lay = self.layout
        for h in lay.hands:
            self.pub_pose[h].publish(ma.matrix_to_pose_stamped(cmd.T_ee[h], t_tick, lay.base_frame))
        self.pub_hand.publish(ma.vector_to_joint_state(lay.hand_joint_names, cmd.hand_q, t_tick))
        self.command_ticks += 1  # lock-step: announced in the tick's grant
        # ticks between this command and the previous one that brought none (skipped or not commanded): every
        # subscriber sees the same gap in the stamps, so the monitor can tell its own losses from it
        gap = command_gap_ticks(self.last_command_ns, t_tick, lay.period_ns)
        if gap:
            self.latency.count("command_gap_ticks", gap)
        self.last_command_ns = t_tick

    def _account(self, cmd: Any, t_tick: int) -> None:
        with self._lock:
            first = self.first_command.played(cmd.chunk_id, self.now_ns())
        if first is not None:
            self.latency.record("chunk_to_first_command_ms", first[0])
            self.latency.record("obs_to_command_ms", first[1])
        for name, value in switch_values(cmd.switch).items():
            self.latency.record(name, value)
        self.set_health("executor", *self.hold.status(cmd.status, cmd.chunk_id, t_tick))

    def extra_latency_values(self) -> dict[str, Any]:
        with self._lock:
            snap = self.exec.snapshot()
        return {"switch_policy": self.exec.switch_policy.value, **{k: int(v) for k, v in snap.items()}}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    return run_node(ExecutorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
