"""sim_node: the MuJoCo robot (dextacwam_ros.sim) on the robot's topics, obeying the executor's commands.

    ros2 run dextacwam_ros sim_node --ros-args -p seed:=3 -p real_time_factor:=1.0

Publishes what a replayed recording publishes to the stack (the cameras, the 10 fingertip images,
/joint_states, /{hand}_arm/ee_pose) and /clock; takes /{hand}_arm/ee_target and /hands/joint_command.
Header stamps are the node's clock at the episode start plus the simulated time; /clock carries the
same time. Refused commands, blow-up resets and the achieved real-time factor are on /dextacwam/latency.

With `lockstep` (core.lockstep) each step from frame time t waits until every node named in
`lockstep_participants` has granted t on the lockstep topic; before its first frame the node waits until those
nodes subscribe to what it publishes, so that no frame is lost to discovery.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState

import msg_adapters as ma
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.lockstep import Barrier, LockstepParams
from dextacwam_ros.nodes.common import COMMAND_QOS, FINGER_QOS, SENSOR_QOS, STATE_QOS, StackNode
from dextacwam_ros.nodes.runner import run_node
from dextacwam_ros.sim.config import SIM_TASKS, SimParams
from dextacwam_ros.sim.tasks import SettledSuccess, make_task
from dextacwam_ros.sim.world import WARNINGS, SimRobot

# Lock-step: how long /clock stays at the origin after every participant subscribed, before the first frame.
LOCKSTEP_CLOCK_SETTLE_S = 0.5


class SimNode(StackNode):
    def __init__(self) -> None:
        super().__init__("sim_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.p = p = cfg[SimParams]
        self.ls = cfg[LockstepParams]
        participants = [n for n in p.lockstep_participants if n]
        if self.ls.lockstep and not (participants and p.publish_clock):
            raise ParamError("sim_node: lockstep needs lockstep_participants and publish_clock")
        self.barrier = Barrier(participants) if self.ls.lockstep else None
        self._granted = threading.Event()
        self.cmd_parts = dict.fromkeys(["hand", *self.layout.hands], 0)  # lock-step: command messages per part
        self.cmd_given_up = 0  # lock-step: announced command ticks a stall went on without
        self.lockstep_wait_s = 0.0
        self.sim = SimRobot(p, lay)
        self._lock = threading.Lock()  # commands (spin thread) vs stepping (sim thread)
        self.pub_cam = {v: self.create_publisher(Image, lay.topic("camera_raw", view=v), SENSOR_QOS) for v in self.sim.cameras}
        self.pub_tac = {k: self.create_publisher(Image, t, FINGER_QOS) for k, t in lay.tactile_topics().items()}
        self.pub_joints = self.create_publisher(JointState, lay.topic("joint_states"), STATE_QOS)
        self.pub_ee = {h: self.create_publisher(PoseStamped, lay.topic("ee_pose", hand=h), STATE_QOS) for h in lay.hands}
        self.pub_clock = (self.create_publisher(Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
                          if p.publish_clock else None)
        for h in lay.hands:
            self.create_subscription(PoseStamped, lay.topic("ee_target", hand=h), lambda m, h=h: self._on_target(h, m), COMMAND_QOS)
        self.create_subscription(JointState, lay.topic("hand_joint_command"), self._on_hand, COMMAND_QOS)
        if self.barrier is not None:
            self.lockstep_subscription(self._on_grant)
        self.frames = 0  # frames published since the start (stamps keep going forward across episode resets)
        self.t0_ns = self.now_ns()
        self.rtf_achieved = 0.0
        self.late_frames = 0
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.set_health("physics", ma.OK, f"episode seed {self.sim.seed}")
        self.task = make_task(p.task, tuple(lay.hands)) if p.task in SIM_TASKS else None
        self.task_start = self.sim.cube_pose()
        self.judge = SettledSuccess(self.task, p.task_settle_s) if self.task is not None else None
        self.task_success = False
        # episode events for an evaluator, as frame numbers (-1: not yet): the first command taken, the first frame judged
        # a success (the goal held with the cube at rest for task_settle_s: SettledSuccess); a frame's header stamp
        # is stamp_origin_ns + frame * frame period (dextacwam-sim-eval)
        self.first_command_frame = -1
        self.task_success_frame = -1
        self.task_goal_error_m = float("nan")  # the cube centre's distance to the goal in the table plane, last judged
        self._thread = threading.Thread(target=self._run, name="sim", daemon=False)
        self._thread.start()
        self.get_logger().info(
            f"simulating {lay.n_fingers_total} fingertips, cameras {list(self.sim.cameras)} at {lay.rate_hz:g} Hz, "
            f"physics step {self.sim.model.opt.timestep * 1e3:g} ms, seed {p.seed}, "
            f"real-time factor {p.real_time_factor:g}")

    # -- commands ---------------------------------------------------------------------------------
    def _refused(self, what: str, why: str) -> None:
        self.latency.count(f"refused.{what}")
        self.set_health("commands", ma.WARN, f"refused {what}: {why}", sticky=True)

    def _on_target(self, hand: str, msg: PoseStamped) -> None:
        try:
            T = ma.pose_to_matrix(msg, self.layout.topic("ee_target", hand=hand))
        except ma.MsgAdapterError as exc:  # non-finite position or a bad quaternion: never reaches the sim
            with self._lock:
                self.sim.counters["refused_nonfinite"] += 1
                self._took_command(hand)
            self._refused(f"{hand}_ee_target", str(exc))
            return
        with self._lock:
            ok = self.sim.set_ee_target(hand, T)
            if ok and self.first_command_frame < 0:
                self.first_command_frame = self.frames
            self._took_command(hand)
        if not ok:
            self._refused(f"{hand}_ee_target", f"position {T[:3, 3].round(3).tolist()} outside the workspace or not a pose")

    def _on_hand(self, msg: JointState) -> None:
        names = [str(n) for n in msg.name]
        with self._lock:
            ok = self.sim.set_hand_targets(names, np.asarray(msg.position, dtype=np.float64))
            if ok and self.first_command_frame < 0:
                self.first_command_frame = self.frames
            self._took_command("hand")
        if not ok:
            self._refused("hand_command", "non-finite values, unknown joint names or a length mismatch")

    def _on_grant(self, node: str, t_ns: int, count: int | None) -> None:
        if self.barrier is None or node not in self.barrier.granted:
            return  # a grant for another world, or from a node this one does not wait for
        with self._lock:
            # the inference node's count is its chunks, for the executor; only the executor's commands come here
            self.barrier.grant(node, t_ns, count if node == "executor_node" else None)
        self._granted.set()

    def _took_command(self, part: str) -> None:
        """Lock-step: one command message (taken or refused) of part `hand` or an arm; the executor's ticks in are
        the fewest of any part (with the lock held)."""
        if self.barrier is None or "executor_node" not in self.barrier.received:
            return
        self.cmd_parts[part] += 1
        self.barrier.received["executor_node"] = min(self.cmd_parts.values()) + self.cmd_given_up
        self._granted.set()

    # -- lock-step ----------------------------------------------------------------------------------
    def _await(self, ready: Any, what: str) -> bool:
        """Wait until ready() (with the lock held) or lockstep_stall_s on the wall clock (counted, reported);
        False if the node is stopping."""
        t0 = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                waiting = ready()
            if not waiting:
                self.lockstep_wait_s += time.monotonic() - t0
                return True
            if time.monotonic() - t0 > self.ls.lockstep_stall_s:
                self.lockstep_stall(self.ls.lockstep_stall_s, f"{what}: {waiting}")
                self.lockstep_wait_s += time.monotonic() - t0
                if self.barrier is not None and "executor_node" in self.barrier.received:  # not again at every frame
                    with self._lock:
                        missing = self.barrier.announced["executor_node"] - self.barrier.received["executor_node"]
                        self.cmd_given_up += max(0, missing)
                        self.barrier.received["executor_node"] += max(0, missing)
                return True
            self._granted.wait(0.01)
            self._granted.clear()
        return False

    def _unmatched(self) -> list[str]:
        """Before the first frame: the published topics nobody subscribes to yet, and the lockstep topic's
        missing grant publishers (discovery), so that the first frames reach the participants."""
        assert self.barrier is not None
        # the fingertip images have a subscriber only where a tactile node runs (none for a vision-only model)
        tac = [*self.pub_tac.values()] if "tactile_node" in self.barrier.granted else []
        pubs = [*self.pub_cam.values(), *tac, self.pub_joints, *self.pub_ee.values()]
        out = [pub.topic_name for pub in pubs if pub.get_subscription_count() < 1]
        n = len(self.barrier.granted)
        if self.pub_clock is not None and self.pub_clock.get_subscription_count() < n:
            out.append(f"/clock ({self.pub_clock.get_subscription_count()} of {n} subscribers)")
        if self.count_publishers(self.layout.topic("lockstep")) < n:
            out.append(f"{self.layout.topic('lockstep')} ({self.count_publishers(self.layout.topic('lockstep'))} of {n} publishers)")
        return out

    def _lockstep_start(self) -> bool:
        """Lock-step: wait until the participants subscribe, with /clock at the origin meanwhile and for
        LOCKSTEP_CLOCK_SETTLE_S after, so that each has a clock before the first frame (a frame that comes before
        its node's first /clock fails that node's stamp check). False if the node is stopping."""
        assert self.barrier is not None and self.pub_clock is not None
        self.set_health("lockstep", ma.OK, f"waiting for {sorted(self.barrier.granted)} to subscribe")
        origin = Clock(clock=ma.ns_to_time(self.t0_ns))
        t0 = time.monotonic()
        settle_until = None
        while not self._stop.is_set():
            self.pub_clock.publish(origin)
            if settle_until is None:
                with self._lock:
                    missing = self._unmatched()
                if not missing:
                    settle_until = time.monotonic() + LOCKSTEP_CLOCK_SETTLE_S
                elif time.monotonic() - t0 > self.ls.lockstep_stall_s:
                    self.lockstep_stall(self.ls.lockstep_stall_s, f"subscribers: {missing}")
                    settle_until = time.monotonic()
            elif time.monotonic() >= settle_until:
                self.lockstep_wait_s += time.monotonic() - t0
                self.set_health("lockstep", ma.OK, f"stepping when {sorted(self.barrier.granted)} grant each frame")
                return True
            self._stop.wait(0.01)
        return False

    # -- the simulation thread ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # noqa: BLE001 - reported, then the node ends (exit status 1)
            self.error = exc
            self.get_logger().error(f"simulation failed: {type(exc).__name__}: {exc}")
            self.finished = True
        finally:
            self.sim.close()  # the renderer's GL context belongs to this thread

    def _loop(self) -> None:
        period_wall = self.sim.frame_ns / 1e9 / self.p.real_time_factor
        # the renderer's first frame (its GL context) takes a while: made before the clock starts, so the stamps
        # do not begin behind the wall clock and stay there
        self.sim.observe()
        self.t0_ns = self.now_ns()
        if self.barrier is not None and not self._lockstep_start():
            return
        start = last = time.monotonic()
        while not self._stop.is_set():
            if self.barrier is not None and self.frames > 0:
                t_now = self.t0_ns + self.frames * self.sim.frame_ns
                if not self._await(lambda b=self.barrier, t=t_now: b.blocking(t), f"grants of frame {self.frames}"):
                    break
            with self._lock:
                resets = self.sim.counters["blowup_resets"]
                if not self.sim.step():
                    why = WARNINGS[-1] if WARNINGS else "non-finite state"
                    self.set_health("physics", ma.WARN, f"blow-up, episode reset ({resets + 1} so far): {why}", sticky=True)
                    self.task_start = self.sim.cube_pose()
                    if self.task is not None:
                        self.judge = SettledSuccess(self.task, self.p.task_settle_s)
                if self.task is not None and self.frames % 10 == 0:
                    self._report_task()
            obs = self.sim.observe()  # reads the state only; commands meanwhile change targets, not the state
            self.frames += 1
            last = time.monotonic()
            self._publish(obs, self.t0_ns + self.frames * self.sim.frame_ns)
            elapsed = time.monotonic() - start
            self.rtf_achieved = self.frames * self.sim.frame_ns / 1e9 / max(elapsed, 1e-9)
            # lock-step: a frame comes at most real_time_factor x faster than the one before (waits are not
            # made up for); otherwise on a grid from the start, so that the average rate is real_time_factor
            delay = (last if self.barrier is not None else start + (self.frames - 1) * period_wall) + period_wall - time.monotonic()
            if delay < 0:
                self.late_frames += 1
            elif self._stop.wait(delay):
                break

    def _report_task(self) -> None:
        cube = self.sim.cube_pose()
        self.task_success = self.judge.update(self.frames * self.sim.frame_ns / 1e9, self.task_start, cube,
                                              self.sim.cube_touched)
        self.task_goal_error_m = float(np.linalg.norm(cube[:2, 3] - self.task.goal(self.task_start)[:2]))
        if self.task_success and self.task_success_frame < 0:
            self.task_success_frame = self.frames + 1  # the state after this step is published as the next frame
        self.set_health("task", ma.OK, f"{self.p.task}: {'success' if self.task_success else 'not yet'}",
                        cube=cube[:3, 3].round(4).tolist(), goal=self.task.goal(self.task_start).round(4).tolist(),
                        touched_by=sorted(self.sim.cube_touched))

    def _publish(self, obs: Any, t_ns: int) -> None:
        lay = self.layout
        clock_first = self.barrier is not None  # lock-step: each node has the frame's time before its data
        if clock_first and self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=ma.ns_to_time(t_ns)))
        for v, img in obs.cameras.items():
            self.pub_cam[v].publish(ma.array_to_image(img, "rgb8", t_ns, f"{v}_camera_optical_frame"))
        for (h, f), img in obs.tactile.items():
            self.pub_tac[(h, f)].publish(ma.array_to_image(img, "mono8", t_ns, f"{h}_{f}_tactile"))
        self.pub_joints.publish(ma.vector_to_joint_state(obs.joint_names, obs.position, t_ns, obs.velocity, obs.effort))
        for h, T in obs.ee.items():
            self.pub_ee[h].publish(ma.matrix_to_pose_stamped(T, t_ns, lay.base_frame))
        if self.pub_clock is not None and not clock_first:
            self.pub_clock.publish(Clock(clock=ma.ns_to_time(t_ns)))

    def extra_latency_values(self) -> dict[str, Any]:
        with self._lock:
            counters = dict(self.sim.counters)
        return {"frames": self.frames, "late_frames": self.late_frames, "real_time_factor": round(self.rtf_achieved, 3),
                "episode": self.sim.episode, "task_success": int(self.task_success),
                "task_success_frame": self.task_success_frame, "first_command_frame": self.first_command_frame,
                "task_goal_error_m": round(self.task_goal_error_m, 4), "stamp_origin_ns": self.t0_ns,
                **({"lockstep_wait_s": round(self.lockstep_wait_s, 2), "lockstep_stalls": self.latency.counter("lockstep.stalls")}
                   if self.barrier is not None else {}), **counters}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.get_logger().info(f"stopped after {self.frames} frames, real-time factor {self.rtf_achieved:.2f}, "
                               f"late frames {self.late_frames}, counters {self.sim.counters}")


def main(args: list[str] | None = None) -> int:
    holder: list[SimNode] = []

    def factory() -> SimNode:
        holder.append(SimNode())
        return holder[0]

    rc = run_node(factory, args)
    return 1 if holder and holder[0].error is not None else rc


if __name__ == "__main__":
    import sys

    sys.exit(main())
