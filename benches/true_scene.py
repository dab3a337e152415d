"""Builds the file that `benches/true_scene.sh` scores: one simulated drive's first 6 scans and
their leave-one-out ground truth (the real frames' protocol), with the same scans' ground truth
from `map` of all 40 scans of the drive (the held-out protocol: the scene as 40 scans saw it)
added twice, as a second ground truth and as a prediction, beside the runs of `complete`.

    python benches/true_scene.py SHORT-LOO.mcap LONG-MAP.mcap OUT.mcap TOPIC=RUN.mcap ...

SHORT-LOO is `map --leave-one-out` of the drive's first scans; LONG-MAP is `map` of all of them
(the same simulation, ingested twice). Each RUN.mcap is a `complete` output of SHORT-LOO, whose
/completion/points is written to TOPIC. OUT gets /velodyne/points, /tf, /ground_truth/points
(the neighbours' map), /ground_truth/dense and /true_scene/points (both LONG-MAP's
/ground_truth/points of the same scans), the runs' topics, and the inputs' metadata records
(SHORT-LOO's as they are; LONG-MAP's and each run's named with their topic first, e.g.
"/completion/points lidar-mcap.completion"). Messages are copied byte for byte; only their channel
changes. Every source must hold one message per scan, stamped as the scan; OUT is written to a
temporary file beside it and renamed, so a refused or failed run leaves nothing.
"""
import functools
import os
import sys

from mcap.reader import make_reader
from mcap.writer import Writer


@functools.cache
def read(path, topic):
    with open(path, "rb") as f:
        return [(schema, channel, message) for schema, channel, message in make_reader(f).iter_messages(topics=[topic])]


def metadata(path):
    with open(path, "rb") as f:
        return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]


def main():
    short, long_map, out, *specs = sys.argv[1:]
    runs = [spec.split("=", 1) for spec in specs]  # (topic, file)
    sources = [(short, "/velodyne/points", "/velodyne/points"), (short, "/tf", "/tf"),
               (short, "/ground_truth/points", "/ground_truth/points"),
               (long_map, "/ground_truth/points", "/ground_truth/dense"),
               (long_map, "/ground_truth/points", "/true_scene/points")]
    sources += [(path, "/completion/points", topic) for topic, path in runs]
    scans = [m for _, _, m in read(short, "/velodyne/points")]
    stamps = [m.log_time for m in scans]
    if [m.data for _, _, m in read(long_map, "/velodyne/points")][:len(scans)] != [m.data for m in scans]:
        sys.exit(f"{long_map}: its first {len(scans)} scans are not {short}'s: not the same drive")
    copies = []
    for path, topic, renamed in sources:
        found = read(path, topic)[:len(stamps)]
        if [m.log_time for _, _, m in found] != stamps:
            sys.exit(f"{path} {topic}: {len(found)} messages whose stamps are not the {len(stamps)} scans' "
                     f"of {short}")
        copies.append((renamed, found))
    records = metadata(short) + [(f"/ground_truth/dense {name}", data) for name, data in metadata(long_map)]
    records += [(f"{topic} {name}", data) for topic, path in runs for name, data in metadata(path)]
    temporary = f"{out}.partial"
    try:
        with open(temporary, "wb") as f:
            writer = Writer(f)
            writer.start()
            schemas = {}
            for renamed, found in copies:
                schema, channel, _ = found[0]
                key = (schema.name, schema.encoding, schema.data)
                if key not in schemas:
                    schemas[key] = writer.register_schema(schema.name, schema.encoding, schema.data)
                channel_id = writer.register_channel(renamed, channel.message_encoding, schemas[key])
                for _, _, message in found:
                    writer.add_message(channel_id, message.log_time, message.data, message.publish_time)
            for name, data in records:
                writer.add_metadata(name, data)
            writer.finish()
        os.replace(temporary, out)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


if __name__ == "__main__":
    main()
