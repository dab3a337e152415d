"""A completed protobuf output read in node with the TypeScript stack Foxglove itself uses
(@mcap/core with CRCs, protobufjs decoding the embedded FileDescriptorSet): the same point
count per message as Python's mcap + protobuf readers find."""
import json
import shutil
import subprocess

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from conftest import ROOT, run

NODE_DIR = ROOT / "tests" / "node"


def test_node_reads_the_completed_clouds(real_mcap, tmp_path):
    node = shutil.which("node")
    if node is None or not (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir():
        pytest.skip("node or tests/node/node_modules is missing (tests/run.sh installs them with npm)")
    completed = tmp_path / "completed.mcap"
    run("complete", real_mcap, completed, "--steps", "1", "--limit", "3")
    res = subprocess.run([node, str(NODE_DIR / "read_clouds.mjs"), str(completed)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    from_node = json.loads(res.stdout)
    expected = {}
    with open(completed, "rb") as f:
        for schema, channel, _, cloud in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if schema.name != "foxglove.PointCloud":
                continue
            expected.setdefault(channel.topic, []).append(len(cloud.data) // cloud.point_stride)
    assert from_node == expected
    assert len(from_node["/completion/points"]) == len(from_node["/completion/coarse"]) == 3
    assert len(from_node["/velodyne/points"]) == 6
    assert min(from_node["/completion/points"]) > 1000
