"""actseg.protocol: the wire format (schema, validation, spec, golden vectors). See protocol/SPEC.md."""
from actseg.protocol.codec import decode, encode, to_wire
from actseg.protocol.errors import ErrorCode, ProtocolError
from actseg.protocol.limits import SCHEMA_VERSION
from actseg.protocol.messages import (ALL, CONTROL, CONTROL_REPLY, DAEMON_TOPIC, INGEST, PUBLISH, REPLY, Ack,
                                      Boundary, Close, Closed, CloseStreamRequest, DaemonHeartbeat, ErrorMessage, Frames, Heartbeat,
                                      ListStreamsRequest, Message, Open, Opened, SnapshotReply, SnapshotRequest,
                                      StatusReply, StatusRequest, StreamClosed, StreamOpened, StreamProfile,
                                      StreamsReply, Update)
from actseg.protocol.settings import StreamSettings

__all__ = [
    "decode", "encode", "to_wire", "ErrorCode", "ProtocolError", "SCHEMA_VERSION", "DAEMON_TOPIC",
    "ALL", "INGEST", "REPLY", "PUBLISH", "CONTROL", "CONTROL_REPLY", "Message",
    "Open", "Frames", "Close", "Heartbeat", "Opened", "ErrorMessage", "Ack", "Closed", "StreamOpened", "Update", "Boundary",
    "StreamClosed", "DaemonHeartbeat", "StatusRequest", "ListStreamsRequest", "SnapshotRequest", "StatusReply",
    "StreamsReply", "SnapshotReply", "StreamProfile", "CloseStreamRequest", "StreamSettings",
]
