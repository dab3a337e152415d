"""Stages on every valid MCAP layout that carries our topics: real frames (two scans, their
ground truth) rewritten by Python's `mcap` writer with each of its `repeat_*`, index, statistics
and summary-offset options off alone and all off (no summary section left), without chunks,
with each compression, with chunks so small that every message has its own, and with a channel
record repeated inside the data section. On each, `map`, `complete --steps 1`, `eval`, and a
sharded `complete --scans` + `merge` run; the metrics equal the original file's, the input's
messages are kept byte for byte, and the merged shards equal the unsharded run."""

from __future__ import annotations

import json

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, IndexType, Writer

from conftest import REAL, run

LAYOUTS = {
    "no-repeat-channels": dict(repeat_channels=False),
    "no-repeat-schemas": dict(repeat_schemas=False),
    "no-indexes": dict(index_types=IndexType.NONE),
    "no-statistics": dict(use_statistics=False),
    "no-summary-offsets": dict(use_summary_offsets=False),
    "no-summary": dict(
        repeat_channels=False,
        repeat_schemas=False,
        index_types=IndexType.NONE,
        use_statistics=False,
        use_summary_offsets=False,
    ),
    "unchunked": dict(use_chunking=False),
    "uncompressed": dict(compression=CompressionType.NONE),
    "lz4": dict(compression=CompressionType.LZ4),
    "zstd": dict(compression=CompressionType.ZSTD),
    "tiny-chunks": dict(chunk_size=1024),
    "repeated-channel": dict(repeat_channels=False),
}


def messages(path, topics=None):
    # The streaming reader: the seeking one takes channels from the summary, which a valid file
    # need not repeat them in.
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        return [
            (ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, ch, m in reader.iter_messages(log_time_order=False)
            if topics is None or ch.topic in topics
        ]


def rewrite(src, dst, layout, options):
    """`src` rewritten record by record with Python's writer and `options`."""
    with open(src, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        with open(dst, "wb") as out:
            w = Writer(out, **options)
            w.start(profile=reader.get_header().profile, library="test_layouts")
            schema_ids, channel_ids = {}, {}
            for sid, s in sorted(summary.schemas.items()):
                schema_ids[sid] = w.register_schema(s.name, s.encoding, s.data)
            for cid, c in sorted(summary.channels.items()):
                channel_ids[cid] = w.register_channel(
                    c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata
                )
            first = True
            for _, ch, m in reader.iter_messages(log_time_order=False):
                if layout == "repeated-channel" and not first:
                    # The same channel record again, identical, inside the data section.
                    w._Writer__channels.pop(channel_ids[ch.id])
                    register_again(w, ch, schema_ids, channel_ids[ch.id])
                first = False
                w.add_message(channel_ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            for md in metadata:
                w.add_metadata(md.name, md.metadata)
            w.finish()


def register_again(w, ch, schema_ids, cid):
    """Writes `ch`'s channel record once more under its id (the writer's own path for a new
    channel, with the id forced)."""
    from mcap.records import Channel

    record = Channel(
        id=cid,
        topic=ch.topic,
        message_encoding=ch.message_encoding,
        schema_id=schema_ids.get(ch.schema_id, 0),
        metadata=ch.metadata,
    )
    w._Writer__channels[cid] = record
    if w._Writer__chunk_builder:
        w._Writer__chunk_builder.add_channel(record)
    else:
        record.write(w._Writer__record_builder)


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    d = tmp_path_factory.mktemp("layouts")
    scans = d / "scans.mcap"
    run("ingest", "semantickitti", REAL, "--sequence", "00", "--frames", "0..2",
        "--allow-missing-labels", "-o", scans)
    mapped = d / "map.mcap"
    run("map", scans, mapped)
    evaluated = d / "eval.mcap"
    run("eval", mapped, "--prediction", "/velodyne/points", "--write", evaluated)
    for written in (scans, mapped, evaluated):  # what ingest, map and eval --write make
        assert run("info", "--check", written).stdout == "ok\n"
    return scans, mapped


def stage_outputs(scans, path, d):
    """map on `scans`, then complete --steps 1, eval (raw scan and completion) and sharded
    complete + merge on `path` (its map); returns what is compared between layouts."""
    remapped = d / "remap.mcap"
    run("map", scans, remapped)
    completed = d / "completed.mcap"
    run("complete", path, completed, "--steps", "1")
    shards = []
    for i, scans in enumerate(["0..1", "1.."]):
        shard = d / f"shard{i}.mcap"
        run("complete", path, shard, "--steps", "1", "--scans", scans, "--new-channels-only")
        shards.append(shard)
    merged = d / "merged.mcap"
    run("merge", path, *shards, "-o", merged)
    evals = {
        which: json.loads(run("eval", f, "--prediction", topic, "--json").stdout)["summary"]
        for which, f, topic in [
            ("scan", path, "/velodyne/points"),
            ("completion", completed, "/completion/points"),
        ]
    }
    return remapped, completed, merged, evals


def close(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(close(a[k], b[k]) for k in a)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= 1e-9
    return a == b


@pytest.fixture(scope="module")
def reference(original, tmp_path_factory):
    return stage_outputs(*original, tmp_path_factory.mktemp("reference"))


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_stages_read_every_layout(layout, original, reference, tmp_path):
    scans, src = tmp_path / f"{layout}-scans.mcap", tmp_path / f"{layout}.mcap"
    rewrite(original[0], scans, layout, LAYOUTS[layout])
    rewrite(original[1], src, layout, LAYOUTS[layout])
    assert messages(src) == messages(original[1])
    remapped, completed, merged, evals = stage_outputs(scans, src, tmp_path)
    ref_remapped, ref_completed, _, ref_evals = reference
    differ = {
        (which, k): (v, ref_evals[which].get(k))
        for which in evals
        for k, v in evals[which].items()
        if not close(v, ref_evals[which].get(k))
    }
    assert not differ and evals.keys() == ref_evals.keys(), differ
    inputs = {"/velodyne/points", "/tf", "/ground_truth/points", "/map/points"}
    assert messages(completed, inputs) == messages(src, inputs)
    assert messages(completed, {"/completion/points"}) == messages(
        ref_completed, {"/completion/points"}
    )
    assert messages(remapped, {"/velodyne/points", "/tf"}) == messages(scans)
    truth = {"/ground_truth/points", "/map/points"}
    assert messages(remapped, truth) == messages(ref_remapped, truth)
    assert merged.read_bytes() == completed.read_bytes()
    for written in (remapped, completed, merged, tmp_path / "shard0.mcap"):
        assert run("info", "--check", written).stdout == "ok\n"


def test_file_names_that_are_not_utf8(original, tmp_path):
    """Inputs, outputs and the shard record's input name may be any bytes a file name holds."""
    import os
    import subprocess

    from conftest import binary

    d = os.fsencode(tmp_path) + b"/d\xff\xfe"
    os.mkdir(d)
    scans, mapped = d + b"/scans\xff.mcap", d + b"/map\xff.mcap"
    with open(scans, "wb") as f:
        f.write(original[0].read_bytes())

    def stage(*args):
        res = subprocess.run([os.fsencode(binary()), *args], capture_output=True)
        assert res.returncode == 0, res.stderr.decode(errors="replace")
        return res

    stage(b"map", scans, mapped)
    assert messages(mapped, {"/ground_truth/points"}) == messages(
        original[1], {"/ground_truth/points"}
    )
    completed = d + b"/completed\xff.mcap"
    stage(b"complete", mapped, completed, b"--steps", b"1")
    shards = [d + b"/shard0\xff.mcap", d + b"/shard1\xff.mcap"]
    for shard, scans_range in zip(shards, [b"0..1", b"1.."]):
        stage(b"complete", mapped, shard, b"--steps", b"1", b"--scans", scans_range,
              b"--new-channels-only")
    merged = d + b"/merged\xff.mcap"
    stage(b"merge", mapped, *shards, b"-o", merged)
    with open(merged, "rb") as a, open(completed, "rb") as b:
        assert a.read() == b.read()
    report = json.loads(stage(b"eval", completed, b"--json").stdout)
    assert report["summary"]["frames"] == 2
    assert b"map\xef\xbf\xbd.mcap" in stage(b"info", shards[0]).stdout  # shown as U+FFFD
