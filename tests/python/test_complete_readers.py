"""`complete` on the ingested real scans, read back by independent readers: every input message
byte-identical (Python mcap, CRCs validated) plus one refined and one coarse completion per scan;
rerun converts and verifies the output."""

from mcap.reader import make_reader

from conftest import rerun_verifies, run


def all_messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(ch.topic, sch.name, msg.log_time, msg.publish_time, msg.sequence, bytes(msg.data))
                for sch, ch, msg in reader.iter_messages(log_time_order=False)]


def test_complete_real_scans_lossless_and_rerun_verifies(real_mcap, tmp_path):
    out = tmp_path / "completed.mcap"
    run("complete", real_mcap, out, "--steps", "1", "--cfg", "1")
    inp = all_messages(real_mcap)
    outp = all_messages(out)
    assert [m for m in outp if not m[0].startswith("/completion/")] == inp
    scans = [m for m in inp if m[0] == "/velodyne/points"]
    for topic in ["/completion/points", "/completion/coarse"]:
        completions = [m for m in outp if m[0] == topic]
        assert len(completions) == len(scans) == 6
        assert [c[2] for c in completions] == [s[2] for s in scans]
        assert all(c[1] == "foxglove.PointCloud" for c in completions)
    rerun_verifies(out, tmp_path / "completed.rrd")
