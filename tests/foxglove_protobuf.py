"""Decode Foxglove protobuf channels with the descriptors foxglove-sdk ships (google.protobuf as the
independent reader: what Foxglove itself does with an MCAP schema record)."""
from __future__ import annotations

import functools

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


@functools.lru_cache(maxsize=None)
def message_class(schema_name: str, descriptor_set: bytes | None = None):
    """The protobuf class of 'foxglove.<Type>' from `descriptor_set` (a FileDescriptorSet, as in an
    MCAP schema record or a WebSocket advertisement), or from the SDK's own schema when None."""
    if descriptor_set is None:
        import foxglove.messages as fm

        schema = getattr(fm, schema_name.removeprefix("foxglove.")).get_schema()
        assert schema.encoding == "protobuf" and schema.name == schema_name
        descriptor_set = bytes(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode(schema_name: str, data: bytes, descriptor_set: bytes | None = None):
    return message_class(schema_name, descriptor_set).FromString(data)
