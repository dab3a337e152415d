"""The vote of `complete --accumulate`, recomputed from a completed file's per-scan completions:
for each --map-min-fraction F, the voxels (0.1 m) that at least F of the completions covering
them (sensor within 50 m of the voxel centre) put a point in, and their CD to /map/points, in
whole and within 50 m of the drive (what completions can reach). Protobuf files (ingest's).

    python benches/completion_map_vote.py COMPLETED.mcap 0,0.05,0.1,0.15,0.2
"""
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

VOXEL, RANGE, MIN_RANGE = 0.1, 50.0, 3.5


def stamp(t):
    return t.seconds * 10**9 + t.nanos


def xyz(cloud):
    raw = np.frombuffer(cloud.data, dtype=np.uint8).reshape(-1, cloud.point_stride)
    return raw[:, :12].copy().view("<f4").reshape(-1, 3).astype(np.float64)


def main():
    path, fractions = sys.argv[1], [float(v) for v in sys.argv[2].split(",")]
    poses, completions, map_parts = {}, [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, d in reader.iter_decoded_messages(topics=["/tf", "/completion/points", "/map/points"]):
            if ch.topic == "/tf":
                m = np.eye(4)
                q = d.rotation
                m[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                m[:3, 3] = [d.translation.x, d.translation.y, d.translation.z]
                poses[stamp(d.timestamp)] = m
            elif ch.topic == "/map/points":
                map_parts.append(xyz(d))
            else:
                completions.append((stamp(d.timestamp), xyz(d)))
    world_map = np.concatenate(map_parts)
    positions = np.array([poses[s][:3, 3] for s, _ in completions])
    keys = []
    for s, points in completions:
        points = points[np.linalg.norm(points, axis=1) > MIN_RANGE]
        world = points @ poses[s][:3, :3].T + poses[s][:3, 3]
        keys.append(np.unique(np.floor(world / VOXEL).astype(np.int64), axis=0))
    voxels, votes = np.unique(np.concatenate(keys), axis=0, return_counts=True)
    centres = (voxels + 0.5) * VOXEL
    drive = cKDTree(positions)
    coverage = np.array([len(c) for c in drive.query_ball_point(centres, RANGE)])
    near = world_map[np.array([len(c) > 0 for c in drive.query_ball_point(world_map, RANGE)])]
    print(f"/map/points {len(world_map)} points, {len(near)} within {RANGE:.0f} m of the drive; {len(completions)} completions")
    print("| fraction | points | x map | CD | completion->map | map->completion | CD, map within 50 m |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    whole = cKDTree(world_map)
    for fraction in fractions:
        kept = centres[votes >= np.maximum(1, fraction * coverage)]
        tree = cKDTree(kept)
        to_map, _ = whole.query(kept)
        from_map, _ = tree.query(world_map)
        from_near, _ = tree.query(near)
        print(f"| {fraction:g} | {len(kept)} | {len(kept) / len(world_map):.2f} | {(to_map.mean() + from_map.mean()) / 2:.3f} "
              f"| {to_map.mean():.3f} | {from_map.mean():.3f} | {(to_map.mean() + from_near.mean()) / 2:.3f} |")


if __name__ == "__main__":
    main()
