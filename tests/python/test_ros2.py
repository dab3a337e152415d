"""ROS 2 logs end to end: a rosbag2 MCAP written by `rosbags` (an independent writer) from the
shared real frames goes through `map`, `complete` and `eval` and gives the same numbers as the
protobuf path from `ingest`; the ROS 2 output reads back with `mcap-ros2-support` and `rosbags`
and converts in rerun; hostile ROS 2 input gives errors that name the message, never a panic."""
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from conftest import REAL, rerun_verifies, run
from ros2_fixture import CLOUD_TOPIC, write_fixture

SEQUENCE = REAL / "sequences" / "00"


@pytest.fixture(scope="session")
def ros2_bag(tmp_path_factory):
    return write_fixture(tmp_path_factory.mktemp("ros2") / "bag", SEQUENCE)


@pytest.fixture(scope="session")
def ros2_completed(ros2_bag, tmp_path_factory):
    d = tmp_path_factory.mktemp("ros2-completed")
    mapped, completed = d / "map.mcap", d / "completed.mcap"
    run("map", ros2_bag, mapped, "--topic", CLOUD_TOPIC)
    run("complete", mapped, completed, "--topic", CLOUD_TOPIC, "--steps", "1")
    return mapped, completed


def messages(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return [(ch, msg, decoded) for _, ch, msg, decoded in reader.iter_decoded_messages(topics=[topic])]


def evaluate(path):
    res = run("eval", path, "--json")
    return json.loads(res.stdout)


def raw_messages(path):
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def test_ros2_log_completes_like_the_protobuf_path(ros2_bag, ros2_completed, real_mcap, tmp_path):
    mapped, completed = ros2_completed
    # Every message of the bag comes through both stages byte for byte, times and sequence kept.
    bag = raw_messages(ros2_bag)
    ours = ["/ground_truth/points", "/map/points", "/completion/points", "/completion/coarse"]
    assert [m for m in raw_messages(completed) if m[0] not in ours] == bag
    clouds = messages(ros2_bag, CLOUD_TOPIC)
    # One completion per cloud, at its stamp and in its frame, as PointCloud2 (CDR).
    for topic in ["/completion/points", "/completion/coarse"]:
        out = messages(completed, topic)
        assert len(out) == len(clouds) == 6
        for (_, cloud_msg, cloud), (ch, msg, comp) in zip(clouds, out):
            assert ch.message_encoding == "cdr"
            assert comp.header.stamp.sec == cloud.header.stamp.sec
            assert comp.header.stamp.nanosec == cloud.header.stamp.nanosec
            assert comp.header.frame_id == cloud.header.frame_id == "velodyne"
            assert msg.log_time == cloud_msg.log_time
            assert [f.name for f in comp.fields] == ["x", "y", "z", "rgb"]
            xyz = np.frombuffer(bytes(comp.data), dtype="<f4").reshape(-1, 4)[:, :3]
            assert comp.width == len(xyz) > 1000 and np.isfinite(xyz).all()
    # A ROS 2 log stays one: map's clouds are PointCloud2 too, /map/points in the tf2 tree's
    # fixed frame (the bag has no `world`: the fallback `map`), ground truth in the scan's.
    assert {d.header.frame_id for _, _, d in messages(mapped, "/map/points")} == {"map"}
    truth = messages(mapped, "/ground_truth/points")
    assert len(truth) == 6 and {d.header.frame_id for _, _, d in truth} == {"velodyne"}
    assert [f.name for f in truth[0][2].fields] == ["x", "y", "z", "label", "instance", "rgb"]

    # The protobuf path on the same scans: same ground truth, same completions, same metrics.
    pb_map, pb_completed = tmp_path / "map.mcap", tmp_path / "completed.mcap"
    run("map", real_mcap, pb_map)
    run("complete", pb_map, pb_completed, "--steps", "1")
    ros2, pb = evaluate(completed), evaluate(pb_completed)
    assert ros2["summary"]["frames"] == pb["summary"]["frames"] == 6
    for key in ["cd", "fscore", "precision", "recall", "jsd_bev"]:
        assert abs(ros2["summary"][key] - pb["summary"][key]) <= 1e-6, (key, ros2["summary"][key], pb["summary"][key])
    for a, b in zip(ros2["frames"], pb["frames"]):
        assert abs(a["cd"] - b["cd"]) <= 1e-6
        assert a["gt_points"] == b["gt_points"] and a["pred_points"] == b["pred_points"]


def test_ros2_output_reads_back_with_rosbags_and_converts_in_rerun(ros2_completed, tmp_path):
    _, completed = ros2_completed
    from rosbags.highlevel import AnyReader
    with AnyReader([completed]) as reader:
        conns = [c for c in reader.connections if c.topic == "/completion/points"]
        assert len(conns) == 1 and conns[0].msgtype == "sensor_msgs/msg/PointCloud2"
        widths = [reader.deserialize(raw, c.msgtype).width for c, _, raw in reader.messages(connections=conns)]
    assert len(widths) == 6 and min(widths) > 1000
    rerun_verifies(completed, tmp_path / "completed.rrd")


def test_big_endian_float64_clouds_with_nan_points_map_the_same(ros2_bag, ros2_completed, tmp_path):
    bag = write_fixture(tmp_path / "be", SEQUENCE, big_endian=True, float64=True, nan_every=50)
    mapped = tmp_path / "map.mcap"
    res = run("map", bag, mapped, "--topic", CLOUD_TOPIC)
    assert "non-finite" in res.stderr
    ref, _ = ros2_completed
    assert map_record(mapped)["map_points"] == map_record(ref)["map_points"]


def map_record(path):
    with open(path, "rb") as f:
        (record,) = [m for m in make_reader(f).iter_metadata() if m.name == "lidar-mcap.map"]
    return record.metadata


def test_read_scans_places_ros2_clouds_by_the_tf2_tree(ros2_bag, real_mcap):
    import lidar_mcap
    ros2 = list(lidar_mcap.read_scans(ros2_bag, topic=CLOUD_TOPIC))
    pb = list(lidar_mcap.read_scans(real_mcap))
    assert len(ros2) == len(pb) == 6
    for a, b in zip(ros2, pb):
        assert (a.frame_id, a.world_frame, b.world_frame) == ("velodyne", "map", "world")
        assert a.timestamp_ns == b.timestamp_ns
        # map -> base_link -> velodyne composed equals ingest's world -> velodyne.
        assert np.abs(a.pose - b.pose).max() < 1e-9
        assert np.array_equal(a.points, b.points)
        assert np.array_equal(a.intensity, b.intensity)
    assert np.array_equal(ros2[0].labels, pb[0].labels)
    with pytest.raises(lidar_mcap.LidarMcapError, match="--world-frame"):
        list(lidar_mcap.read_scans(ros2_bag, topic=CLOUD_TOPIC, world_frame="odom"))
