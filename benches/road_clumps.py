"""Clumps on the road: the coefficient of variation (std / mean) of a cloud's point count per
0.5 m (x, y) cell, over the road cells of real frame 0 (the cells holding scan points labelled
road, 40, in its label file). An even surface gives a low value; the blotchy clumps of a
completion raise it.

    python benches/road_clumps.py COMPLETED.mcap TOPIC [TOPIC...] [--real DIR]

Prints one line per topic: points in road cells, cells, CV. The first scan of the file must be
real frame 0 (the file `benches/real_frames.sh` completes, or any `complete` output of it).
"""
import argparse
import pathlib

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

CELL = 0.5
ROAD = 40


def xyz(cloud):
    stride = cloud.point_stride
    raw = np.frombuffer(cloud.data, dtype=np.uint8).reshape(-1, stride)
    return raw[:, :12].copy().view("<f4").reshape(-1, 3)


def first_clouds(path, topics):
    """The first message's cloud of each topic, as (N, 3)."""
    found = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=topics):
            if channel.topic not in found:
                found[channel.topic] = xyz(msg)
            if len(found) == len(topics):
                break
    return found


def main():
    here = pathlib.Path(__file__).resolve().parent
    ap = argparse.ArgumentParser()
    ap.add_argument("mcap")
    ap.add_argument("topics", nargs="+")
    ap.add_argument("--real", default=here.parent.parent / "shared/data/semantickitti-real")
    a = ap.parse_args()
    seq = pathlib.Path(a.real) / "sequences/00"
    scan = np.fromfile(seq / "velodyne/000000.bin", dtype="<f4").reshape(-1, 4)[:, :3]
    labels = np.fromfile(seq / "labels/000000.label", dtype="<u4") & 0xFFFF
    road = scan[labels == ROAD]
    cells = {tuple(c) for c in np.floor(road[:, :2] / CELL).astype(np.int64)}
    clouds = first_clouds(a.mcap, a.topics)
    for topic in a.topics:
        pts = clouds[topic]
        keys = np.floor(pts[:, :2] / CELL).astype(np.int64)
        counts = {c: 0 for c in cells}
        for k in map(tuple, keys):
            if k in counts:
                counts[k] += 1
        v = np.array(list(counts.values()), dtype=np.float64)
        print(f"{topic}: {int(v.sum())} points in {len(v)} road cells, CV {v.std() / v.mean():.3f}")


if __name__ == "__main__":
    main()
