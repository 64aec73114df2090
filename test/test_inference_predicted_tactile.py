"""The inference node's predicted fingertip images, as its own process on real DDS (micro model, the test
standing in for the sensors and the compressor): off by default, none are published; with
publish_predicted_tactile on, each hand's predicted images arrive as mono8 at the model's image size, stamped
at their predicted frames' times after the chunk's observation, and the node counts them."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from stack_harness import Probe, model_ready, start_stack
from std_msgs.msg import Header

import msg_adapters as ma
from dextacwam_ros.model import load_model_config
from dextacwam_ros.policy.prediction import frame_offsets_ns

pytestmark = pytest.mark.timeout(900)

MICRO = ["checkpoint:=none", "model_config:=micro", "warmup_runs:=1", "num_steps:=2"]


class Robot:
    """Camera, joint states and EE poses at the frame rate; each latent request answered with latents of the
    newest camera stamp (what the compressor would send)."""

    def __init__(self, probe: Probe) -> None:
        lay, cfg = probe.lay, load_model_config("micro")
        self.probe, self.stop, self.last_t = probe, threading.Event(), 0
        self.cam = probe.publisher(Image, lay.topic("vision", view="head"))
        self.joints = probe.publisher(JointState, lay.topic("joint_states"))
        self.poses = [probe.publisher(PoseStamped, lay.topic("ee_pose", hand=h)) for h in lay.hands]
        self.latents = probe.publisher(Image, lay.topic("tactile_latent"))
        self.z = np.zeros((len(lay.hands), cfg.latent_channels, cfg.t_lat, *cfg.latent_hw), np.float32)
        probe.node.create_subscription(Header, lay.topic("tactile_latent_request"), self._on_request, 10)
        self.thread = threading.Thread(target=self._feed, daemon=True)
        self.thread.start()

    def _on_request(self, _msg: Header) -> None:
        if self.last_t:
            self.latents.publish(ma.hand_latents_to_image(self.z, self.last_t, frame_id="tactile_latent"))

    def _feed(self) -> None:
        lay = self.probe.lay
        rgb, names = np.zeros((*lay.image_hw, 3), np.uint8), list(lay.all_joint_names)
        T = np.eye(4)
        T[:3, 3] = (0.4, 0.2, 0.3)
        while not self.stop.is_set():
            t = self.probe.now_ns()
            for pub in self.poses:
                pub.publish(ma.matrix_to_pose_stamped(T, t, lay.base_frame))
            self.joints.publish(ma.vector_to_joint_state(names, np.zeros(len(names)), t))
            self.cam.publish(ma.array_to_image(rgb, "rgb8", t))
            self.last_t = t
            time.sleep(lay.period_ns / 1e9)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)


def test_predicted_fingertip_images_only_when_asked(tmp_path):
    probe = Probe()
    lay = probe.lay
    images: list[tuple[str, Image]] = []
    for h in lay.hands:
        probe.node.create_subscription(Image, lay.topic("predicted_tactile", hand=h),
                                       lambda m, h=h: images.append((h, m)), 50)
    robot = Robot(probe)
    b = None
    try:
        # off (the default): chunks, but no predicted image and no rollout
        b = start_stack(tmp_path / "off", nodes=["inference_node"], overrides={"inference_node": MICRO})
        probe.wait_for(model_ready(probe), 300, "inference node ready (prediction off)")
        probe.wait_for(lambda: len(probe.chunks) >= 3, 120, "chunks with prediction off")
        probe.wait_for(lambda: probe.counter("inference_node", "chunks") >= 3, 30, "the node's report of its chunks")
        with probe.lock:
            report = dict(probe.latency["inference_node"])
        assert not images and "predicted_tactile.views" not in report and "predicted_tactile.rollouts" not in report
        b.stop(grace_s=5.0)
        with probe.lock:
            probe.diag.clear()
            probe.latency.clear()
            n_off = len(probe.chunks)
        # on: every hand's predicted frames, stamped after their chunk's observation
        b = start_stack(tmp_path / "on", nodes=["inference_node"], overrides={"inference_node": [
            *MICRO, "publish_predicted_tactile:=true", "predicted_tactile_steps:=2"]})
        probe.wait_for(model_ready(probe), 300, "inference node ready (prediction on)")
        probe.wait_for(lambda: {h for h, _ in images} == set(lay.hands), 180, "predicted images of both hands")
        probe.wait_for(lambda: probe.counter("inference_node", "predicted_tactile.images_published") >= 1, 60,
                       "published images counted")
        assert probe.counter("inference_node", "predicted_tactile_rollout_ms.count") >= 1
        assert probe.counter("inference_node", "predicted_tactile.views") == len(lay.hands)
        with probe.lock:
            got, chunk_stamps = list(images), probe.chunk_stamps[n_off:]
        offsets = set(frame_offsets_ns(lay, load_model_config("micro"), 9))
        for h, m in got:
            img = ma.image_to_array(m)
            assert m.encoding == "mono8" and img.shape == lay.image_hw and img.dtype == np.uint8
            assert m.header.frame_id == f"{h}_hand"
            t = ma.time_to_ns(m.header.stamp)
            assert any(t - s in offsets for s in chunk_stamps), (t, chunk_stamps)  # a predicted frame of a chunk's t_obs
        assert not b.dead(), [c.name for c in b.dead()]
    finally:
        robot.close()
        probe.close()  # before the stack leaves (stack_harness.teardown)
        if b is not None:
            b.stop(grace_s=5.0)
