//! The inputs of the hostile cases: an ingested and mapped simulated drive, corrupt copies of
//! its dataset and MCAP files, crafted MCAP and ROS 2 logs, FIFOs and links.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::{fixtures, run_ok, s};

/// The fixtures every case reads: an ingested and mapped simulated drive, and corrupt copies.
pub(super) struct Inputs {
    pub(super) dir: PathBuf,
    pub(super) sim: PathBuf,
    pub(super) map: PathBuf,
}

pub(super) fn write_file(path: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(path, bytes).unwrap();
    path.to_path_buf()
}

/// A KITTI `.bin` of `points` (x, y, z, reflectance).
pub(super) fn bin_of(points: &[[f32; 4]]) -> Vec<u8> {
    points
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// A copy of the SemanticKITTI fixture to corrupt.
pub(super) fn dataset_copy(dir: &Path, name: &str) -> PathBuf {
    let root = dir.join(name);
    crate::util::copy_tree(&fixtures().join("semantickitti-sim"), &root);
    root
}

pub(super) fn scan0(root: &Path) -> PathBuf {
    root.join("sequences/00/velodyne/000000.bin")
}

/// An MCAP with one scan on /velodyne/points and its /tf, either of which may be corrupt.
pub(super) fn crafted_mcap(path: &Path, points: &[[f32; 3]], translation_x: f64) -> PathBuf {
    use lidar_mcap::cloud::Cloud;
    use lidar_mcap::mcap_io::{Coloring, McapOptions, McapOutput, encode_cloud};
    let mut out = McapOutput::create(path, &McapOptions::default()).unwrap();
    let cloud_channel = out
        .add_foxglove_channel::<foxglove::messages::PointCloud>("/velodyne/points")
        .unwrap();
    let tf_channel = out
        .add_foxglove_channel::<foxglove::messages::FrameTransform>("/tf")
        .unwrap();
    let cloud = Cloud {
        points: points.to_vec(),
        intensity: None,
        labels: None,
    };
    let stamp = 1_000_000_000;
    let msg = encode_cloud(&cloud, "velodyne", stamp, Coloring::Auto);
    out.write_proto(cloud_channel, 0, stamp, &msg).unwrap();
    let tf = foxglove::messages::FrameTransform {
        timestamp: Some(foxglove::messages::Timestamp::new(1, 0)),
        parent_frame_id: "world".into(),
        child_frame_id: "velodyne".into(),
        translation: Some(foxglove::messages::Vector3 {
            x: translation_x,
            y: 0.0,
            z: 0.0,
        }),
        rotation: Some(foxglove::messages::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    };
    out.write_proto(tf_channel, 0, stamp, &tf).unwrap();
    out.finish().unwrap();
    path.to_path_buf()
}

/// A copy of the MCAP `from` in which the first message on `topic` comes twice (its second
/// copy one nanosecond later in log time): two scans with one stamp.
pub(super) fn with_repeated_message(from: &Path, to: &Path, topic: &str) -> PathBuf {
    let bytes = std::fs::read(from).unwrap();
    let mut w =
        mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(to).unwrap())).unwrap();
    let mut ids = std::collections::HashMap::new();
    let mut repeated = false;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let m = message.unwrap();
        let id = *ids.entry(m.channel.id).or_insert_with(|| {
            let schema = m
                .channel
                .schema
                .as_ref()
                .map_or(0, |s| w.add_schema(&s.name, &s.encoding, &s.data).unwrap());
            w.add_channel(
                schema,
                &m.channel.topic,
                &m.channel.message_encoding,
                &m.channel.metadata,
            )
            .unwrap()
        });
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data).unwrap();
        if m.channel.topic == topic && !repeated {
            repeated = true;
            let again = mcap::records::MessageHeader {
                log_time: m.log_time + 1,
                ..header
            };
            w.write_to_known_channel(&again, &m.data).unwrap();
        }
    }
    w.finish().unwrap();
    w.into_inner().flush().unwrap();
    to.to_path_buf()
}

/// A ROS 2 log: one PointCloud2 on /points (the CDR bytes `cloud`, in frame `velodyne`) and the
/// tf2 chain map → base_link → `tf_child` on /tf_static.
pub(super) fn crafted_ros2(path: &Path, cloud: &[u8], tf_child: &str) -> PathBuf {
    use lidar_mcap::geometry::Pose;
    use lidar_mcap::mcap_io::ros2::{self, tf};
    use lidar_mcap::mcap_io::transform::DecodedTransform;
    use lidar_mcap::mcap_io::{McapOptions, McapOutput};
    let mut out = McapOutput::create(path, &McapOptions::default()).unwrap();
    let w = out.writer();
    let tf_schema = w
        .add_schema(
            ros2::TF_MESSAGE_SCHEMA,
            ros2::ROS2MSG,
            b"geometry_msgs/TransformStamped[] transforms",
        )
        .unwrap();
    let tf_channel = w
        .add_channel(tf_schema, "/tf_static", ros2::CDR, &Default::default())
        .unwrap();
    let cloud_schema = w
        .add_schema(
            ros2::POINT_CLOUD2_SCHEMA,
            ros2::ROS2MSG,
            ros2::POINT_CLOUD2_DEFINITION.as_bytes(),
        )
        .unwrap();
    let cloud_channel = w
        .add_channel(cloud_schema, "/points", ros2::CDR, &Default::default())
        .unwrap();
    let edge = |parent: &str, child: &str| DecodedTransform {
        parent: parent.into(),
        child: child.into(),
        timestamp_nanos: 1_000_000_000,
        parent_from_child: Pose::identity(),
    };
    let tf =
        tf::encode_tf_message(&[edge("map", "base_link"), edge("base_link", tf_child)]).unwrap();
    let header = |channel_id| mcap::records::MessageHeader {
        channel_id,
        sequence: 0,
        log_time: 1_000_000_000,
        publish_time: 1_000_000_000,
    };
    w.write_to_known_channel(&header(tf_channel), &tf).unwrap();
    w.write_to_known_channel(&header(cloud_channel), cloud)
        .unwrap();
    out.finish().unwrap();
    path.to_path_buf()
}

/// CDR bytes of a PointCloud2 of `n` points (x, y, z FLOAT32), changed by `edit`.
pub(super) fn point_cloud2(
    n: usize,
    edit: impl FnOnce(&mut lidar_mcap::mcap_io::ros2::point_cloud2::PointCloud2),
) -> Vec<u8> {
    use lidar_mcap::mcap_io::ros2::point_cloud2::{FLOAT32, PointCloud2, PointField};
    use lidar_mcap::mcap_io::ros2::{Header, Time, to_cdr};
    let data: Vec<u8> = (0..n * 3)
        .flat_map(|i| (5.0 + i as f32).to_le_bytes())
        .collect();
    let field = |name: &str, offset| PointField {
        name: name.into(),
        offset,
        datatype: FLOAT32,
        count: 1,
    };
    let mut msg = PointCloud2 {
        header: Header {
            stamp: Time { sec: 1, nanosec: 0 },
            frame_id: "velodyne".into(),
        },
        height: 1,
        width: n as u32,
        fields: vec![field("x", 0), field("y", 4), field("z", 8)],
        is_bigendian: false,
        point_step: 12,
        row_step: 12 * n as u32,
        data: &data,
        is_dense: true,
    };
    edit(&mut msg);
    to_cdr(&msg).unwrap()
}

/// A copy of `from` with the 8-byte length of the record at `offset` set to 2^60.
pub(super) fn lying_length(from: &Path, to: &Path, offset: u64) -> PathBuf {
    let mut bytes = std::fs::read(from).unwrap();
    let at = offset as usize + 1;
    bytes[at..at + 8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    write_file(to, &bytes)
}

pub(super) fn summary_of(path: &Path) -> mcap::Summary {
    let bytes = std::fs::read(path).unwrap();
    mcap::Summary::read(&bytes).unwrap().unwrap()
}

pub(super) fn mkfifo(path: &Path) -> PathBuf {
    assert!(Command::new("mkfifo").arg(path).status().unwrap().success());
    path.to_path_buf()
}

pub(super) fn prepare() -> (tempfile::TempDir, Inputs) {
    let (tmp, sim, map) = crate::util::ingested_and_mapped();
    let dir = tmp.path().to_path_buf();
    (tmp, Inputs { dir, sim, map })
}

/// Every crafted input, by the name the cases use. `_tmp` holds them all.
pub(super) struct Crafted {
    pub(super) inp: Inputs,
    /// The mapped drive's summary.
    pub(super) summary: mcap::Summary,
    pub(super) label_dir: PathBuf,
    pub(super) odd: PathBuf,
    pub(super) huge: PathBuf,
    pub(super) zero: PathBuf,
    pub(super) far: PathBuf,
    pub(super) nan: PathBuf,
    pub(super) poses: PathBuf,
    pub(super) calib: PathBuf,
    pub(super) back: PathBuf,
    pub(super) same: PathBuf,
    pub(super) gap: PathBuf,
    pub(super) k360_back: PathBuf,
    pub(super) own_poses: PathBuf,
    pub(super) own_poses_file: PathBuf,
    pub(super) bad_magic: PathBuf,
    pub(super) bad_crc: PathBuf,
    pub(super) lying_chunk: PathBuf,
    pub(super) lying_metadata: PathBuf,
    pub(super) flipped: PathBuf,
    pub(super) truncated: PathBuf,
    pub(super) zeros: PathBuf,
    pub(super) nan_points: PathBuf,
    pub(super) nan_tf: PathBuf,
    pub(super) ros2_truncated: PathBuf,
    pub(super) ros2_step0: PathBuf,
    pub(super) ros2_field: PathBuf,
    pub(super) ros2_no_tf: PathBuf,
    pub(super) ros2_good: PathBuf,
    pub(super) fifo: PathBuf,
    pub(super) fifo_bin: PathBuf,
    pub(super) own_map: PathBuf,
    pub(super) repeated: PathBuf,
    pub(super) completed: PathBuf,
    pub(super) big_bin: PathBuf,
    pub(super) odd_bin: PathBuf,
    pub(super) nan_bin: PathBuf,
    pub(super) zero_bin: PathBuf,
    pub(super) out: PathBuf,
    pub(super) sim: String,
    pub(super) map: String,
    pub(super) good_bin: String,
    pub(super) o_: String,
    pub(super) poses_before: Vec<u8>,
    pub(super) own_map_before: Vec<u8>,
}

impl Crafted {
    pub(super) fn new() -> (tempfile::TempDir, Self) {
        let (tmp, inp) = prepare();
        let dir = inp.dir.clone();
        let d = dir.as_path();
        let out = d.join("out");
        std::fs::create_dir_all(&out).unwrap();
        let (sim, map) = (s(&inp.sim).to_string(), s(&inp.map).to_string());

        // Dataset corruptions, each in its own copy.
        let label_dir = dataset_copy(d, "label-dir");
        let label0 = label_dir.join("sequences/00/labels/000000.label");
        std::fs::remove_file(&label0).unwrap();
        std::fs::create_dir(&label0).unwrap();
        let odd = dataset_copy(d, "odd");
        std::fs::OpenOptions::new()
            .append(true)
            .open(scan0(&odd))
            .unwrap()
            .write_all(&[1, 2, 3])
            .unwrap();
        let huge = dataset_copy(d, "huge");
        std::fs::OpenOptions::new()
            .write(true)
            .open(scan0(&huge))
            .unwrap()
            .set_len(2 << 30)
            .unwrap();
        let zero = dataset_copy(d, "zero");
        std::fs::remove_file(scan0(&zero)).unwrap();
        std::os::unix::fs::symlink("/dev/zero", scan0(&zero)).unwrap();
        let far = dataset_copy(d, "far");
        write_file(
            &scan0(&far),
            &bin_of(&[[1e30, 0.0, 0.0, 0.5], [1.0, 2.0, 0.0, 0.5]]),
        );
        let nan = dataset_copy(d, "nan");
        write_file(&scan0(&nan), &bin_of(&[[f32::NAN, 0.0, 0.0, 0.5]]));
        let poses = dataset_copy(d, "poses");
        write_file(&poses.join("sequences/00/poses.txt"), b"1 0 0 zero\n");
        let calib = dataset_copy(d, "calib");
        write_file(
            &calib.join("sequences/00/calib.txt"),
            b"P0: 1 0 0 0 0 1 0 0 0 0 1 0\n",
        );
        let back = dataset_copy(d, "back");
        let times = back.join("sequences/00/times.txt");
        let text = std::fs::read_to_string(&times).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines.swap(1, 2);
        write_file(&times, (lines.join("\n") + "\n").as_bytes());
        let same = dataset_copy(d, "same");
        let same_times = same.join("sequences/00/times.txt");
        let text = std::fs::read_to_string(&same_times).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines[2] = lines[1];
        write_file(&same_times, (lines.join("\n") + "\n").as_bytes());
        let gap = dataset_copy(d, "gap");
        std::fs::remove_file(gap.join("sequences/00/velodyne/000001.bin")).unwrap();
        let k360_back = d.join("k360back");
        crate::util::copy_tree(&fixtures().join("kitti360-sim"), &k360_back);
        let stamps =
            k360_back.join("data_3d_raw/2013_05_28_drive_0000_sync/velodyne_points/timestamps.txt");
        let text = std::fs::read_to_string(&stamps).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines.swap(2, 3); // frames 0 and 1 have no pose in the fixture (as in real KITTI-360)
        write_file(&stamps, (lines.join("\n") + "\n").as_bytes());
        let own_poses = dataset_copy(d, "own");
        let own_poses_file = own_poses.join("sequences/00/poses.txt");
        let poses_before = std::fs::read(&own_poses_file).unwrap();

        // MCAP corruptions.
        let map_bytes = std::fs::read(&inp.map).unwrap();
        let mut bad_magic = map_bytes.clone();
        bad_magic[1] = b'X';
        let bad_magic = write_file(&d.join("bad-magic.mcap"), &bad_magic);
        let mut bad_crc = map_bytes.clone();
        let n = bad_crc.len();
        bad_crc[n - 9] ^= 0xff; // the footer's summary CRC, just before the closing magic
        let bad_crc = write_file(&d.join("bad-crc.mcap"), &bad_crc);
        let summary = summary_of(&inp.map);
        let chunk_at = summary.chunk_indexes[0].chunk_start_offset;
        let lying_chunk = lying_length(&inp.map, &d.join("lying-chunk.mcap"), chunk_at);
        let metadata_at = summary.metadata_indexes[0].offset;
        let lying_metadata = lying_length(&inp.map, &d.join("lying-metadata.mcap"), metadata_at);
        let mut flipped = map_bytes.clone();
        let chunk = &summary.chunk_indexes[0];
        flipped[(chunk.chunk_start_offset + chunk.chunk_length - 5) as usize] ^= 0x40;
        let flipped = write_file(&d.join("flipped-chunk.mcap"), &flipped);
        let truncated = write_file(&d.join("truncated.mcap"), &map_bytes[..map_bytes.len() / 2]);
        let mut zeros = mcap::MAGIC.to_vec();
        zeros.resize(64 << 20, 0);
        let zeros = write_file(&d.join("zeros.mcap"), &zeros);
        let nan_points = crafted_mcap(&d.join("nan-points.mcap"), &[[f32::NAN, 0.0, 0.0]], 0.0);
        let nan_tf = crafted_mcap(&d.join("nan-tf.mcap"), &[[1.0, 2.0, 0.0]], f64::NAN);
        let good_cloud = point_cloud2(100, |_| {});
        let ros2_truncated = crafted_ros2(
            &d.join("ros2-truncated.mcap"),
            &good_cloud[..good_cloud.len() / 2],
            "velodyne",
        );
        let ros2_step0 = crafted_ros2(
            &d.join("ros2-step0.mcap"),
            &point_cloud2(100, |m| m.point_step = 0),
            "velodyne",
        );
        let ros2_field = crafted_ros2(
            &d.join("ros2-field.mcap"),
            &point_cloud2(100, |m| m.fields[2].offset = 10),
            "velodyne",
        );
        let ros2_no_tf = crafted_ros2(&d.join("ros2-no-tf.mcap"), &good_cloud, "camera");
        let ros2_good = crafted_ros2(&d.join("ros2-good.mcap"), &good_cloud, "velodyne");
        let fifo = mkfifo(&d.join("fifo.mcap"));
        let fifo_bin = mkfifo(&d.join("fifo.bin"));
        let own_map = d.join("own-map.mcap");
        std::fs::copy(&inp.map, &own_map).unwrap();
        let own_map_before = std::fs::read(&own_map).unwrap();
        let repeated =
            with_repeated_message(&inp.sim, &d.join("repeated.mcap"), "/velodyne/points");
        let completed = d.join("completed.mcap");
        run_ok(&[
            "complete",
            &map,
            s(&completed),
            "--steps",
            "1",
            "--limit",
            "1",
            "--no-refine",
        ]);

        // .bin inputs of `metrics`.
        let good_bin = s(&scan0(&fixtures().join("semantickitti-sim"))).to_string();
        let big_bin = d.join("big.bin");
        std::fs::File::create(&big_bin)
            .unwrap()
            .set_len(2 << 30)
            .unwrap();
        let odd_bin = write_file(&d.join("odd.bin"), &[0u8; 17]);
        let nan_bin = write_file(&d.join("nan.bin"), &bin_of(&[[f32::NAN, 0.0, 0.0, 0.0]]));
        let zero_bin = d.join("zero.bin");
        std::os::unix::fs::symlink("/dev/zero", &zero_bin).unwrap();

        let o_ = s(&out.join("x.mcap")).to_string();
        let crafted = Self {
            inp,
            summary,
            label_dir,
            odd,
            huge,
            zero,
            far,
            nan,
            poses,
            calib,
            back,
            same,
            gap,
            k360_back,
            own_poses,
            own_poses_file,
            bad_magic,
            bad_crc,
            lying_chunk,
            lying_metadata,
            flipped,
            truncated,
            zeros,
            nan_points,
            nan_tf,
            ros2_truncated,
            ros2_step0,
            ros2_field,
            ros2_no_tf,
            ros2_good,
            fifo,
            fifo_bin,
            own_map,
            repeated,
            completed,
            big_bin,
            odd_bin,
            nan_bin,
            zero_bin,
            out,
            sim,
            map,
            good_bin,
            o_,
            poses_before,
            own_map_before,
        };
        (tmp, crafted)
    }

    /// The folder every input lies in.
    pub(super) fn d(&self) -> &Path {
        &self.inp.dir
    }

    /// `name` in the output folder, which must stay empty.
    pub(super) fn o(&self, name: &str) -> String {
        s(&self.out.join(name)).to_string()
    }
}

/// `ingest semantickitti ROOT --sequence 00 -o TARGET`.
pub(super) fn ingest(root: &Path, target: &str) -> Vec<String> {
    [
        "ingest",
        "semantickitti",
        s(root),
        "--sequence",
        "00",
        "-o",
        target,
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}
