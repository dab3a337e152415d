use std::collections::BTreeMap;
use std::path::Path;

use super::*;

/// A file with every record kind that has a CRC: zstd chunks (two channels, message indexes),
/// an attachment, metadata, statistics, every index and summary offsets.
fn sound_file(path: &Path, compression: Option<mcap::Compression>) {
    let file = std::fs::File::create(path).unwrap();
    let options = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(256));
    let mut w = options.create(std::io::BufWriter::new(file)).unwrap();
    let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
    let a = w
        .add_channel(schema, "/a", "json", &BTreeMap::new())
        .unwrap();
    let b = w.add_channel(0, "/b", "json", &BTreeMap::new()).unwrap();
    for i in 0..20u64 {
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: i as u32,
            log_time: 100 + i,
            publish_time: 100 + i,
        };
        w.write_to_known_channel(&header(a), &[i as u8; 40])
            .unwrap();
        w.write_to_known_channel(&header(b), b"{}").unwrap();
    }
    w.attach(&mcap::Attachment {
        log_time: 5,
        create_time: 6,
        name: "calib.txt".into(),
        media_type: "text/plain".into(),
        data: std::borrow::Cow::Borrowed(b"P0: 1 0 0"),
    })
    .unwrap();
    let metadata = BTreeMap::from([("k".to_string(), "v".to_string())]);
    w.write_metadata(&mcap::records::Metadata {
        name: "m".into(),
        metadata,
    })
    .unwrap();
    w.finish().unwrap();
}

/// The offsets of the top-level records with `opcode`.
fn records_with(bytes: &[u8], opcode: u8) -> Vec<usize> {
    let mut at = 8;
    let mut found = Vec::new();
    while at + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == opcode {
            found.push(at);
        }
        if bytes[at] == 0x02 {
            break;
        }
        at += 9 + len;
    }
    found
}

fn check_bytes(bytes: &[u8]) -> CheckReport {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.mcap");
    std::fs::write(&path, bytes).unwrap();
    check_file(&path).unwrap()
}

fn problems(bytes: &[u8]) -> Vec<String> {
    check_bytes(bytes)
        .problems
        .iter()
        .map(|p| p.to_string())
        .collect()
}

fn sound_bytes(compression: Option<mcap::Compression>) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sound.mcap");
    sound_file(&path, compression);
    std::fs::read(path).unwrap()
}

#[test]
fn a_sound_file_passes_with_every_compression() {
    for compression in [
        None,
        Some(mcap::Compression::Zstd),
        Some(mcap::Compression::Lz4),
    ] {
        let report = check_bytes(&sound_bytes(compression));
        assert_eq!(report.problems, vec![], "{compression:?}");
        assert_eq!(report.messages, 40);
        assert!(report.chunks > 2, "{} chunks", report.chunks);
    }
}

#[test]
fn finds_a_flipped_byte_in_a_chunks_compressed_data() {
    let mut bytes = sound_bytes(Some(mcap::Compression::Zstd));
    let chunk = records_with(&bytes, 0x06)[1];
    let last =
        chunk + 9 + u64::from_le_bytes(bytes[chunk + 1..chunk + 9].try_into().unwrap()) as usize
            - 1;
    bytes[last - 3] ^= 0x10;
    let found = problems(&bytes);
    assert!(
        found
            .iter()
            .any(|p| p.starts_with(&format!("chunk at byte {chunk}: "))),
        "{found:?}"
    );
}

#[test]
fn finds_a_wrong_crc_in_every_record_kind_that_has_one() {
    let sound = sound_bytes(Some(mcap::Compression::Zstd));
    let field = |opcode: u8, at_from_end: usize| {
        let at = records_with(&sound, opcode)[0];
        let len = u64::from_le_bytes(sound[at + 1..at + 9].try_into().unwrap()) as usize;
        (at, at + 9 + len - at_from_end)
    };
    // chunk: uncompressed_crc after start, end, uncompressed size (3 × u64).
    let chunk = records_with(&sound, 0x06)[0];
    let cases = [
        ("chunk", chunk, chunk + 9 + 24, "CRC mismatch"),
        (
            "attachment",
            field(0x09, 4).0,
            field(0x09, 4).1,
            "CRC mismatch",
        ),
        (
            "data end",
            field(0x0F, 4).0,
            field(0x0F, 4).1,
            "data section CRC",
        ),
        ("footer", field(0x02, 4).0, field(0x02, 4).1, "summary CRC"),
    ];
    for (kind, record, byte, what) in cases {
        let mut bytes = sound.clone();
        bytes[byte] ^= 0x01;
        let found = problems(&bytes);
        let expected = format!("{kind} at byte {record}: ");
        assert!(
            found
                .iter()
                .any(|p| p.starts_with(&expected) && p.contains(what)),
            "{kind}: {found:?}"
        );
    }
}

#[test]
fn finds_a_message_index_that_points_outside_its_chunk() {
    let mut bytes = sound_bytes(None);
    let index = records_with(&bytes, 0x07)[0];
    // channel id (2), entries' byte length (4), then the first entry: log time, offset.
    let offset = index + 9 + 2 + 4 + 8;
    bytes[offset..offset + 8].copy_from_slice(&1_000_000u64.to_le_bytes());
    // The summary's CRC covers none of this; the data section's does: clear it.
    let data_end = records_with(&bytes, 0x0F)[0];
    bytes[data_end + 9..data_end + 13].copy_from_slice(&[0; 4]);
    let found = problems(&bytes);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(
        found[0].starts_with(&format!(
            "message index at byte {index}: entry 0 points to byte 1000000"
        )),
        "{found:?}"
    );
}

#[test]
fn finds_statistics_that_disagree() {
    let mut bytes = sound_bytes(None);
    let stats = records_with(&bytes, 0x0B)[0];
    bytes[stats + 9] += 1; // message_count
    let footer = records_with(&bytes, 0x02)[0];
    bytes[footer + 9 + 16..footer + 9 + 20].copy_from_slice(&[0; 4]); // summary CRC: not computed
    let found = problems(&bytes);
    assert_eq!(
        found,
        vec![format!(
            "statistics at byte {stats}: message_count is 41, the file has 40"
        )]
    );
}

#[test]
fn finds_a_truncated_file_wherever_it_is_cut() {
    let sound = sound_bytes(Some(mcap::Compression::Zstd));
    for cut in [4, 9, 40, sound.len() / 2, sound.len() - 30, sound.len() - 3] {
        let found = problems(&sound[..cut]);
        assert!(
            found
                .last()
                .is_some_and(|p| p.contains("truncated") || p.contains("magic")),
            "cut at {cut}: {found:?}"
        );
    }
}
