"""Topic layout of an episode file and the schema each topic must carry (design.md section 2)."""

from __future__ import annotations

import re

TF_STATIC = "/tf_static"
TF = "/tf"
JOINT_STATES = "/robot/joint_states"
EEF_POSE = "/robot/eef_pose"
GRIPPER = "/robot/gripper"
ACTION = "/action"
SIM_STATE = "/sim/state"
INSTRUCTION = "/task/instruction"
KEY_POSES = "/annotations/key_poses"
EXPERT_WAYPOINTS = "/annotations/expert_waypoints"
ANNOTATION_LOG = "/annotations/log"

WORLD_FRAME = "world"
BASE_FRAME = "base"
EEF_FRAME = "eef"


def color_topic(cam: str) -> str:
    return f"/cameras/{cam}/color/image"


def depth_topic(cam: str) -> str:
    return f"/cameras/{cam}/depth/image"


def camera_info_topic(cam: str) -> str:
    return f"/cameras/{cam}/camera_info"


CAMERA_TOPIC = re.compile(r"^/cameras/(?P<cam>[A-Za-z0-9_]+)/(?P<kind>color/image|depth/image|camera_info)$")

# Topics written once per episode (at the first step's time) and annotation topics.
EPISODE_TOPICS = (TF_STATIC, INSTRUCTION)
ANNOTATION_TOPICS = (KEY_POSES, EXPERT_WAYPOINTS, ANNOTATION_LOG)
# Low-dimensional topics present at every step.
STEP_TOPICS = (JOINT_STATES, EEF_POSE, GRIPPER, ACTION)


def expected_schemas(topic: str) -> tuple[str, ...]:
    """Schema names a topic may carry; empty when the topic is not part of the layout."""
    fixed = {
        TF_STATIC: ("foxglove.FrameTransforms",),
        TF: ("foxglove.FrameTransforms",),
        JOINT_STATES: ("foxglove.JointStates",),
        EEF_POSE: ("foxglove.PoseInFrame",),
        GRIPPER: ("srvt.Gripper",),
        ACTION: ("srvt.Action",),
        SIM_STATE: ("srvt.FloatArray",),
        INSTRUCTION: ("srvt.Instruction",),
        KEY_POSES: ("srvt.KeyPoses",),
        EXPERT_WAYPOINTS: ("srvt.KeyPoses",),
        ANNOTATION_LOG: ("foxglove.Log",),
    }
    if topic in fixed:
        return fixed[topic]
    m = CAMERA_TOPIC.match(topic)
    if m is None:
        return ()
    return {
        "color/image": ("foxglove.RawImage", "foxglove.CompressedImage"),
        "depth/image": ("foxglove.RawImage",),
        "camera_info": ("foxglove.CameraCalibration",),
    }[m["kind"]]
