//! Hostile input and hostile environments: a table of malformed inputs and odd targets across
//! every command. Each case runs the real binary and asserts the exit status (1, or 2 for a
//! usage error), that stderr names the file or flag and the problem, that nothing panicked,
//! that no output or temp file was left, that it finished within a time bound, and that its
//! peak RSS stayed under 200 MiB.

use std::io::{Read, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{bin, fixtures, run_ok, s};

/// Peak RSS every bad input must stay under.
const MAX_RSS_MIB: f64 = 200.0;

/// What a finished run looked like.
struct Finished {
    code: Option<i32>,
    signal: Option<i32>,
    stdout: String,
    stderr: String,
    rss_mib: f64,
    seconds: f64,
}

/// Runs the binary with a deadline, measuring its peak RSS with `wait4`. The count is an upper
/// bound: the child is spawned with vfork, so its peak starts from the test process's own
/// resident pages before `exec` replaces them.
// Reaped by `wait4` (which also gives the RSS), not by `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_measured(args: &[String], deadline: Duration) -> Finished {
    let start = Instant::now();
    let mut child = Command::new(bin())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn lidar-mcap");
    let pid = child.id() as libc::pid_t;
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let mut status = 0;
    // SAFETY: plain FFI calls on a child we spawned; `rusage` is plain old data.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        let done = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if done == pid {
            break;
        }
        if start.elapsed() > deadline {
            unsafe { libc::kill(pid, libc::SIGKILL) };
            unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
            panic!("lidar-mcap {args:?} did not finish within {deadline:?} (killed)");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let exit = std::process::ExitStatus::from_raw(status);
    Finished {
        code: exit.code(),
        signal: exit.signal(),
        stdout: out_reader.join().unwrap(),
        stderr: err_reader.join().unwrap(),
        rss_mib: usage.ru_maxrss as f64 / 1024.0,
        seconds: start.elapsed().as_secs_f64(),
    }
}

/// One malformed input.
struct Case {
    name: &'static str,
    args: Vec<String>,
    /// 1 for an error, 2 for a usage error.
    code: i32,
    /// Each must appear in stderr (the file or flag, and the problem).
    says: Vec<String>,
    /// Folders that must hold exactly `left` afterwards (no output, no temp file).
    clean: Vec<(PathBuf, Vec<String>)>,
}

/// The arguments of a case, each turned into a `String`.
macro_rules! a {
    ($($e:expr),* $(,)?) => { vec![$(($e).to_string()),*] };
}

fn case(name: &'static str, args: Vec<String>, code: i32, says: &[&str]) -> Case {
    Case {
        name,
        args,
        code,
        says: says.iter().map(|a| a.to_string()).collect(),
        clean: Vec::new(),
    }
}

impl Case {
    /// `dir` must hold exactly `left` after the run.
    fn leaves(mut self, dir: &Path, left: &[&str]) -> Self {
        self.clean.push((
            dir.to_path_buf(),
            left.iter().map(|s| s.to_string()).collect(),
        ));
        self
    }
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The fixtures every case reads: an ingested and mapped simulated drive, and corrupt copies.
struct Inputs {
    dir: PathBuf,
    sim: PathBuf,
    map: PathBuf,
}

fn write_file(path: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(path, bytes).unwrap();
    path.to_path_buf()
}

/// A KITTI `.bin` of `points` (x, y, z, reflectance).
fn bin_of(points: &[[f32; 4]]) -> Vec<u8> {
    points
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// A copy of the SemanticKITTI fixture to corrupt.
fn dataset_copy(dir: &Path, name: &str) -> PathBuf {
    let root = dir.join(name);
    crate::util::copy_tree(&fixtures().join("semantickitti-sim"), &root);
    root
}

fn scan0(root: &Path) -> PathBuf {
    root.join("sequences/00/velodyne/000000.bin")
}

/// An MCAP with one scan on /velodyne/points and its /tf, either of which may be corrupt.
fn crafted_mcap(path: &Path, points: &[[f32; 3]], translation_x: f64) -> PathBuf {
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
fn with_repeated_message(from: &Path, to: &Path, topic: &str) -> PathBuf {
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
fn crafted_ros2(path: &Path, cloud: &[u8], tf_child: &str) -> PathBuf {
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
fn point_cloud2(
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
fn lying_length(from: &Path, to: &Path, offset: u64) -> PathBuf {
    let mut bytes = std::fs::read(from).unwrap();
    let at = offset as usize + 1;
    bytes[at..at + 8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    write_file(to, &bytes)
}

fn summary_of(path: &Path) -> mcap::Summary {
    let bytes = std::fs::read(path).unwrap();
    mcap::Summary::read(&bytes).unwrap().unwrap()
}

fn mkfifo(path: &Path) -> PathBuf {
    assert!(Command::new("mkfifo").arg(path).status().unwrap().success());
    path.to_path_buf()
}

fn prepare() -> (tempfile::TempDir, Inputs) {
    let (tmp, sim, map) = crate::util::ingested_and_mapped();
    let dir = tmp.path().to_path_buf();
    (tmp, Inputs { dir, sim, map })
}

#[test]
fn malformed_inputs_fail_cleanly_with_bounded_time_and_memory() {
    let (_tmp, inp) = prepare();
    let d = &inp.dir;
    let out = d.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let o = |name: &str| s(&out.join(name)).to_string();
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
    let repeated = with_repeated_message(&inp.sim, &d.join("repeated.mcap"), "/velodyne/points");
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

    let sk = |root: &Path| s(root).to_string();
    let ingest = |root: &Path, target: &str| -> Vec<String> {
        [
            "ingest",
            "semantickitti",
            &sk(root),
            "--sequence",
            "00",
            "-o",
            target,
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let o_ = o("x.mcap");
    let cases = vec![
        // ingest
        case(
            "ingest: .bin size not a multiple of 16",
            ingest(&odd, &o_),
            1,
            &["000000.bin", "not a multiple of 16"],
        ),
        case(
            "ingest: 2 GiB .bin refused by its size",
            ingest(&huge, &o_),
            1,
            &["000000.bin", "more than any scan"],
        ),
        case(
            "ingest: .bin is a link to /dev/zero",
            ingest(&zero, &o_),
            1,
            &["000000.bin", "character device"],
        ),
        case(
            "ingest: coordinate 1e30",
            ingest(&far, &o_),
            1,
            &["000000.bin", "point 0", "beyond"],
        ),
        case(
            "ingest: NaN coordinate",
            ingest(&nan, &o_),
            1,
            &["000000.bin", "non-finite"],
        ),
        case(
            "ingest: garbage in poses.txt",
            ingest(&poses, &o_),
            1,
            &["poses.txt:1", "12 numbers"],
        ),
        case(
            "ingest: calib.txt without Tr",
            ingest(&calib, &o_),
            1,
            &["calib.txt", "Tr"],
        ),
        case(
            "ingest: SemanticKITTI times go backwards",
            ingest(&back, &o_),
            1,
            &["times.txt", "backwards"],
        ),
        case(
            "ingest: two SemanticKITTI scans with the same time",
            ingest(&same, &o_),
            1,
            &["times.txt:3", "the same time as the scan before"],
        ),
        case(
            "ingest: KITTI-360 timestamps go backwards",
            a![
                "ingest",
                "kitti360",
                sk(&k360_back),
                "--sequence",
                "0000",
                "-o",
                o_
            ],
            1,
            &["timestamps.txt", "backwards"],
        ),
        case(
            "ingest: output is the dataset's poses.txt",
            ingest(&own_poses, s(&own_poses_file)),
            1,
            &["poses.txt", "is the input"],
        ),
        case(
            "ingest: output is /dev/null",
            ingest(&fixtures().join("semantickitti-sim"), "/dev/null"),
            1,
            &["/dev/null", "not a regular file"],
        ),
        case(
            "ingest: --frames past the last scan",
            {
                let mut v = ingest(&fixtures().join("semantickitti-sim"), &o_);
                v.extend(["--frames".to_string(), "2..9".to_string()]);
                v
            },
            1,
            &["frames 4..9 are past the last scan (4 scans)"],
        ),
        case(
            "ingest: a scan missing inside the --frames range",
            {
                let mut v = ingest(&gap, &o_);
                v.extend(["--frames".to_string(), "0..3".to_string()]);
                v
            },
            1,
            &["frames 1 of --frames 0..3 have no .bin file"],
        ),
        case(
            "ingest: KITTI-360 --frames past the last scan",
            a![
                "ingest",
                "kitti360",
                s(&fixtures().join("kitti360-sim")),
                "--sequence",
                "0000",
                "-o",
                o_,
                "--frames",
                "0..999"
            ],
            1,
            &["..999 are past the last scan ("],
        ),
        case(
            "ingest: a label file that is a directory, with --allow-missing-labels",
            {
                let mut v = ingest(&label_dir, &o_);
                v.push("--allow-missing-labels".to_string());
                v
            },
            1,
            &["000000.label", "not a regular file"],
        ),
        case(
            "ingest: --epoch-nanos so late that the times overflow",
            {
                let mut v = ingest(&fixtures().join("semantickitti-sim"), &o_);
                v.extend(["--epoch-nanos".to_string(), u64::MAX.to_string()]);
                v
            },
            1,
            &["times.txt", "past u64 nanoseconds"],
        ),
        case(
            "ingest: backwards frame range",
            a![
                "ingest",
                "semantickitti",
                "x",
                "--frames",
                "5..2",
                "-o",
                "y"
            ],
            2,
            &["--frames"],
        ),
        // info
        case(
            "info: bad header magic",
            a!["info", s(&bad_magic)],
            1,
            &["bad-magic.mcap", "magic"],
        ),
        case(
            "info: bad summary CRC",
            a!["info", s(&bad_crc)],
            1,
            &["bad-crc.mcap", "CRC"],
        ),
        case(
            "info: metadata record declares 2^60 bytes",
            a!["info", s(&lying_metadata)],
            1,
            &["lying-metadata.mcap"],
        ),
        case(
            "info: a FIFO",
            a!["info", s(&fifo)],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "info: a directory",
            a!["info", s(d)],
            1,
            &["not a regular file"],
        ),
        // info --check: each problem named with its record and byte
        case(
            "info --check: bad header magic",
            a!["info", "--check", s(&bad_magic)],
            1,
            &["error: ", "bad-magic.mcap: file at byte 0: no MCAP magic"],
        ),
        case(
            "info --check: bad summary CRC",
            a!["info", "--check", s(&bad_crc)],
            1,
            &["bad-crc.mcap: footer at byte", "summary CRC mismatch"],
        ),
        case(
            "info --check: a flipped byte in a chunk's compressed data",
            a!["info", "--check", s(&flipped)],
            1,
            &[
                "flipped-chunk.mcap: chunk at byte",
                &format!(
                    "chunk at byte {}",
                    summary.chunk_indexes[0].chunk_start_offset
                ),
            ],
        ),
        case(
            "info --check: a chunk that declares 2^60 bytes",
            a!["info", "--check", s(&lying_chunk)],
            1,
            &[
                "lying-chunk.mcap: chunk at byte",
                "past the end of the file",
            ],
        ),
        case(
            "info --check: a metadata record that declares 2^60 bytes",
            a!["info", "--check", s(&lying_metadata)],
            1,
            &[
                "lying-metadata.mcap: metadata at byte",
                "past the end of the file",
            ],
        ),
        case(
            "info --check: a file cut in half",
            a!["info", "--check", s(&truncated)],
            1,
            &["truncated.mcap: ", "truncated?"],
        ),
        case(
            "info --check: 64 MiB of zeros after the magic",
            a!["info", "--check", s(&zeros)],
            1,
            &["zeros.mcap: record at byte 8", "opcode 0x00"],
        ),
        case(
            "info --check: a FIFO",
            a!["info", "--check", s(&fifo)],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "info --messages: a flipped byte in a chunk",
            a!["info", "--messages", s(&flipped)],
            1,
            &["flipped-chunk.mcap", "not a readable MCAP file"],
        ),
        case(
            "info --messages: a file cut in half",
            a!["info", "--messages", s(&truncated)],
            1,
            &["truncated.mcap"],
        ),
        case(
            "info --messages with --json",
            a!["info", "--messages", "--json", s(&inp.map)],
            2,
            &["--messages", "--json"],
        ),
        case(
            "info --check with --json",
            a!["info", "--check", "--json", s(&inp.map)],
            2,
            &["--check", "--json"],
        ),
        case(
            "ingest: --zstd-level 100",
            a![
                "ingest",
                "semantickitti",
                s(&fixtures().join("semantickitti-sim")),
                "--sequence",
                "00",
                "--zstd-level",
                "100",
                "-o",
                &o_
            ],
            2,
            &["--zstd-level", "1..=22"],
        ),
        // map
        case(
            "map: --min-scans 0",
            a!["map", &sim, &o_, "--min-scans", "0"],
            2,
            &["--min-scans", "0"],
        ),
        case(
            "map: --max-map-message-points 0",
            a!["map", &sim, &o_, "--max-map-message-points", "0"],
            2,
            &["--max-map-message-points", "1..=113025455"],
        ),
        case(
            "map: --max-map-message-points past a protobuf bytes field",
            a!["map", &sim, &o_, "--max-map-message-points", "200000000"],
            2,
            &["--max-map-message-points", "1..=113025455"],
        ),
        case(
            "map: two scans with the same timestamp",
            a!["map", s(&repeated), &o_],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "complete: two scans with the same timestamp",
            a!["complete", s(&repeated), &o_, "--steps", "1"],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "complete --accumulate: two scans with the same timestamp",
            a![
                "complete",
                s(&repeated),
                &o_,
                "--steps",
                "1",
                "--accumulate"
            ],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "eval: two scans with the same timestamp",
            a![
                "eval",
                s(&repeated),
                "--prediction",
                "/velodyne/points",
                "--ground-truth",
                "/tf"
            ],
            1,
            &["same timestamp"],
        ),
        case(
            "map: --radius inf",
            a!["map", &sim, &o_, "--radius", "inf"],
            2,
            &["--radius", "not finite"],
        ),
        case(
            "map: --voxel-size 0",
            a!["map", &sim, &o_, "--voxel-size", "0"],
            2,
            &["--voxel-size", "above 0"],
        ),
        case(
            "map: --cell-size NaN",
            a!["map", &sim, &o_, "--cell-size", "NaN"],
            2,
            &["--cell-size"],
        ),
        case(
            "map: --min-z above --max-z",
            a!["map", &sim, &o_, "--min-z", "2", "--max-z", "1"],
            1,
            &["--max-z", "--min-z"],
        ),
        case(
            "map: output is the input",
            a!["map", s(&own_map), s(&own_map)],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "map: run on its own output",
            a!["map", &map, &o_],
            1,
            &["map.mcap", "already has a /", "this stage's output"],
        ),
        case(
            "map: chunk declares 2^60 bytes",
            a!["map", s(&lying_chunk), &o_],
            1,
            &["lying-chunk.mcap"],
        ),
        case(
            "map: magic and 64 MiB of zeros",
            a!["map", s(&zeros), &o_],
            1,
            &["zeros.mcap", "opcode 0x00"],
        ),
        case(
            "map: NaN point",
            a!["map", s(&nan_points), &o_],
            1,
            &["/velodyne/points message 0", "point 0"],
        ),
        case(
            "map: NaN transform",
            a!["map", s(&nan_tf), &o_],
            1,
            &["/tf", "not a pose"],
        ),
        case(
            "map: a FIFO",
            a!["map", s(&fifo), &o_],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "map: output is /dev/full",
            a!["map", &sim, "/dev/full"],
            1,
            &["/dev/full", "not a regular file"],
        ),
        // ROS 2 logs
        case(
            "map: truncated PointCloud2 CDR",
            a!["map", s(&ros2_truncated), &o_, "--topic", "/points"],
            1,
            &["/points message 0", "CDR"],
        ),
        case(
            "map: PointCloud2 point_step 0",
            a!["map", s(&ros2_step0), &o_, "--topic", "/points"],
            1,
            &["/points message 0", "point_step is 0"],
        ),
        case(
            "map: PointCloud2 field past point_step",
            a!["map", s(&ros2_field), &o_, "--topic", "/points"],
            1,
            &[
                "/points message 0",
                "field z",
                "does not fit in point_step 12",
            ],
        ),
        case(
            "map: no tf2 transform reaches the cloud's frame",
            a!["map", s(&ros2_no_tf), &o_, "--topic", "/points"],
            1,
            &["/points message 0", "\"velodyne\"", "--world-frame"],
        ),
        case(
            "map: --world-frame not in the tree",
            a![
                "map",
                s(&ros2_good),
                &o_,
                "--topic",
                "/points",
                "--world-frame",
                "odom"
            ],
            1,
            &["--world-frame \"odom\"", "map → base_link → velodyne"],
        ),
        case(
            "complete: truncated PointCloud2 CDR",
            a![
                "complete",
                s(&ros2_truncated),
                &o_,
                "--topic",
                "/points",
                "--steps",
                "1"
            ],
            1,
            &["/points message 0", "CDR"],
        ),
        case(
            "complete --accumulate: no tf2 transform reaches the cloud's frame",
            a![
                "complete",
                s(&ros2_no_tf),
                &o_,
                "--topic",
                "/points",
                "--steps",
                "1",
                "--accumulate"
            ],
            1,
            &["/points message 0", "\"velodyne\""],
        ),
        case(
            "eval: truncated PointCloud2 CDR",
            a![
                "eval",
                s(&ros2_truncated),
                "--prediction",
                "/points",
                "--ground-truth",
                "/points2"
            ],
            1,
            &["/points message 0", "CDR"],
        ),
        // complete
        case(
            "complete: output is the input",
            a!["complete", s(&own_map), s(&own_map), "--steps", "1"],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "complete: --limit 0",
            a!["complete", &map, &o_, "--limit", "0"],
            2,
            &["--limit", "must be at least 1"],
        ),
        case(
            "complete: run on its own output",
            a!["complete", s(&completed), &o_, "--steps", "1"],
            1,
            &["completed.mcap", "already has a /completion/points"],
        ),
        case(
            "complete: --no-diffusion with --steps",
            a!["complete", &map, &o_, "--no-diffusion", "--steps", "2"],
            2,
            &["--no-diffusion", "--steps"],
        ),
        case(
            "complete: --no-diffusion with --model",
            a![
                "complete",
                &map,
                &o_,
                "--no-diffusion",
                "--model",
                "/dev/zero"
            ],
            2,
            &["--no-diffusion", "--model"],
        ),
        case(
            "complete: --fill-distance 0",
            a!["complete", &map, &o_, "--fill-distance", "0"],
            2,
            &["--fill-distance", "above 0"],
        ),
        case(
            "complete: --fill-distance NaN",
            a!["complete", &map, &o_, "--fill-distance", "NaN"],
            2,
            &["--fill-distance", "not finite"],
        ),
        case(
            "eval: --unseen-distance 0",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--unseen-distance",
                "0"
            ],
            2,
            &["--unseen-distance", "above 0"],
        ),
        case(
            "eval: --unseen-distance 1e9",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--unseen-distance",
                "1e9"
            ],
            2,
            &["--unseen-distance", "at most 50"],
        ),
        case(
            "eval: --scan-topic the file does not have",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--scan-topic",
                "/lidar_top",
                "--write",
                &o_
            ],
            1,
            &["--scan-topic /lidar_top", "no such topic"],
        ),
        case(
            "eval: the same --prediction twice",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points,/velodyne/points"
            ],
            1,
            &["--prediction /velodyne/points", "twice"],
        ),
        case(
            "map: --leave-one-out on a file without scans",
            a!["map", &sim, &o_, "--leave-one-out", "--topic", "/nothing"],
            1,
            &["/nothing"],
        ),
        case(
            "complete: --cfg inf",
            a!["complete", &map, &o_, "--cfg", "inf"],
            2,
            &["--cfg", "not finite"],
        ),
        case(
            "complete: the model is /dev/zero",
            a!["complete", &map, &o_, "--model", "/dev/zero"],
            1,
            &["/dev/zero", "character device"],
        ),
        case(
            "complete: chunk declares 2^60 bytes",
            a!["complete", s(&lying_chunk), &o_, "--steps", "1"],
            1,
            &["lying-chunk.mcap"],
        ),
        case(
            "complete: NaN point",
            a!["complete", s(&nan_points), &o_, "--steps", "1"],
            1,
            &["point 0"],
        ),
        // eval
        case(
            "eval: the same topic on both sides",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--ground-truth",
                "/velodyne/points"
            ],
            1,
            &["both /velodyne/points"],
        ),
        case(
            "eval: --write onto its input",
            a![
                "eval",
                s(&own_map),
                "--prediction",
                "/velodyne/points",
                "--write",
                s(&own_map)
            ],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "eval: --csv /dev/null",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--csv",
                "/dev/null"
            ],
            1,
            &["/dev/null", "not a regular file"],
        ),
        case(
            "eval: chunk declares 2^60 bytes",
            a!["eval", s(&lying_chunk), "--prediction", "/velodyne/points"],
            1,
            &["lying-chunk.mcap"],
        ),
        // metrics
        case(
            "metrics: 2 GiB .bin",
            a!["metrics", s(&big_bin), &good_bin],
            1,
            &["big.bin", "more than any scan"],
        ),
        case(
            "metrics: size not a multiple of 16",
            a!["metrics", s(&odd_bin), &good_bin],
            1,
            &["odd.bin", "multiple of 16"],
        ),
        case(
            "metrics: NaN in the prediction",
            a!["metrics", s(&nan_bin), &good_bin],
            1,
            &["nan.bin", "non-finite"],
        ),
        case(
            "metrics: a link to /dev/zero",
            a!["metrics", &good_bin, s(&zero_bin)],
            1,
            &["zero.bin", "character device"],
        ),
        case(
            "metrics: a FIFO",
            a!["metrics", s(&fifo_bin), &good_bin],
            1,
            &["fifo.bin", "FIFO"],
        ),
        // simulate
        case(
            "simulate: --dense-truth-spacing 0",
            a![
                "simulate",
                &o("sim-a"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "0"
            ],
            2,
            &["--dense-truth-spacing"],
        ),
        case(
            "simulate: --dense-truth-spacing NaN",
            a![
                "simulate",
                &o("sim-b"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "NaN"
            ],
            2,
            &["--dense-truth-spacing"],
        ),
        case(
            "simulate: --dense-truth-spacing tiny",
            a![
                "simulate",
                &o("sim-c"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "1e-6"
            ],
            2,
            &["--dense-truth-spacing", "minimum"],
        ),
        // training commands
        case(
            "train: --lr inf",
            a!["train", &map, "-o", &o("t.safetensors"), "--lr", "inf"],
            2,
            &["--learning-rate", "not finite"],
        ),
        case(
            "train: a FIFO input",
            a![
                "train",
                s(&fifo),
                "-o",
                &o("t.safetensors"),
                "--preset",
                "tiny"
            ],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "train: unknown preset",
            a!["train", &map, "-o", &o("t.safetensors"), "--preset", "huge"],
            2,
            &["--preset", "huge"],
        ),
        case(
            "distill: missing teacher",
            a![
                "distill",
                &map,
                "--teacher",
                &o("none.safetensors"),
                "-o",
                &o("s.safetensors")
            ],
            1,
            &["none"],
        ),
        case(
            "distill: --keypoint-fraction 2",
            a![
                "distill",
                &map,
                "--teacher",
                "x",
                "-o",
                &o("s.safetensors"),
                "--keypoint-fraction",
                "2"
            ],
            2,
            &["--keypoint-fraction"],
        ),
        case(
            "train-refiner: --offset-bound -1",
            a![
                "train-refiner",
                s(&completed),
                "-o",
                &o("r.safetensors"),
                "--offset-bound=-1"
            ],
            2,
            &["--offset-bound"],
        ),
        case(
            "plot-log: a FIFO",
            a!["plot-log", s(&fifo), "-o", &o("p.png")],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "bench eval: a link to /dev/zero",
            a!["bench", "eval", s(&zero_bin), &good_bin, "--runs", "1"],
            1,
            &["zero.bin", "character device"],
        ),
        // Every numeric flag has a range its parser enforces (issue 29): one value out of
        // range per newly ranged flag, each a usage error naming the flag and the range. The
        // values are ones that earlier builds ran quickly (or refused with exit 1).
        case(
            "map: --radius 2000",
            a!["map", &sim, &o_, "--radius", "2000"],
            2,
            &["--radius", "at most 1000"],
        ),
        case(
            "map: --voxel-size 1e-4",
            a!["map", &sim, &o_, "--voxel-size", "1e-4"],
            2,
            &["--voxel-size", "0.001 m minimum"],
        ),
        case(
            "map: --cell-size 1e-6",
            a!["map", &sim, &o_, "--cell-size", "1e-6"],
            2,
            &["--cell-size", "0.001 m minimum"],
        ),
        case(
            "simulate: --frames 0",
            a!["simulate", &o("sim-d"), "--frames", "0"],
            2,
            &["--frames", "1..=100000"],
        ),
        case(
            "simulate: --azimuth-steps 0",
            a![
                "simulate",
                &o("sim-e"),
                "--frames",
                "1",
                "--azimuth-steps",
                "0"
            ],
            2,
            &["--azimuth-steps", "1..=100000"],
        ),
        case(
            "bench eval: --runs 0",
            a!["bench", "eval", &good_bin, &good_bin, "--runs", "0"],
            2,
            &["--runs", "1..=1000"],
        ),
        case(
            "complete: --steps 0",
            a!["complete", &map, &o_, "--steps", "0"],
            2,
            &["--steps", "1..=100000"],
        ),
        case(
            "complete: --cfg 1e30",
            a![
                "complete",
                &map,
                &o_,
                "--cfg",
                "1e30",
                "--limit",
                "1",
                "--no-refine"
            ],
            2,
            &["--cfg", "between 0 and 20"],
        ),
        case(
            "complete: --accumulate --map-voxel-size 1e-4",
            a![
                "complete",
                &map,
                &o_,
                "--accumulate",
                "--map-voxel-size",
                "1e-4",
                "--limit",
                "1",
                "--no-refine"
            ],
            2,
            &["--map-voxel-size", "0.001 m minimum"],
        ),
        case(
            "distill: --curvature-k 2",
            a![
                "distill",
                &map,
                "--teacher",
                "x",
                "-o",
                &o("s.safetensors"),
                "--curvature-k",
                "2"
            ],
            2,
            &["--curvature-k", "3..=10000"],
        ),
        case(
            "distill: --max-keypoints 0",
            a![
                "distill",
                &map,
                "--teacher",
                "x",
                "-o",
                &o("s.safetensors"),
                "--max-keypoints",
                "0"
            ],
            2,
            &["--max-keypoints", "1..=100000"],
        ),
        case(
            "distill: --trace-every 0",
            a![
                "distill",
                &map,
                "--teacher",
                "x",
                "-o",
                &o("s.safetensors"),
                "--trace-every",
                "0"
            ],
            2,
            &["--trace-every", "must be at least 1"],
        ),
        case(
            "eval: --max-scans 0",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--max-scans",
                "0"
            ],
            2,
            &["--max-scans", "must be at least 1"],
        ),
        case(
            "eval: --emd-points 0",
            a![
                "eval",
                &map,
                "--prediction",
                "/velodyne/points",
                "--emd-points",
                "0"
            ],
            2,
            &["--emd-points", "1..=16384"],
        ),
        case(
            "metrics: --emd-points 0",
            a!["metrics", &good_bin, &good_bin, "--emd-points", "0"],
            2,
            &["--emd-points", "1..=16384"],
        ),
        case(
            "train: --steps 0",
            a![
                "train",
                &map,
                "-o",
                &o("t.safetensors"),
                "--preset",
                "tiny",
                "--steps",
                "0"
            ],
            2,
            &["--steps", "must be at least 1"],
        ),
        case(
            "train-refiner: --offset-bound 100",
            a![
                "train-refiner",
                s(&completed),
                "-o",
                &o("r.safetensors"),
                "--preset",
                "tiny",
                "--steps",
                "1",
                "--offset-bound",
                "100"
            ],
            2,
            &["--offset-bound", "at most 50"],
        ),
    ];
    let cases: Vec<Case> = cases.into_iter().map(|c| c.leaves(&out, &[])).collect();
    assert!(cases.len() >= 40, "{} cases", cases.len());

    let mut failures = Vec::new();
    let mut worst = (0.0f64, "");
    for c in &cases {
        let r = run_measured(&c.args, Duration::from_secs(60));
        let mut problems = Vec::new();
        if r.code != Some(c.code) {
            problems.push(format!(
                "exit {:?} (signal {:?}), expected {}",
                r.code, r.signal, c.code
            ));
        }
        for want in &c.says {
            if !r.stderr.contains(want.as_str()) {
                problems.push(format!("stderr lacks {want:?}"));
            }
        }
        if r.stderr.contains("panicked") || r.stderr.contains("RUST_BACKTRACE") {
            problems.push("panic text".into());
        }
        if r.rss_mib > MAX_RSS_MIB {
            problems.push(format!("peak RSS {:.0} MiB", r.rss_mib));
        }
        for (dir, left) in &c.clean {
            let names = names_in(dir);
            if &names != left {
                problems.push(format!("left {names:?} in {}", dir.display()));
                for n in names {
                    let _ = std::fs::remove_dir_all(dir.join(&n));
                    let _ = std::fs::remove_file(dir.join(&n));
                }
            }
        }
        if r.rss_mib > worst.0 {
            worst = (r.rss_mib, c.name);
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {}\n  args {:?}\n  stderr: {}\n  stdout: {}",
                c.name,
                problems.join("; "),
                c.args,
                r.stderr.trim(),
                r.stdout.trim()
            ));
        }
        eprintln!("{:5.1} s {:6.1} MiB  {}", r.seconds, r.rss_mib, c.name);
    }
    eprintln!(
        "{} cases, worst peak RSS {:.1} MiB ({})",
        cases.len(),
        worst.0,
        worst.1
    );
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );

    // The inputs that were named as outputs are untouched.
    assert_eq!(std::fs::read(&own_poses_file).unwrap(), poses_before);
    assert_eq!(std::fs::read(&own_map).unwrap(), own_map_before);
}

#[test]
fn stdout_errors_exit_0_on_a_closed_pipe_and_1_on_a_full_disk() {
    let (_tmp, inp) = prepare();
    // A reader that closes the pipe after 10 bytes.
    let mut child = Command::new(bin())
        .args(["info", "--json", s(&inp.map)])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 10];
    child
        .stdout
        .as_mut()
        .unwrap()
        .read_exact(&mut first)
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));

    for args in [
        vec!["info", s(&inp.map)],
        vec!["info", "--json", s(&inp.map)],
        vec!["info", "--messages", s(&inp.map)],
        vec!["info", "--check", s(&inp.map)],
        vec![
            "eval",
            s(&inp.map),
            "--prediction",
            "/velodyne/points",
            "--json",
        ],
    ] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let out = Command::new(bin())
            .args(&args)
            .stdout(full)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains("standard output") && !err.contains("panicked"),
            "{err}"
        );
    }
}

#[test]
fn files_without_a_summary_section_are_read_in_one_pass() {
    let (_tmp, inp) = prepare();
    // Rewrite the ingested file unindexed: no summary, no statistics.
    let unindexed = inp.dir.join("unindexed.mcap");
    {
        let bytes = std::fs::read(&inp.sim).unwrap();
        let mut w = mcap::WriteOptions::new()
            .emit_summary_records(false)
            .emit_summary_offsets(false)
            .emit_statistics(false)
            .use_chunks(false)
            .create(std::io::BufWriter::new(
                std::fs::File::create(&unindexed).unwrap(),
            ))
            .unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            w.write(&m.unwrap()).unwrap();
        }
        w.finish().unwrap();
    }
    assert!(summary_of_opt(&unindexed).is_none_or(|s| s.stats.is_none()));
    let text = run_ok(&["info", s(&unindexed)]);
    assert!(text.contains("read from the data section"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--json", s(&unindexed)])).unwrap();
    let indexed: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--json", s(&inp.sim)])).unwrap();
    assert_eq!(json["messages"], indexed["messages"]);
    assert_eq!(json["indexed"], false);
    // The stages stream it all the same.
    let map = inp.dir.join("unindexed-map.mcap");
    run_ok(&["map", s(&unindexed), s(&map)]);
    assert!(map.is_file());
}

fn summary_of_opt(path: &Path) -> Option<mcap::Summary> {
    let bytes = std::fs::read(path).unwrap();
    mcap::Summary::read(&bytes).ok().flatten()
}

#[test]
fn killing_a_stage_leaves_the_destination_untouched_and_a_rerun_succeeds() {
    let (_tmp, inp) = prepare();
    let out_dir = inp.dir.join("kill");
    std::fs::create_dir_all(&out_dir).unwrap();
    for (stage, args) in [
        (
            "complete",
            vec![
                "complete",
                s(&inp.map),
                "DEST",
                "--steps",
                "8",
                "--no-refine",
            ],
        ),
        ("map", vec!["map", s(&inp.sim), "DEST"]),
    ] {
        let dest = out_dir.join(format!("{stage}.mcap"));
        std::fs::write(&dest, b"the old file").unwrap();
        let args: Vec<&str> = args
            .iter()
            .map(|a| if *a == "DEST" { s(&dest) } else { a })
            .collect();
        let mut child = Command::new(bin())
            .args(&args)
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill it once its temporary output exists (it is writing).
        let start = Instant::now();
        while !names_in(&out_dir).iter().any(|n| n.contains(".partial")) {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "{stage}: no temp file appeared"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(
            std::fs::read(&dest).unwrap(),
            b"the old file",
            "{stage}: destination replaced"
        );
        // A new destination does not appear either, and the leftover does not block a rerun.
        let fresh = out_dir.join(format!("{stage}-fresh.mcap"));
        assert!(!fresh.exists());
        let rerun: Vec<&str> = args
            .iter()
            .map(|a| if *a == s(&dest) { s(&fresh) } else { a })
            .collect();
        run_ok(&rerun);
        let rerun_dest: Vec<&str> = args.to_vec();
        run_ok(&rerun_dest);
        assert_ne!(std::fs::read(&dest).unwrap(), b"the old file");
    }
}

#[test]
fn eval_after_a_limited_complete_reports_the_uncompleted_scans_in_one_line() {
    let (_tmp, inp) = prepare();
    let completed = inp.dir.join("limited.mcap");
    run_ok(&[
        "complete",
        s(&inp.map),
        s(&completed),
        "--steps",
        "1",
        "--limit",
        "2",
        "--no-refine",
    ]);
    for extra in [vec![], vec!["--max-scans", "2"], vec!["--max-frames", "2"]] {
        let mut args = vec!["eval", s(&completed)];
        args.extend(&extra);
        let text = run_ok(&args);
        assert!(
            !text.lines().any(|l| l.starts_with("skipped ")),
            "{extra:?}: no scan is listed as skipped: {text}"
        );
        let mut json_args = args.clone();
        json_args.push("--json");
        let json: serde_json::Value = serde_json::from_str(&run_ok(&json_args)).unwrap();
        assert_eq!(json["summary"]["frames"], 2, "{extra:?}");
        assert_eq!(json["summary"]["skipped"], 0, "{extra:?}");
        // Without a limit the two scans the fixture has beyond the completed ones are counted
        // once; with --max-scans 2 they were never asked for.
        let expected = if extra.is_empty() { 2 } else { 0 };
        assert_eq!(json["summary"]["no_prediction"], expected, "{extra:?}");
    }
}

/// Inputs the fuzzer found (`fuzz/`): records of a few hundred bytes declaring a 4 GiB string,
/// which `mcap`'s parser reserved up front (under a 1.5 GB address-space limit the build before
/// the fix aborted, status 134), and an attachment that ends before its CRC, on which the
/// parser panicked (status 101). Now each is an error naming the record.
#[test]
fn fuzzer_findings_are_errors_not_aborts() {
    let tmp = crate::util::tempdir();
    let dir = tmp.path();
    for name in [
        "mcap_summary-4gib-string.mcap",
        "mcap_stream-4gib-string.mcap",
    ] {
        let input = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fuzz_regressions")
            .join(name);
        for command in ["info", "map"] {
            let output = dir.join("out.mcap");
            let script = format!(
                "ulimit -v 1500000; exec {} {command} {} {}",
                bin(),
                s(&input),
                if command == "map" { s(&output) } else { "" }
            );
            let out = Command::new("bash")
                .arg("-c")
                .arg(&script)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{name} {command}: {err}");
            assert!(
                err.contains(name) && err.contains("runs past the record"),
                "{err}"
            );
            assert!(!output.exists());
        }
    }
}
