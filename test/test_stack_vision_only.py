"""The inference node with a vision-only model (tactile_mode none), as its own process on real DDS: it publishes
chunks from camera, joint-state and pose input alone (no compressor runs, no latent request is sent), refuses the
tactile latents it is sent, and still refuses an observation whose joint state is missing."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from stack_harness import Probe, model_ready, start_stack
from std_msgs.msg import Header

import msg_adapters as ma
from dextacwam_ros.model import load_model_config

pytestmark = pytest.mark.timeout(900)


def test_vision_only_inference_node_needs_no_tactile_latents_and_refuses_them(tmp_path):
    cfg = tmp_path / "model_micro_vision_only.yaml"
    cfg.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    b = start_stack(tmp_path, nodes=["inference_node"],
                    overrides={"inference_node": ["checkpoint:=none", f"model_config:={cfg}", "warmup_runs:=1"]})
    probe = Probe()
    lay = probe.lay
    requests: list[int] = []
    probe.node.create_subscription(Header, lay.topic("tactile_latent_request"), lambda m: requests.append(1), 10)
    cam = probe.publisher(Image, lay.topic("vision", view="head"))
    joints = probe.publisher(JointState, lay.topic("joint_states"))
    poses = {h: probe.publisher(PoseStamped, lay.topic("ee_pose", hand=h)) for h in lay.hands}
    latents = probe.publisher(Image, lay.topic("tactile_latent"))
    stop, send_joints = threading.Event(), threading.Event()
    send_joints.set()
    rgb = np.zeros((*lay.image_hw, 3), np.uint8)
    T = np.eye(4)
    T[:3, 3] = (0.4, 0.2, 0.3)

    def feed() -> None:  # the robot's sensors at the frame rate, stamped with the ROS clock
        while not stop.is_set():
            t = probe.now_ns()
            cam.publish(ma.array_to_image(rgb, "rgb8", t))
            if send_joints.is_set():
                joints.publish(ma.vector_to_joint_state(list(lay.all_joint_names), np.zeros(len(lay.all_joint_names)), t))
            for pub in poses.values():
                pub.publish(ma.matrix_to_pose_stamped(T, t, lay.base_frame))
            time.sleep(lay.period_ns / 1e9)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()

    def value(key: str) -> float:
        return float(probe.latency.get("inference_node", {}).get(key, 0) or 0)

    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        probe.wait_for(lambda: len(probe.chunks) >= 2, 120, "chunks from camera, joint and pose input alone")
        assert not requests, f"{len(requests)} tactile latent request(s) sent by a vision-only inference node"
        # a tactile input is refused, counted and reported, never used
        z = np.zeros((len(lay.hands), 128, 6, 6, 8), np.float32)
        t_lat = time.monotonic()
        while not any("no tactile views" in d.message and d.level == ma.ERROR
                      for d in probe.diag_since(t_lat, "inference_node/input/tactile_latent")):
            assert time.monotonic() - t_lat < 60.0, f"tactile latents not refused; last:\n{probe.diag_summary()}"
            latents.publish(ma.hand_latents_to_image(z, probe.now_ns(), frame_id="tactile_latent"))
            time.sleep(0.2)
        probe.wait_for(lambda: value("tactile_latent.rejected_no_tactile_views") >= 1, 30, "refused latents counted")
        # the joint state stops: observations are refused naming it, no chunk comes from after it
        send_joints.clear()
        t_stop = probe.now_ns()
        probe.wait_for(lambda: value("refused.joint_states.NOT_SYNCHRONISED") >= 1, 60, "refused without joint state")
        with probe.lock:
            late = [s for s in probe.chunk_stamps if s > t_stop + 50_000_000]
        assert not late, f"{len(late)} chunk(s) from observations after the joint state stopped"
        send_joints.set()
        n = len(probe.chunks)
        probe.wait_for(lambda: len(probe.chunks) > n, 60, "chunks again with the joint state back")
        assert not requests and not b.dead(), [c.name for c in b.dead()]
    finally:
        stop.set()
        feeder.join(timeout=2.0)
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
