"""Every cdpr_msgs type through an MCAP rosbag2 and back, decoded by three independent readers.

Samples (every field distinct and non-default) are serialized by rclpy, written with the
project's BagWriter (rosbags, format 9, MCAP) and read back: as raw bytes; with rclpy
deserialize_message; with a rosbags typestore whose cdpr types come from the package's own .msg
files (plus a CDR round trip through rosbags' serializer); and with the independent `mcap` +
`mcap_ros2` reader, which only works because the definitions are embedded in the file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "helpers"))

from msg_samples import MSG_DIR, cdpr_type_names, compare, load_class, msg_constants, sample

pytest.importorskip("rclpy")
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from cdpr_bringup.tools.bagio import (
    BagWriter,
    bag_connections,
    bag_info,
    make_typestore,
    msg_directory,
    read_bag,
    read_messages,
    register_msg_files,
)


def topic_of(msgtype: str) -> str:
    return "/bag_test/" + msgtype.rsplit("/", 1)[-1]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """A bag with two samples (seeds 1, 2) of every type at t = 1 s + i ms."""
    path = tmp_path_factory.mktemp("msgs") / "all_types"
    expected = []
    with BagWriter(path) as writer:
        t = 1_000_000_000
        for seed in (1, 2):
            for msgtype in cdpr_type_names():
                msg = sample(load_class(msgtype), seed)
                raw = serialize_message(msg)
                writer.write(topic_of(msgtype), msgtype, t, raw)
                expected.append((topic_of(msgtype), msgtype, t, raw, msg))
                t += 1_000_000
    return path, expected


def test_bag_layout_and_metadata(bag):
    path, expected = bag
    assert sorted(p.name for p in path.iterdir()) == ["all_types.mcap", "metadata.yaml"]
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == len(expected)
    share = msg_directory("cdpr_msgs")
    for entry in meta["topics_with_message_count"]:
        msgtype = entry["topic_metadata"]["type"]
        assert entry["message_count"] == 2
        assert entry["topic_metadata"]["serialization_format"] == "cdr"
        # type hash recorded == the hash rosidl generated for the installed package
        description = json.loads((share / f"{msgtype.rsplit('/', 1)[-1]}.json").read_text())
        rosidl_hash = next(h["hash_string"] for h in description["type_hashes"] if h["type_name"] == msgtype)
        assert entry["topic_metadata"]["type_description_hash"] == rosidl_hash
    info = bag_info(path)
    assert info.complete and info.message_count == len(expected) and len(info.topics) == len(cdpr_type_names())


def test_raw_bytes_and_rclpy_roundtrip(bag):
    path, expected = bag
    got = list(read_bag(path))
    assert [(m.topic, m.msgtype, m.t_ns, m.raw) for m in got] == [e[:4] for e in expected]
    for (_topic, msgtype, _t, _raw, msg), item in zip(expected, got):
        decoded = deserialize_message(item.raw, load_class(msgtype))
        assert compare(msg, decoded) == [], msgtype


def test_rosbags_typestore_from_package_msg_files(bag):
    path, expected = bag
    # the bag tools' typestore (share/cdpr_msgs/msg/*.msg) and one built from the source tree
    source_store = get_typestore(Stores.ROS2_JAZZY)
    registered = register_msg_files(source_store, "cdpr_msgs", MSG_DIR)
    assert registered == cdpr_type_names()
    for store in (make_typestore(), source_store):
        for msgtype in cdpr_type_names():
            consts = {name: value for name, _kind, value in store.fielddefs[msgtype][0]}
            assert consts == msg_constants(msgtype), msgtype
        for _topic, msgtype, _t, raw, msg in expected:
            obj = store.deserialize_cdr(raw, msgtype)
            assert compare(msg, obj) == [], msgtype
            # independent serializer: rosbags' CDR of the object decodes in rclpy to the sample
            # (bytes may differ only in CDR padding, which rclpy does not zero)
            again = bytes(store.serialize_cdr(obj, msgtype))
            assert len(again) == len(raw), msgtype
            assert compare(msg, deserialize_message(again, load_class(msgtype))) == [], msgtype
    decoded = list(read_messages(path))
    assert len(decoded) == len(expected)
    for (topic, msgtype, t, _raw, msg), (d_topic, d_type, d_t, obj) in zip(expected, decoded):
        assert (d_topic, d_type, d_t) == (topic, msgtype, t)
        assert compare(msg, obj) == []


def test_rosbags_reader_opens_the_bag(bag):
    path, expected = bag
    with Reader(path) as reader:
        assert reader.message_count == len(expected)
        raws = [bytes(raw) for _c, _t, raw in reader.messages()]
    assert raws == [e[3] for e in expected]


def test_independent_mcap_ros2_reader_decodes_embedded_definitions(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, expected = bag
    with (path / "all_types.mcap").open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(expected)
        assert {s.name for s in summary.schemas.values()} == set(cdpr_type_names())
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(expected)
    for (topic, msgtype, t, raw, msg), (schema, channel, message, obj) in zip(expected, decoded):
        assert (channel.topic, schema.name, message.log_time, message.data) == (topic, msgtype, t, raw)
        assert compare(msg, obj) == [], msgtype
    # every definition is self-contained: it lists its dependencies (std_msgs, geometry_msgs, ...)
    for conn in bag_connections(path):
        assert "MSG: std_msgs/Header" in conn.msgdef, conn.msgtype
