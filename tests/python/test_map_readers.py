"""The map stage's output read by Python mcap with CRC validation: every input message present
byte-identical (data, log/publish time, sequence), plus ground truth per scan and the map."""
from mcap.reader import make_reader

from conftest import run


def all_messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(ch.topic, msg.log_time, msg.publish_time, msg.sequence, bytes(msg.data))
                for _, ch, msg in reader.iter_messages(log_time_order=False)]


def test_map_output_contains_every_input_message(real_mcap, tmp_path):
    out = tmp_path / "map.mcap"
    run("map", real_mcap, out)
    inp = all_messages(real_mcap)
    outp = all_messages(out)
    copied = [m for m in outp if m[0] in ("/velodyne/points", "/tf")]
    assert copied == inp
    assert sum(1 for m in outp if m[0] == "/ground_truth/points") == 6
    assert sum(1 for m in outp if m[0] == "/map/points") == 1
