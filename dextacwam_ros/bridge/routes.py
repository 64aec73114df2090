"""Which topics cross the bridge, in which direction, with which QoS and image codec.

One route table serves both sides: each route names the side that publishes the topic on its
own ROS graph (`source`); that side's bridge forwards it to Zenoh, the other side's bridge takes
it from Zenoh and publishes it. A topic is routed in one direction only, so nothing loops.

Route spec (a string, as a ROS parameter holds it): `<source> <topic> <pkg/msg/Type> <qos> [codec]`,
or `stack` for the split deployment's routes, built from params/layout.yaml (stack_routes).
"""

from __future__ import annotations

from dataclasses import dataclass

from dextacwam_ros.bridge.codecs import CODECS
from dextacwam_ros.bridge.errors import BridgeConfigError
from dextacwam_ros.bridge.keys import topic_to_key

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
COMPRESSED_SUFFIX = "compressed"  # image_transport's name for the compressed form of a topic


@dataclass(frozen=True)
class QosClass:
    """How one kind of traffic is carried.

    depth: ROS keep-last depth of the bridge's subscription and publisher, and of its receive
    queue per key. reliable/block/priority/express: the Zenoh publisher's reliability, congestion
    control (BLOCK waits for room, DROP discards), priority (zenoh.Priority member) and express
    (no batching). latest_only: the receiving bridge keeps only the newest sample of a key.
    """

    name: str
    depth: int
    reliable: bool
    block: bool
    priority: str
    express: bool
    latest_only: bool


QOS_CLASSES: dict[str, QosClass] = {c.name: c for c in (
    # camera and tactile images: a newer frame replaces an old one anywhere on the way
    QosClass("image", depth=1, reliable=False, block=False, priority="DATA", express=True, latest_only=True),
    # joint states and EE poses: every sample (the state and anchor interpolation need them all)
    QosClass("state", depth=100, reliable=True, block=True, priority="INTERACTIVE_LOW", express=True, latest_only=False),
    # action chunks: every chunk, ahead of state and images
    QosClass("chunk", depth=2, reliable=True, block=True, priority="INTERACTIVE_HIGH", express=True, latest_only=False),
    # commands to the robot: every one, first
    QosClass("command", depth=100, reliable=True, block=True, priority="REAL_TIME", express=True, latest_only=False),
    # /diagnostics, /dextacwam/latency: reliable, but never holding up the bridge
    QosClass("status", depth=10, reliable=True, block=False, priority="DATA_LOW", express=False, latest_only=False),
)}


@dataclass(frozen=True)
class Route:
    source: str      # the side whose ROS graph publishes the topic
    topic: str       # fully qualified ROS topic name
    msg_type: str    # pkg/msg/Type
    qos: QosClass
    codec: str = "raw"  # raw: the CDR bytes as they are; png / jpeg / auto: sensor_msgs/Image pixels compressed

    def key(self, namespace: str = "/") -> str:
        """The Zenoh key: the topic's (zenoh-bridge-ros2dds convention), plus `/compressed` for a
        compressed image, which travels as sensor_msgs/msg/CompressedImage like image_transport's."""
        base = topic_to_key(self.topic, namespace)
        return base if self.codec == "raw" else f"{base}/{COMPRESSED_SUFFIX}"

    @property
    def wire_type(self) -> str:
        """The message type of the payload on Zenoh."""
        return self.msg_type if self.codec == "raw" else COMPRESSED_TYPE


def make_route(source: str, topic: str, msg_type: str, qos: str, codec: str = "raw", where: str = "route") -> Route:
    if qos not in QOS_CLASSES:
        raise BridgeConfigError(f"{where}: qos class {qos!r} unknown; known: {sorted(QOS_CLASSES)}")
    if codec not in CODECS:
        raise BridgeConfigError(f"{where}: codec {codec!r} unknown; known: {list(CODECS)}")
    if codec != "raw" and msg_type != IMAGE_TYPE:
        raise BridgeConfigError(f"{where}: codec {codec!r} needs type {IMAGE_TYPE}, not {msg_type}")
    if msg_type.count("/") != 2 or "/msg/" not in msg_type:
        raise BridgeConfigError(f"{where}: message type {msg_type!r} must look like pkg/msg/Type")
    route = Route(source, topic, msg_type, QOS_CLASSES[qos], codec)
    route.key()  # validates the topic name
    return route


def parse_route(spec: str) -> Route:
    """`<source> <topic> <pkg/msg/Type> <qos> [codec]` -> Route."""
    parts = spec.split()
    if len(parts) not in (4, 5):
        raise BridgeConfigError(f"route {spec!r}: expected '<source> <topic> <pkg/msg/Type> <qos> [codec]'")
    return make_route(*parts, where=f"route {spec!r}")


def stack_routes(layout: object, image_codec: str = "raw") -> list[Route]:
    """The split deployment: the robot side's ingested images, joint states and EE poses go to the
    GPU side; its chunks, latency figures, diagnostics and (when the inference node publishes them)
    predicted fingertip images come back. Topic names from the layout."""
    if image_codec not in ("raw", "compressed"):
        raise BridgeConfigError(f"image_codec must be 'raw' or 'compressed', got {image_codec!r}")
    codec = "raw" if image_codec == "raw" else "auto"
    lay, robot, gpu = layout, "robot", "gpu"
    r: list[Route] = []
    r += [make_route(robot, lay.topic("vision", view=v), IMAGE_TYPE, "image", codec) for v in lay.cameras]
    r += [make_route(robot, lay.topic("tactile", hand=h), IMAGE_TYPE, "image", codec) for h in lay.hands]
    r.append(make_route(robot, lay.topic("joint_states"), "sensor_msgs/msg/JointState", "state"))
    r += [make_route(robot, lay.topic("ee_pose", hand=h), "geometry_msgs/msg/PoseStamped", "state") for h in lay.hands]
    r.append(make_route(gpu, lay.topic("chunk_arms"), "trajectory_msgs/msg/MultiDOFJointTrajectory", "chunk"))
    r.append(make_route(gpu, lay.topic("chunk_hands"), "trajectory_msgs/msg/JointTrajectory", "chunk"))
    r.append(make_route(gpu, lay.topic("chunk_forces"), "std_msgs/msg/Float32MultiArray", "chunk"))
    r.append(make_route(gpu, lay.topic("latency"), "diagnostic_msgs/msg/DiagnosticArray", "status"))
    r.append(make_route(gpu, lay.topic("diagnostics"), "diagnostic_msgs/msg/DiagnosticArray", "status"))
    # the inference node's optional predicted fingertip images (publish_predicted_tactile): a burst of 9 frames
    # per chunk on one topic, so a queue (status class: 10, dropped first under congestion), not newest-only
    r += [make_route(gpu, lay.topic("predicted_tactile", hand=h), IMAGE_TYPE, "status", codec) for h in lay.hands]
    r += [make_route(gpu, lay.topic("predicted_fingertip", hand=h, finger=f), IMAGE_TYPE, "status", codec)
          for h in lay.hands for f in lay.fingers]
    return r


class RouteTable:
    """The routes of one bridge: what it sends (source == side) and the keys it accepts (source == peer)."""

    def __init__(self, routes: list[Route], side: str, peer: str, namespace: str = "/") -> None:
        if not side or not peer or side == peer:
            raise BridgeConfigError(f"side {side!r} and peer {peer!r} must be two different names")
        seen: dict[str, Route] = {}
        for r in routes:
            if r.source not in (side, peer):
                raise BridgeConfigError(f"route for {r.topic}: source {r.source!r} is neither this side "
                                        f"({side!r}) nor the peer ({peer!r})")
            if r.topic in seen:
                raise BridgeConfigError(f"topic {r.topic} is routed twice (sources {seen[r.topic].source!r} "
                                        f"and {r.source!r}); a topic crosses in one direction only")
            seen[r.topic] = r
        self.namespace = namespace
        self.outgoing = [r for r in routes if r.source == side]
        self.incoming: dict[str, Route] = {r.key(namespace): r for r in routes if r.source == peer}


def build_routes(specs: list[str], layout: object, image_codec: str = "raw") -> list[Route]:
    """The route list of the `routes` parameter: `stack` expands to stack_routes(side, peer)."""
    out: list[Route] = []
    for spec in specs:
        if spec.strip() == "stack":  # its sources are the sides 'robot' and 'gpu'
            out += stack_routes(layout, image_codec)
        elif spec.strip():
            out.append(parse_route(spec))
    return out
