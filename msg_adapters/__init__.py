"""ROS message <-> numpy conversions, one place for every encoding; works on rclpy and rosbags messages.

Importing this package needs no ROS graph. Builders return rclpy message objects by default; pass
`types=<rosbags Typestore>` (or `msg_cls=<rosbags class>`) to build rosbags dataclasses instead.
"""

from __future__ import annotations

from msg_adapters._factory import MsgFactory, RclpyFactory, TypestoreFactory, default_typestore, get_factory
from msg_adapters.arrays import float_array_labels, float_array_to_msg, msg_to_float_array
from msg_adapters.chunk import ChunkArrays, chunk_to_msgs, msgs_to_chunk, step_offsets_ns
from msg_adapters.diagnostics import (
    ERROR,
    LEVEL_NAMES,
    OK,
    STALE,
    WARN,
    make_diagnostic_array,
    make_status,
    status_level,
    status_values,
)
from msg_adapters.errors import (
    ArrayFormatError,
    ChunkFormatError,
    DiagnosticFormatError,
    ImageFormatError,
    JointStateError,
    MsgAdapterError,
    PoseFormatError,
    StampError,
)
from msg_adapters.image import (
    array_to_compressed,
    array_to_image,
    check_rgb_image,
    compressed_to_array,
    compressed_to_gray,
    compressed_to_rgb,
    encoding_info,
    image_to_array,
    image_to_rgb,
)
from msg_adapters.joints import joint_state_to_vector, vector_to_joint_state
from msg_adapters.poses import (
    matrix_to_pose,
    matrix_to_pose_stamped,
    matrix_to_rel9,
    matrix_to_transform,
    matrix_to_transform_stamped,
    pose_to_matrix,
    rel9_to_matrix,
)
from msg_adapters.stamps import check_stamp, make_header, ns_to_duration, ns_to_time, stamp_ns, time_to_ns
from msg_adapters.tensors import (
    fingers_to_image,
    hand_latents_to_image,
    image_to_fingers,
    image_to_hand_latents,
    image_to_latent,
    latent_to_image,
)

__all__ = [
    "ArrayFormatError", "ChunkArrays", "ChunkFormatError", "DiagnosticFormatError", "ERROR", "ImageFormatError",
    "JointStateError", "LEVEL_NAMES", "MsgAdapterError", "MsgFactory", "OK", "PoseFormatError", "RclpyFactory",
    "STALE", "StampError", "TypestoreFactory", "WARN", "array_to_compressed", "array_to_image", "check_rgb_image", "check_stamp",
    "chunk_to_msgs", "compressed_to_array", "compressed_to_gray", "compressed_to_rgb", "default_typestore", "encoding_info",
    "fingers_to_image", "float_array_labels", "hand_latents_to_image", "float_array_to_msg", "get_factory", "image_to_array",
    "image_to_fingers", "image_to_hand_latents", "image_to_latent", "image_to_rgb", "joint_state_to_vector", "latent_to_image",
    "make_diagnostic_array", "make_header", "make_status", "matrix_to_pose", "matrix_to_pose_stamped",
    "matrix_to_rel9", "matrix_to_transform", "matrix_to_transform_stamped", "msg_to_float_array", "msgs_to_chunk",
    "ns_to_duration", "ns_to_time", "pose_to_matrix", "rel9_to_matrix", "stamp_ns", "status_level",
    "status_values", "step_offsets_ns", "time_to_ns", "vector_to_joint_state",
]
