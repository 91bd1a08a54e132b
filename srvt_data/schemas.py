"""Protobuf schemas of the episode topics: Foxglove's well-known ones plus a small `srvt` package.

The `srvt` messages are declared here as a FileDescriptorProto (the equivalent of the .proto below)
so that no code generation step is needed; MCAP files embed the full FileDescriptorSet of every
schema, so any protobuf-aware MCAP reader (Foxglove, `mcap_protobuf.decoder`) decodes them.

    syntax = "proto3";
    package srvt;
    import "google/protobuf/timestamp.proto";
    message Gripper     { Timestamp timestamp = 1; double width = 2; bool closed = 3; }
    message Action      { Timestamp timestamp = 1; repeated double values = 2; }
    message FloatArray  { Timestamp timestamp = 1; repeated double data = 2; }
    message Instruction { Timestamp timestamp = 1; string text = 2; }
    message KeyPose     { uint32 index = 1; Timestamp time = 2; string method = 3; string reason = 4; }
    message KeyPoses    { Timestamp timestamp = 1; repeated KeyPose key_poses = 2; }
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2
from google.protobuf.descriptor import FileDescriptor

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

_F = descriptor_pb2.FieldDescriptorProto


def _srvt_file() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(
        name="srvt/episode.proto",
        package="srvt",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )

    def message(name: str, *fields: tuple[str, int, int, str | None, bool]) -> None:
        m = fd.message_type.add(name=name)
        for fname, number, ftype, type_name, repeated in fields:
            f = m.field.add(name=fname, number=number, type=ftype)
            f.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            if type_name:
                f.type_name = type_name

    ts = ("timestamp", 1, _F.TYPE_MESSAGE, ".google.protobuf.Timestamp", False)
    message("Gripper", ts, ("width", 2, _F.TYPE_DOUBLE, None, False), ("closed", 3, _F.TYPE_BOOL, None, False))
    message("Action", ts, ("values", 2, _F.TYPE_DOUBLE, None, True))
    message("FloatArray", ts, ("data", 2, _F.TYPE_DOUBLE, None, True))
    message("Instruction", ts, ("text", 2, _F.TYPE_STRING, None, False))
    message(
        "KeyPose",
        ("index", 1, _F.TYPE_UINT32, None, False),
        ("time", 2, _F.TYPE_MESSAGE, ".google.protobuf.Timestamp", False),
        ("method", 3, _F.TYPE_STRING, None, False),
        ("reason", 4, _F.TYPE_STRING, None, False),
    )
    message("KeyPoses", ts, ("key_poses", 2, _F.TYPE_MESSAGE, ".srvt.KeyPose", True))
    return fd


_pool = descriptor_pool.DescriptorPool()
_pool.AddSerializedFile(timestamp_pb2.DESCRIPTOR.serialized_pb)
_srvt_fd = _pool.AddSerializedFile(_srvt_file().SerializeToString())


def _cls(name: str):
    return message_factory.GetMessageClass(_pool.FindMessageTypeByName(f"srvt.{name}"))


Gripper = _cls("Gripper")
Action = _cls("Action")
FloatArray = _cls("FloatArray")
Instruction = _cls("Instruction")
KeyPoseMsg = _cls("KeyPose")
KeyPoses = _cls("KeyPoses")

__all__ = [
    "Action", "CameraCalibration", "CompressedImage", "FloatArray", "FrameTransforms", "Gripper",
    "Instruction", "JointStates", "KeyPoseMsg", "KeyPoses", "Log", "PoseInFrame", "RawImage",
    "file_descriptor_set",
]


def file_descriptor_set(message_cls) -> bytes:
    """The serialized FileDescriptorSet of a message type and all its dependencies (MCAP schema data)."""
    seen: dict[str, FileDescriptor] = {}

    def visit(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            visit(dep)
        seen.setdefault(fd.name, fd)

    visit(message_cls.DESCRIPTOR.file)
    fds = descriptor_pb2.FileDescriptorSet()
    for fd in seen.values():
        fd.CopyToProto(fds.file.add())
    return fds.SerializeToString()
