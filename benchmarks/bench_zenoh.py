"""Latency the Zenoh bridge adds per image, raw and compressed, against DDS on one domain.

    python -m benchmarks.bench_zenoh [--frames 150] [--no-write]

The images are the ones that cross in the split deployment, made from the demo bag: the camera
node's RGB 192x256 frame and the tactile node's 8UC5 192x256 hand stack. Each is published at
30 Hz, stamped at publishing; the receiver takes (arrival - stamp) on the same host clock:
- dds: publisher and subscriber on one ROS domain (the single-host stack);
- bridge raw / bridge compressed: publisher on domain A, subscriber on domain B, linked only by two
  zenoh_bridge processes (robot side, GPU side) over Zenoh TCP on localhost. Compressed: JPEG q90
  for the camera frame, PNG level 1 for the stack, as `dextacwam-stack --compress-images`.
Also each image's size raw and compressed and the codec cost in this process, and the bridges'
own encode/decode figures from /dextacwam/latency. Writes
the `bench_zenoh` section of docs/remote.md. Localhost: no network time is in these figures.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from dextacwam_ros.core.timing import summarize

ROOT = Path(__file__).resolve().parents[1]


def frames() -> dict[str, tuple[np.ndarray, str]]:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    import msg_adapters as ma
    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.core.preprocess import tactile_to_model, to_model_image
    from dextacwam_ros.layout import load_layout

    lay = load_layout()
    cam, fingers = None, {}
    with open_bag(ROOT / "bags" / "demo") as bag:
        for m in bag.messages():
            if m.topic == lay.topic("camera_raw", view="head") and cam is None:
                cam = ma.image_to_rgb(deserialize_message(m.rawdata, Image))
            if m.topic in lay.tactile_topics().values() and m.topic.startswith("/tactile/left/"):
                fingers.setdefault(m.topic, ma.image_to_array(deserialize_message(m.rawdata, Image)))
            if cam is not None and len(fingers) == 5:
                break
    stack = np.stack([tactile_to_model(f, lay.image_hw) for f in fingers.values()], axis=2)
    return {lay.topic("vision", view="head"): (to_model_image(cam, lay.image_hw), "rgb8"),
            lay.topic("tactile", hand="left"): (stack, "8UC5")}


def measure(pub_side, sub_side, images, n: int) -> dict[str, list[float]]:
    import msg_adapters as ma

    lat: dict[str, list[float]] = {t: [] for t in images}
    pubs = {t: pub_side.publisher(t, "sensor_msgs/msg/Image") for t in images}

    def on(topic):
        def cb(msg):
            lat[topic].append((sub_side.node.get_clock().now().nanoseconds - ma.time_to_ns(msg.header.stamp)) / 1e6)
        return cb

    from sensor_msgs.msg import Image

    for t in images:
        sub_side.node.create_subscription(Image, t, on(t), sub_side.qos())
    t0 = time.monotonic()
    while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() - t0 < 20:
        time.sleep(0.1)
    time.sleep(1.0)
    for t, (arr, enc) in images.items():  # warm-up: routes, codecs, first allocations
        pubs[t].publish(ma.array_to_image(arr, enc, pub_side.node.get_clock().now().nanoseconds))
    time.sleep(1.0)
    for v in lat.values():
        v.clear()
    period = 1 / 30
    t_next = time.monotonic()
    for _ in range(n):
        for t, (arr, enc) in images.items():
            pubs[t].publish(ma.array_to_image(arr, enc, pub_side.node.get_clock().now().nanoseconds))
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
    time.sleep(1.0)
    return lat


def summary(v: list[float]) -> str:
    if not v:
        return "none arrived"
    s = summarize(v, (50.0, 95.0))
    return f"{s['p50']:.2f} / {s['p95']:.2f} / {s['max']:.1f}"


def run_bridged(tmp: Path, images, n: int, codec: str, d_a: int, d_b: int):
    from zenoh_harness import RosSide, free_port, start_bridge, wait_for

    port = free_port()
    routes = "routes:=[" + ", ".join(f"'robot {t} sensor_msgs/msg/Image image {codec}'" for t in images) + "]"
    robot = start_bridge(tmp / codec, d_a, "robot", "gpu", routes, listen=f"tcp/127.0.0.1:{port}")
    gpu = start_bridge(tmp / codec, d_b, "gpu", "robot", routes, connect=f"tcp/127.0.0.1:{port}")
    a, b = RosSide(d_a, "bench_a"), RosSide(d_b, "bench_b")
    try:
        wait_for(lambda: any(d[2] == 0 for d in a.diag_since(0, "zenoh_bridge_robot/peer")), 30, "bridges connected")
        lat = measure(a, b, images, n)
        time.sleep(1.0)  # one more /dextacwam/latency period
        return lat, dict(a.latency.get("zenoh_bridge_robot", {})), dict(b.latency.get("zenoh_bridge_gpu", {}))
    finally:
        a.close()
        b.close()
        robot.stop()
        gpu.stop()


def codec_costs(images, reps: int = 30) -> list[str]:
    """Per topic: bytes raw and compressed, encode and decode ms (median of reps, this process)."""
    from dextacwam_ros.bridge import codecs

    rows = []
    for t, (arr, enc) in images.items():
        data, fmt = codecs.encode(arr, enc, "auto")
        te, td = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            data, fmt = codecs.encode(arr, enc, "auto")
            t1 = time.perf_counter()
            codecs.decode(data, fmt)
            te.append((t1 - t0) * 1e3)
            td.append((time.perf_counter() - t1) * 1e3)
        rows.append(f"| `{t}` | {enc} {arr.shape[0]}x{arr.shape[1]} | {arr.nbytes / 1024:.0f} | {fmt.split(';')[1].split()[0]} "
                    f"| {len(data) / 1024:.1f} | {np.median(te):.2f} | {np.median(td):.2f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    import sys

    sys.path.insert(0, str(ROOT / "test"))
    from dextacwam_ros.ros_env import configure_ros_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="images per topic and run (30 Hz)")
    ap.add_argument("--domain", type=int, default=1 + os.getpid() % 50)
    ap.add_argument("--no-write", action="store_true", help="print only, do not update docs/remote.md")
    a = ap.parse_args(argv)
    configure_ros_env(domain_id=a.domain)
    from zenoh_harness import RosSide

    images = frames()
    load0 = os.getloadavg()[0]
    text = ["| topic | image | raw KB | codec | compressed KB | encode ms | decode ms |", "|---|---|---|---|---|---|---|"]
    text += codec_costs(images)
    text += ["", "| path | topic | arrival - stamp, ms p50 / p95 / max | arrived / sent | bridges' encode / decode ms p50, both images |",
             "|---|---|---|---|---|"]
    one = RosSide(a.domain, "bench_dds")
    try:
        lat = measure(one, one, images, a.frames)
    finally:
        one.close()
    text += [f"| DDS, one domain | `{t}` | {summary(lat[t])} | {len(lat[t])} / {a.frames} | |" for t in images]
    with tempfile.TemporaryDirectory() as tmp:
        for codec, label in (("raw", "bridge pair, raw CDR"), ("auto", "bridge pair, compressed")):
            lat, snd, rcv = run_bridged(Path(tmp), images, a.frames, codec, a.domain, a.domain + 50)
            cost = (f"{float(snd['encode_ms.p50']):.2f} / {float(rcv['decode_ms.p50']):.2f}"
                    if "encode_ms.p50" in snd and "decode_ms.p50" in rcv else "")
            text += [f"| {label} | `{t}` | {summary(lat[t])} | {len(lat[t])} / {a.frames} | {cost} |" for t in images]
    load1 = os.getloadavg()[0]
    text.append("")
    text.append(f"`python -m benchmarks.bench_zenoh --frames {a.frames}`: {platform.machine()}, {os.cpu_count()} cores, "
                f"1-min load average {load0:.1f} at the start and {load1:.1f} at the end (other work on the machine), "
                "localhost TCP, both topics at 30 Hz, both bridges and both endpoints on this machine. "
                "Images the receiving bridge could not take in time are superseded (latest only): arrived < sent.")
    out = "\n".join(text)
    print(out)
    if not a.no_write:
        from benchmarks.report import DOCS, write_section

        write_section(DOCS / "remote.md", "bench_zenoh", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
