//! `tf2_msgs/msg/TFMessage` and the transform tree of a ROS 2 log.
//!
//! ROS publishes each edge of the tree on its own clock (`map → base_link` from odometry at
//! 50–100 Hz, `base_link → velodyne` once on `/tf_static`), none of them at the cloud's stamp.
//! A cloud's pose is the chain from the fixed frame down to its `header.frame_id`, each moving
//! edge interpolated at the cloud's stamp (linear in translation, slerp in rotation), as tf2's
//! `lookupTransform` does. The tree is read in one pass before the clouds: transforms are tens
//! of bytes each, so an hour of 100 Hz odometry is a few tens of MB.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::{Header, TF_MESSAGE_SCHEMA, TF_STATIC_TOPIC, from_cdr};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::mcap_io::transform::{DecodedTransform, checked_rigid};
use crate::mcap_io::{InputEvent, for_each_event};

/// The fixed frames tried, in order, when none is given: a world frame, then a map, then
/// odometry (REP 105).
pub const WORLD_FRAME_FALLBACKS: &[&str] = &["world", "map", "odom"];

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Xyzw {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Transform {
    translation: Xyz,
    rotation: Xyzw,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TransformStamped {
    header: Header,
    child_frame_id: String,
    transform: Transform,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TfMessage {
    transforms: Vec<TransformStamped>,
}

/// Decodes a TFMessage (with its CDR encapsulation) into its transforms, each checked to be a
/// pose.
pub fn decode_tf_message(bytes: &[u8], what: &str) -> Result<Vec<DecodedTransform>> {
    let msg: TfMessage = from_cdr(bytes, what)?;
    msg.transforms
        .into_iter()
        .map(|t| {
            let (v, q) = (t.transform.translation, t.transform.rotation);
            let parent_from_child = checked_rigid(
                [v.x, v.y, v.z],
                [q.x, q.y, q.z, q.w],
                &t.header.frame_id,
                &t.child_frame_id,
                what,
            )?;
            Ok(DecodedTransform {
                timestamp_nanos: t.header.stamp.nanos(what)?,
                parent: t.header.frame_id,
                child: t.child_frame_id,
                parent_from_child,
            })
        })
        .collect()
}

/// Encodes transforms as a TFMessage (little-endian CDR), for tests and fixtures.
pub fn encode_tf_message(transforms: &[DecodedTransform]) -> Result<Vec<u8>> {
    let transforms = transforms
        .iter()
        .map(|t| {
            let v = t.parent_from_child.translation();
            let q = t.parent_from_child.rotation();
            TransformStamped {
                header: Header {
                    stamp: super::Time::from_nanos(t.timestamp_nanos),
                    frame_id: t.parent.clone(),
                },
                child_frame_id: t.child.clone(),
                transform: Transform {
                    translation: Xyz {
                        x: v.x,
                        y: v.y,
                        z: v.z,
                    },
                    rotation: Xyzw {
                        x: q.i,
                        y: q.j,
                        z: q.k,
                        w: q.w,
                    },
                },
            }
        })
        .collect();
    super::to_cdr(&TfMessage { transforms })
}

/// One edge `parent → child` of the tree: a single pose if static, else poses by stamp.
#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    is_static: bool,
    samples: Vec<(u64, Vector3<f64>, UnitQuaternion<f64>)>,
}

/// Every transform of a log, by child frame.
#[derive(Debug, Clone, Default)]
pub struct TfTree {
    edges: HashMap<String, Edge>,
    sorted: bool,
}

/// Links a chain may have before it is called a cycle.
const MAX_DEPTH: usize = 64;

impl TfTree {
    /// Reads every `tf2_msgs/msg/TFMessage` of `input` (any topic; those on `/tf_static` are
    /// static). `None` if it has none.
    pub fn read(input: &Path) -> Result<Option<Self>> {
        let mut tree = Self::default();
        let mut seen = HashMap::<String, u64>::new();
        let mut any = false;
        for_each_event(input, |event| {
            let InputEvent::Message { channel, data, .. } = &event else {
                return Ok(());
            };
            if channel.schema_name() != TF_MESSAGE_SCHEMA {
                return Ok(());
            }
            any = true;
            let index = seen.entry(channel.topic.clone()).or_default();
            let what = format!("{} message {index}", channel.topic);
            *index += 1;
            let is_static = channel.topic == TF_STATIC_TOPIC;
            for tf in decode_tf_message(data, &what)? {
                tree.insert(tf, is_static, &what)?;
            }
            Ok(())
        })?;
        tree.sort();
        Ok(any.then_some(tree))
    }

    /// Adds a transform. A frame has one parent: a second one is an error (tf2 would silently
    /// re-parent it, and poses would jump).
    pub fn insert(&mut self, tf: DecodedTransform, is_static: bool, what: &str) -> Result<()> {
        if tf.parent == tf.child || tf.child.is_empty() {
            return Err(Error::invalid(format!(
                "{what}: transform {:?} → {:?} does not link two frames",
                tf.parent, tf.child
            )));
        }
        let t = tf.parent_from_child.translation();
        let q = tf.parent_from_child.rotation();
        let edge = self.edges.entry(tf.child.clone()).or_insert_with(|| Edge {
            parent: tf.parent.clone(),
            is_static,
            samples: Vec::new(),
        });
        if edge.parent != tf.parent {
            return Err(Error::invalid(format!(
                "{what}: frame {:?} has two parents, {:?} and {:?}",
                tf.child, edge.parent, tf.parent
            )));
        }
        if is_static {
            // A static transform republished replaces the old one (latched topics repeat).
            edge.is_static = true;
            edge.samples.clear();
        }
        edge.samples.push((tf.timestamp_nanos, t, q));
        self.sorted = false;
        Ok(())
    }

    /// Orders each edge's poses by stamp; [`Self::read`] does this, a tree built by
    /// [`Self::insert`] needs it before [`Self::lookup`].
    pub fn sort(&mut self) {
        for edge in self.edges.values_mut() {
            edge.samples.sort_by_key(|s| s.0);
            edge.samples.dedup_by_key(|s| s.0);
        }
        self.sorted = true;
    }

    /// The fixed frame for clouds in `frame`: `requested` if given, else the first of
    /// [`WORLD_FRAME_FALLBACKS`] that is an ancestor of `frame`.
    pub fn world_frame(&self, requested: Option<&str>, frame: &str) -> Result<String> {
        let ancestors = self.ancestors(frame);
        if let Some(world) = requested {
            if ancestors.iter().any(|a| a == world) {
                return Ok(world.to_string());
            }
            return Err(Error::invalid(format!(
                "--world-frame {world:?} is not above {frame:?} in the transform tree ({})",
                chain_text(frame, &ancestors)
            )));
        }
        WORLD_FRAME_FALLBACKS
            .iter()
            .find(|w| ancestors.iter().any(|a| a == *w))
            .map(|w| w.to_string())
            .ok_or_else(|| {
                Error::invalid(format!(
                    "no world, map or odom frame above {frame:?} in the transform tree ({}); name the fixed frame with --world-frame",
                    chain_text(frame, &ancestors)
                ))
            })
    }

    /// Frames above `frame`, nearest first.
    fn ancestors(&self, frame: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut at = frame;
        while let Some(edge) = self.edges.get(at) {
            if out.len() >= MAX_DEPTH || out.iter().any(|a| a == &edge.parent) {
                break;
            }
            out.push(edge.parent.clone());
            at = &edge.parent;
        }
        out
    }

    /// `world_from_frame` at `stamp`: the chain of edges from `frame` up to `world`, each moving
    /// edge interpolated at `stamp`. An error says which link is missing or out of time.
    pub fn lookup(&self, world: &str, frame: &str, stamp: u64) -> Result<Pose> {
        debug_assert!(self.sorted, "TfTree::lookup before sort");
        let mut pose = Pose::identity();
        let mut at = frame.to_string();
        for _ in 0..MAX_DEPTH {
            if at == world {
                return Ok(pose);
            }
            let Some(edge) = self.edges.get(&at) else {
                return Err(Error::invalid(format!(
                    "no transform from {world:?} to {frame:?}: the tree has no parent of {at:?} ({})",
                    chain_text(frame, &self.ancestors(frame))
                )));
            };
            let parent_from_at = edge.at(stamp).map_err(|m| {
                Error::invalid(format!(
                    "no {} → {at} transform at {stamp} ns: {m}",
                    edge.parent
                ))
            })?;
            pose = parent_from_at.compose(&pose);
            at = edge.parent.clone();
        }
        Err(Error::invalid(format!(
            "the transform tree above {frame:?} has a cycle"
        )))
    }
}

impl Edge {
    fn at(&self, stamp: u64) -> std::result::Result<Pose, String> {
        let pose = |t: Vector3<f64>, q: UnitQuaternion<f64>| Pose::from_translation_rotation(t, q);
        if self.is_static {
            let (_, t, q) = self.samples[0];
            return Ok(pose(t, q));
        }
        let i = self.samples.partition_point(|s| s.0 < stamp);
        if let Some(&(s, t, q)) = self.samples.get(i)
            && s == stamp
        {
            return Ok(pose(t, q));
        }
        let (first, last) = (self.samples[0].0, self.samples[self.samples.len() - 1].0);
        if i == 0 || i == self.samples.len() {
            return Err(format!(
                "it is known only from {first} to {last} ns, and tf does not extrapolate"
            ));
        }
        let (s0, t0, q0) = self.samples[i - 1];
        let (s1, t1, q1) = self.samples[i];
        let a = (stamp - s0) as f64 / (s1 - s0) as f64;
        Ok(pose(t0.lerp(&t1, a), q0.slerp(&q1, a)))
    }
}

fn chain_text(frame: &str, ancestors: &[String]) -> String {
    let mut text = frame.to_string();
    for a in ancestors {
        text = format!("{a} → {text}");
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(parent: &str, child: &str, stamp: u64, x: f64, yaw: f64) -> DecodedTransform {
        DecodedTransform {
            parent: parent.into(),
            child: child.into(),
            timestamp_nanos: stamp,
            parent_from_child: Pose::from_translation_rotation(
                Vector3::new(x, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ),
        }
    }

    fn tree() -> TfTree {
        let mut tree = TfTree::default();
        tree.insert(tf("base_link", "velodyne", 0, 1.0, 0.0), true, "s")
            .unwrap();
        for (stamp, x, yaw) in [(300, 30.0, 0.3), (100, 10.0, 0.1), (200, 20.0, 0.2)] {
            tree.insert(tf("map", "base_link", stamp, x, yaw), false, "d")
                .unwrap();
        }
        tree.sort();
        tree
    }

    #[test]
    fn chains_and_interpolates_moving_edges() {
        let tree = tree();
        let exact = tree.lookup("map", "velodyne", 200).unwrap();
        let expected = tf("map", "base_link", 0, 20.0, 0.2)
            .parent_from_child
            .compose(&tf("", "", 0, 1.0, 0.0).parent_from_child);
        assert!((exact.matrix - expected.matrix).abs().max() < 1e-12);
        let half = tree.lookup("map", "base_link", 150).unwrap();
        assert!((half.translation().x - 15.0).abs() < 1e-12);
        assert!((half.rotation().euler_angles().2 - 0.15).abs() < 1e-9);
        assert_eq!(
            tree.lookup("velodyne", "velodyne", 7).unwrap(),
            Pose::identity()
        );
    }

    #[test]
    fn names_the_missing_link_and_refuses_to_extrapolate() {
        let tree = tree();
        let e = tree.lookup("map", "velodyne", 301).unwrap_err().to_string();
        assert!(
            e.contains("map → base_link") && e.contains("from 100 to 300"),
            "{e}"
        );
        let e = tree
            .lookup("odom", "velodyne", 150)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no parent of \"map\"") && e.contains("map → base_link → velodyne"),
            "{e}"
        );
        let e = tree.lookup("map", "camera", 150).unwrap_err().to_string();
        assert!(e.contains("\"camera\""), "{e}");
        let mut t = tree.clone();
        let e = t.insert(tf("odom", "base_link", 5, 0.0, 0.0), false, "/tf message 9");
        assert!(e.unwrap_err().to_string().contains("two parents"));
    }

    #[test]
    fn world_frame_falls_back_from_world_to_map_to_odom() {
        let tree = tree();
        assert_eq!(tree.world_frame(None, "velodyne").unwrap(), "map");
        assert_eq!(
            tree.world_frame(Some("base_link"), "velodyne").unwrap(),
            "base_link"
        );
        let e = tree
            .world_frame(Some("world"), "velodyne")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--world-frame") && e.contains("map → base_link → velodyne"),
            "{e}"
        );
        assert!(tree.world_frame(None, "camera").is_err());
    }

    #[test]
    fn tf_messages_round_trip() {
        let transforms = vec![
            tf("map", "base_link", 5, 2.0, 0.5),
            tf("base_link", "velodyne", 5, 1.0, 0.0),
        ];
        let bytes = encode_tf_message(&transforms).unwrap();
        let back = decode_tf_message(&bytes, "m").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            (back[0].parent.as_str(), back[0].child.as_str()),
            ("map", "base_link")
        );
        assert!(
            (back[0].parent_from_child.matrix - transforms[0].parent_from_child.matrix)
                .abs()
                .max()
                < 1e-12
        );
        let e = decode_tf_message(&bytes[..bytes.len() - 3], "/tf message 2").unwrap_err();
        assert!(e.to_string().contains("/tf message 2"));
    }
}
