"""Checks a message against the schema of its channel, as a Foxglove client would read it.

- ``jsonschema`` channels (the ``auvfleet.*`` ones): the message is JSON and valid
  against the channel's JSON Schema (the jsonschema package);
- ``protobuf`` channels (the ``foxglove.*`` ones): the channel's schema must be the one
  Foxglove publishes (each file of its FileDescriptorSet equal to the same file of the
  ``foxglove-schemas-protobuf`` package, Foxglove's own protobuf schemas on PyPI), and
  the message must decode with it to exactly its bytes, with no field the schema lacks
  (decoded, turned to a dict and encoded again: unknown fields would be lost).
"""

from __future__ import annotations

import importlib
import json
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from jsonschema import validators


class Checker:
    """One channel's schema, and the decoding of its messages."""

    def __init__(self, name: str, encoding: str, data: bytes) -> None:
        self.name, self.encoding = name, encoding
        if encoding == "jsonschema":
            schema = json.loads(data)
            cls = validators.validator_for(schema)
            cls.check_schema(schema)
            self._json = cls(schema)
        elif encoding == "protobuf":
            assert name.startswith("foxglove."), name
            fds = descriptor_pb2.FileDescriptorSet.FromString(data)
            for f in fds.file:  # the file's schema is Foxglove's published one, file by file
                if f.name.startswith("foxglove/"):
                    module = importlib.import_module("foxglove_schemas_protobuf." + f.name[len("foxglove/"):-6] + "_pb2")
                    official = descriptor_pb2.FileDescriptorProto()
                    module.DESCRIPTOR.CopyToProto(official)
                    assert _strip(f) == _strip(official), f"{name}: {f.name} differs from Foxglove's"
            pool = descriptor_pool.DescriptorPool()
            for f in fds.file:
                pool.Add(f)
            self._cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
        else:
            raise AssertionError(f"{name}: schema encoding {encoding!r}")

    def decode(self, data: bytes) -> dict[str, Any]:
        """The message as a dict (protobuf: field names as in the schema); AssertionError if invalid."""
        if self.encoding == "jsonschema":
            msg = json.loads(data)
            self._json.validate(msg)
            return msg
        msg = self._cls.FromString(data)
        as_dict = json_format.MessageToDict(msg, preserving_proto_field_name=True)
        again = json_format.ParseDict(as_dict, self._cls())
        assert again.SerializeToString(deterministic=True) == msg.SerializeToString(deterministic=True) == data, \
            f"{self.name}: not exactly one message of the schema"
        return json_format.MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)


def _strip(f: descriptor_pb2.FileDescriptorProto) -> bytes:
    g = descriptor_pb2.FileDescriptorProto()
    g.CopyFrom(f)
    g.ClearField("source_code_info")
    todo = list(g.message_type)  # (json_name: protoc writes it, CopyToProto leaves it out; not part of the wire)
    while todo:
        t = todo.pop()
        for field in t.field:
            field.ClearField("json_name")
        todo.extend(t.nested_type)
    return g.SerializeToString(deterministic=True)


def ns(ts: dict[str, Any]) -> int:
    """A decoded google.protobuf.Timestamp (RFC 3339 text) in ns since 1970."""
    from google.protobuf.timestamp_pb2 import Timestamp

    t = Timestamp()
    t.FromJsonString(ts)
    return t.ToNanoseconds()
