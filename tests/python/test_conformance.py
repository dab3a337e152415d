"""The official MCAP conformance suite (foxglove/mcap `tests/conformance`, in
../shared/conformance): `info --json`, `info --messages` and `info --check` on each of its 416 valid files,
checked against the records the suite says a reader must yield (the `.json` beside each file):
schemas, channels, every message (by the sha256 of its data), metadata, attachments and the
time range."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest

SUITE = Path(__file__).resolve().parents[2].parent / "shared" / "conformance" / "data"
FILES = sorted(SUITE.glob("*/*.mcap")) if SUITE.is_dir() else []


def _bin() -> str:
    return os.environ.get("LIDAR_MCAP_BIN", "target/release/lidar-mcap")


def expected(path: Path) -> dict:
    """What a reader must yield, from the suite's records (data-section records only: the
    summary repeats schemas and channels, and indexes them)."""
    records = json.loads(path.with_suffix(".json").read_text())["records"]
    schemas, channels, messages, metadata, attachments = {}, {}, [], [], []
    for r in records:
        f = dict((k, v) for k, v in r["fields"])
        kind = r["type"]
        if kind == "Schema":
            schemas[int(f["id"])] = {
                "id": int(f["id"]),
                "name": f["name"],
                "encoding": f["encoding"],
                "data_bytes": len(f["data"]),
            }
        elif kind == "Channel":
            channels[int(f["id"])] = {
                "id": int(f["id"]),
                "topic": f["topic"],
                "schema_id": int(f["schema_id"]),
                "message_encoding": f["message_encoding"],
                "metadata": f["metadata"],
            }
        elif kind == "Message":
            data = bytes(int(b) for b in f["data"])
            messages.append(
                "\t".join(
                    [f["channel_id"], f["sequence"], f["log_time"], f["publish_time"],
                     hashlib.sha256(data).hexdigest()]
                )
            )
        elif kind == "Metadata":
            metadata.append((f["name"], f["metadata"]))
        elif kind == "Attachment":
            attachments.append(
                {
                    "name": f["name"],
                    "media_type": f["media_type"],
                    "log_time": int(f["log_time"]),
                    "size": len(f["data"]),
                }
            )
    times = [int(m.split("\t")[2]) for m in messages]
    return {
        "schemas": [schemas[k] for k in sorted(schemas)],
        "channels": [channels[k] for k in sorted(channels)],
        "messages": messages,
        "metadata": metadata,
        "attachments": attachments,
        "start": min(times) if times else None,
        "end": max(times) if times else None,
    }


def mismatches(path: Path) -> list[str]:
    """Every way `info` disagrees with the suite on `path` (empty: conformant)."""
    want = expected(path)
    info = subprocess.run([_bin(), "info", "--json", str(path)], capture_output=True, text=True)
    if info.returncode != 0:
        return [f"info --json exited {info.returncode}: {info.stderr.strip()}"]
    got = json.loads(info.stdout)
    listed = subprocess.run(
        [_bin(), "info", "--messages", str(path)], capture_output=True, text=True
    )
    if listed.returncode != 0:
        return [f"info --messages exited {listed.returncode}: {listed.stderr.strip()}"]
    problems = []
    check = subprocess.run([_bin(), "info", "--check", str(path)], capture_output=True, text=True)
    if (check.returncode, check.stdout) != (0, "ok\n"):
        problems.append(f"info --check exited {check.returncode}: {check.stderr.strip()}")
    channels = [
        {k: c[k] for k in ("id", "topic", "schema_id", "message_encoding", "metadata")}
        for c in got["channels"]
    ]
    checks = {
        "schemas": (got["schemas"], want["schemas"]),
        "channels": (channels, want["channels"]),
        "messages (info --messages)": (listed.stdout.splitlines(), want["messages"]),
        "message count": (got["messages"], len(want["messages"])),
        "metadata_names": (got["metadata_names"], [n for n, _ in want["metadata"]]),
        "metadata": (got["metadata"], {n: m for n, m in want["metadata"]}),
        "attachment_list": (got["attachment_list"], want["attachments"]),
        "attachments": (got["attachments"], len(want["attachments"])),
        "start_time_ns": (got["start_time_ns"], want["start"]),
        "end_time_ns": (got["end_time_ns"], want["end"]),
    }
    per_channel = {}
    for m in want["messages"]:
        cid = int(m.split("\t")[0])
        per_channel[cid] = per_channel.get(cid, 0) + 1
    checks["messages per channel"] = (
        {c["id"]: c["messages"] for c in got["channels"] if c["messages"]},
        per_channel,
    )
    for what, (have, should) in checks.items():
        if have != should:
            problems.append(f"{what}: got {have!r}, expected {should!r}")
    return problems


def test_the_suite_is_there():
    assert len(FILES) == 416, f"{SUITE}: {len(FILES)} files, the suite has 416"


def test_every_conformance_file_reads_as_the_suite_says():
    failed = {}
    for path in FILES:
        problems = mismatches(path)
        if problems:
            failed[str(path.relative_to(SUITE))] = problems
    report = "\n".join(f"{name}: {'; '.join(p)}" for name, p in list(failed.items())[:20])
    assert not failed, f"{len(failed)} of {len(FILES)} files disagree with the suite:\n{report}"


@pytest.mark.parametrize("name", ["OneMessage/OneMessage.mcap"])
def test_a_file_that_differs_from_its_records_is_caught(name, tmp_path):
    """The check can fail: a copy whose expected records name another message does not pass."""
    src = SUITE / name
    if not src.exists():
        pytest.skip("conformance suite not present")
    copy = tmp_path / "OneMessage.mcap"
    copy.write_bytes(src.read_bytes())
    records = json.loads(src.with_suffix(".json").read_text())
    for r in records["records"]:
        if r["type"] == "Message":
            r["fields"] = [[k, ["9"] if k == "data" else v] for k, v in r["fields"]]
    copy.with_suffix(".json").write_text(json.dumps(records))
    assert any("messages" in p for p in mismatches(copy))
