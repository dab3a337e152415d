"""Builds the file that `benches/true_scene.sh` scores: one 6-scan drive's scans and their
leave-one-out ground truth (the real frames' protocol), with the same scans' ground truth from
the 40-scan drive they were cut from (the held-out protocol, `map`: the scene as 40 scans saw
it) added twice, as a second ground truth and as a prediction, beside the runs of `complete`.

    python benches/true_scene.py SHORT-LOO.mcap LONG-MAP.mcap OUT.mcap TOPIC=RUN.mcap ...

SHORT-LOO is `map --leave-one-out` of the drive's first 6 scans; LONG-MAP is `map` of all 40.
Each RUN.mcap is a `complete` output of SHORT-LOO, whose /completion/points is written to
TOPIC. OUT gets /velodyne/points, /tf, /ground_truth/points (the 5 neighbours' map),
/ground_truth/dense and /true_scene/points (both LONG-MAP's /ground_truth/points of the same
6 scans) and the runs' topics. Messages are copied byte for byte; only their channel changes.
"""
import sys

from mcap.reader import make_reader
from mcap.writer import Writer


def messages(path, topic):
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=[topic]):
            yield schema, channel, message


def main():
    short, long_map, out, *runs = sys.argv[1:]
    sources = [(short, "/velodyne/points", "/velodyne/points"), (short, "/tf", "/tf"),
               (short, "/ground_truth/points", "/ground_truth/points"),
               (long_map, "/ground_truth/points", "/ground_truth/dense"),
               (long_map, "/ground_truth/points", "/true_scene/points")]
    sources += [(run.split("=", 1)[1], "/completion/points", run.split("=", 1)[0]) for run in runs]
    scans = [m for _, _, m in messages(short, "/velodyne/points")]
    stamps = [m.log_time for m in scans]
    long_scans = [m.data for _, _, m in messages(long_map, "/velodyne/points")][:len(scans)]
    if long_scans != [m.data for m in scans]:
        sys.exit(f"{long_map}: its first {len(scans)} scans are not {short}'s: not the same drive")
    with open(out, "wb") as f:
        writer = Writer(f)
        writer.start()
        schemas = {}
        for path, topic, renamed in sources:
            channel_id = None
            for i, (schema, channel, message) in enumerate(messages(path, topic)):
                if i >= len(stamps):
                    break
                if schema.name not in schemas:
                    schemas[schema.name] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel_id is None:
                    channel_id = writer.register_channel(renamed, channel.message_encoding, schemas[schema.name])
                if message.log_time != stamps[i]:
                    sys.exit(f"{path} {topic}: message {i} is stamped {message.log_time}, "
                             f"the short drive's scan {i} {stamps[i]}: not the same drive")
                writer.add_message(channel_id, message.log_time, message.data, message.publish_time)
        writer.finish()


if __name__ == "__main__":
    main()
