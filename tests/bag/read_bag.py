"""Reads a bag written by `infer --bag` with the Python `mcap` reader (and
its ROS 2 decoder) and, independently, with `rosbags`' CDR deserializer
given the bag's own ros2msg schemas; fails unless both decode every field
of every message alike. Writes OUTDIR/bag.json (the summary and each
message's scalar fields) and OUTDIR/<n>.npy (each message's pixels or
points as float32) for tests/bag.rs.

    read_bag.py IN.mcap OUTDIR
"""

import json
import os
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

SEP = "=" * 80


def rosbags_typestore(schemas):
    store = get_typestore(Stores.EMPTY)
    for schema in schemas:
        sections = schema.data.decode().split(SEP)
        types = get_types_from_msg(sections[0], schema.name)
        for section in sections[1:]:
            first, _, body = section.strip("\n").partition("\n")
            name = first.removeprefix("MSG: ").strip()
            if "/msg/" not in name:
                name = name.replace("/", "/msg/")
            types.update(get_types_from_msg(body, name))
        store.register(types)
    return store


def plain(value):
    """A decoded message as nested dicts, lists and bytes, from either decoder."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, np.ndarray):
        return bytes(value.tobytes()) if value.dtype == np.uint8 else [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "__slots__") or hasattr(value, "__dataclass_fields__"):
        names = getattr(value, "__dataclass_fields__", None) or value.__slots__
        # rosbags lists a message's constants among its fields; they are not in the CDR.
        return {n: plain(getattr(value, n)) for n in names if n != "__msgtype__" and not n.isupper()}
    if isinstance(value, float) and value != value:
        return "NaN"
    return value


def same(a, b, where):
    if isinstance(a, dict):
        assert set(a) == set(b), f"{where}: fields {sorted(a)} vs {sorted(b)}"
        for k in a:
            same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), f"{where}: {len(a)} vs {len(b)} elements"
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} (mcap_ros2) vs {b!r} (rosbags)"


def pixels(fields):
    """float32 pixels of a 32FC1 image (or of a DisparityImage's), or the points."""
    image = fields.get("image", fields)
    if "encoding" in image and image["encoding"] == "32FC1":
        return np.frombuffer(image["data"], "<f4").reshape(image["height"], image["width"])
    if "point_step" in fields:
        return np.frombuffer(fields["data"], "<f4").reshape(fields["height"], fields["width"], 4)
    return None


def scalars(fields):
    if isinstance(fields, dict):
        return {k: scalars(v) for k, v in fields.items() if not isinstance(v, bytes)}
    if isinstance(fields, list):
        return [scalars(v) for v in fields]
    return fields


def main():
    path, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        store = rosbags_typestore(summary.schemas.values())
        messages = []
        for n, (schema, channel, message, decoded) in enumerate(reader.iter_decoded_messages(log_time_order=False)):
            ours = plain(decoded)
            theirs = plain(store.deserialize_cdr(message.data, schema.name))
            same(ours, theirs, f"{channel.topic} message {n}")
            array = pixels(ours)
            if array is not None:
                np.save(os.path.join(out, f"{n}.npy"), np.ascontiguousarray(array, np.float32))
            messages.append({"topic": channel.topic, "schema": schema.name,
                             "schema_encoding": schema.encoding, "message_encoding": channel.message_encoding,
                             "log_time": message.log_time, "publish_time": message.publish_time,
                             "sequence": message.sequence, "fields": scalars(ours),
                             "array": None if array is None else f"{n}.npy"})
    stats = summary.statistics
    result = {"message_count": stats.message_count, "chunks": len(summary.chunk_indexes),
              "channels": {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()},
              "messages": messages}
    with open(os.path.join(out, "bag.json"), "w") as f:
        json.dump(result, f, allow_nan=True)


if __name__ == "__main__":
    main()
