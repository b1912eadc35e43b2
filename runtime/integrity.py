"""The integrity hash of an exported policy file, computed from its bytes with the stdlib.

``mapless export`` records ``sha256:<hex>`` of the serialized ONNX ModelProto *with the hash's
own metadata entry removed* under the metadata key ``mapless.integrity``; the loader
(:class:`mapless.runtime.onnx_policy.OnnxPolicy`) recomputes it and refuses a file whose graph,
weights or metadata changed after export. The hash covers every byte of the file except that
one entry, so any corruption of the weights (or of the contract, opset, graph) is caught.

No onnx or protobuf package is needed: ModelProto's top level is walked with the protobuf
wire format (tag varints, length-delimited fields); ``metadata_props`` is field 14 and each
entry (StringStringEntryProto) holds its key in field 1.
"""

from __future__ import annotations

import hashlib

from mapless.runtime.errors import MaplessRuntimeError

#: ModelProto.metadata_props (repeated StringStringEntryProto).
METADATA_FIELD = 14
_WIRE_VARINT, _WIRE_I64, _WIRE_LEN, _WIRE_I32 = 0, 1, 2, 5


def _varint(data: bytes | memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise ValueError("truncated or overlong varint")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(data: bytes | memoryview) -> list[tuple[int, int, int, int, int]]:
    """(field number, wire type, record start, payload start, record end) of each field."""
    out = []
    pos = 0
    while pos < len(data):
        start = pos
        tag, pos = _varint(data, pos)
        number, wire = tag >> 3, tag & 7
        if wire == _WIRE_VARINT:
            _, end = _varint(data, pos)
        elif wire == _WIRE_I64:
            end = pos + 8
        elif wire == _WIRE_I32:
            end = pos + 4
        elif wire == _WIRE_LEN:
            length, pos = _varint(data, pos)
            end = pos + length
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if end > len(data) or number == 0:
            raise ValueError("field runs past the end of the data")
        out.append((number, wire, start, pos, end))
        pos = end
    return out


def _entry_key(payload: memoryview) -> str | None:
    for number, wire, _, begin, end in _fields(payload):
        if number == 1 and wire == _WIRE_LEN:
            return bytes(payload[begin:end]).decode("utf-8", errors="replace")
    return None


def model_digest(data: bytes, key: str) -> str:
    """``sha256:<hex>`` of serialized ModelProto ``data`` without the metadata entry ``key``.

    Raises:
        MaplessRuntimeError: ``data`` is not a well-formed protobuf message.
    """
    view = memoryview(data)
    digest = hashlib.sha256()
    try:
        kept = 0
        for number, wire, start, begin, end in _fields(view):
            if number == METADATA_FIELD and wire == _WIRE_LEN:
                if _entry_key(view[begin:end]) == key:
                    digest.update(view[kept:start])
                    kept = end
        digest.update(view[kept:])
    except ValueError as exc:
        raise MaplessRuntimeError(f"not a well-formed ONNX (protobuf) file: {exc}") from None
    return "sha256:" + digest.hexdigest()


__all__ = ["METADATA_FIELD", "model_digest"]
