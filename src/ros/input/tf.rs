//! The TF buffer: what `/tf` and `/tf_static` told us, and transforms looked up through the frame
//! tree at a stamp. Pure: the node feeds it messages and asks it questions.
//!
//! The tree, the history and the arithmetic are the `transforms` crate's [`Registry`]: dynamic
//! transforms kept for the buffer duration (counted back from each edge's newest stamp, as tf2's
//! time cache does), static ones for ever; a lookup walks from the source frame up to the common
//! ancestor and down to the target, interpolating each dynamic edge between its two nearest stamps
//! (linearly for the translation, slerp for the rotation), with no extrapolation. This module adds
//! what tf2 users expect on top: stamps as `builtin_interfaces/Time`, frame ids without a leading
//! slash, quaternions normalised within tf2's tolerance, stamp zero meaning "the latest", errors
//! that name what is missing, and whether waiting can help.

use nalgebra::{Quaternion as NQuaternion, UnitQuaternion, Vector3 as NVector3};
use transforms::errors::{RegistryError, TimeError};
use transforms::geometry::{
    Quaternion as TfQuaternion, Transform as TfTransform, Vector3 as TfVector3,
};
use transforms::time::{Stamp, TimePoint};
use transforms::Registry;

use crate::geometry::RigidTransform;
use crate::ros::msgs::{TFMessage, Time, TransformStamped};

/// tf2 rejects a rotation whose squared norm is further than this from 1
/// (`QUATERNION_NORMALIZATION_TOLERANCE`); nearer ones are normalised here.
const QUATERNION_TOLERANCE: f64 = 1e-2;

const NANOS_PER_SEC: i64 = 1_000_000_000;

impl TimePoint for Time {
    fn duration_since(self, earlier: Self) -> Result<std::time::Duration, TimeError> {
        let ns = self.as_nanos() - earlier.as_nanos();
        u64::try_from(ns)
            .map(std::time::Duration::from_nanos)
            .map_err(|_| TimeError::DurationUnderflow)
    }

    fn checked_sub(self, rhs: std::time::Duration) -> Result<Self, TimeError> {
        let rhs = i64::try_from(rhs.as_nanos()).map_err(|_| TimeError::DurationOverflow)?;
        let ns = self.as_nanos().checked_sub(rhs).ok_or(TimeError::DurationUnderflow)?;
        if ns.div_euclid(NANOS_PER_SEC) < i32::MIN as i64 {
            return Err(TimeError::DurationUnderflow);
        }
        Ok(Time::from_nanos(ns))
    }

    fn as_seconds_lossy(self) -> f64 {
        self.as_nanos() as f64 / NANOS_PER_SEC as f64
    }
}

/// The topic a TFMessage came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TfTopic {
    /// `/tf`: stamped transforms, kept for the buffer duration.
    Dynamic,
    /// `/tf_static`: transforms valid at every stamp, kept for ever (a newer one replaces it).
    Static,
}

/// A transform of a TFMessage that the buffer refused; the others of the message are kept.
#[derive(Debug, thiserror::Error)]
pub enum TfInsertError {
    #[error("transform {parent:?} -> {child:?}: a frame id is empty")]
    EmptyFrame { parent: String, child: String },
    #[error("transform {parent} -> {child}: stamp nanosec {nanosec} is not below 1e9")]
    BadStamp { parent: String, child: String, nanosec: u32 },
    #[error("transform {parent} -> {child} at {stamp}: rotation has squared norm {norm2}, not 1 within tf2's tolerance {QUATERNION_TOLERANCE}")]
    Denormalised { parent: String, child: String, stamp: Time, norm2: f64 },
    #[error("transform {parent} -> {child} at {stamp}: {source}")]
    Rejected {
        parent: String,
        child: String,
        stamp: Time,
        #[source]
        source: RegistryError<Time>,
    },
}

/// Why a lookup found no transform. Every message names both frames.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LookupError {
    #[error("no transform from {source_frame} to {target_frame}: frame {frame} has not been received on /tf or /tf_static")]
    UnknownFrame { target_frame: String, source_frame: String, frame: String },
    #[error(
        "no transform from {source_frame} to {target_frame}: no chain of transforms connects them"
    )]
    NoPath { target_frame: String, source_frame: String },
    #[error("no transform from {source_frame} to {target_frame} at {requested}: the transform to {frame} is known from {oldest} to {newest} only")]
    OutOfRange {
        target_frame: String,
        source_frame: String,
        frame: String,
        requested: Time,
        oldest: Time,
        newest: Time,
    },
    #[error("no transform from {source_frame} to {target_frame} at {requested}: the transform to {frame} holds no stamps any more")]
    NoData { target_frame: String, source_frame: String, frame: String, requested: Time },
    #[error("no transform from {source_frame} to {target_frame} at {requested}: {detail}")]
    Arithmetic { target_frame: String, source_frame: String, requested: Time, detail: String },
}

impl LookupError {
    /// Whether the same lookup may succeed once more transforms arrive: a frame or a link not
    /// received yet, or a stamp newer than the newest one. A stamp older than the buffered range
    /// never comes back.
    pub fn may_succeed_later(&self) -> bool {
        match self {
            LookupError::UnknownFrame { .. }
            | LookupError::NoPath { .. }
            | LookupError::NoData { .. } => true,
            LookupError::OutOfRange { requested, newest, .. } => requested > newest,
            LookupError::Arithmetic { .. } => false,
        }
    }
}

/// The buffer of `/tf` and `/tf_static`.
#[derive(Debug)]
pub struct TfBuffer {
    registry: Registry<Time>,
    duration: std::time::Duration,
    /// The accepted static transforms, kept to rebuild the tree without its dynamic edges.
    statics: Vec<TransformStamped>,
}

impl TfBuffer {
    /// A buffer keeping each dynamic edge's transforms for `duration` back from its newest stamp.
    pub fn new(duration: std::time::Duration) -> Self {
        Self { registry: Registry::with_max_age(duration), duration, statics: Vec::new() }
    }

    /// Forgets every dynamic transform and keeps the static ones: after a jump back in time (a
    /// looped bag, a restarted simulation) the old stamps belong to another timeline.
    pub fn clear_dynamic(&mut self) {
        self.registry = Registry::with_max_age(self.duration);
        for t in std::mem::take(&mut self.statics) {
            // accepted once, accepted again
            let _ = self.insert_one(&t, TfTopic::Static);
        }
    }

    /// Adds the transforms of one message; returns those refused, with why.
    pub fn insert(&mut self, msg: &TFMessage, topic: TfTopic) -> Vec<TfInsertError> {
        msg.transforms.iter().filter_map(|t| self.insert_one(t, topic).err()).collect()
    }

    fn insert_one(&mut self, t: &TransformStamped, topic: TfTopic) -> Result<(), TfInsertError> {
        let (parent, child) = (frame_name(&t.header.frame_id), frame_name(&t.child_frame_id));
        let names = || (parent.to_string(), child.to_string());
        if parent.is_empty() || child.is_empty() {
            let (parent, child) = names();
            return Err(TfInsertError::EmptyFrame { parent, child });
        }
        let stamp = t.header.stamp;
        if !stamp.is_normalised() {
            let (parent, child) = names();
            return Err(TfInsertError::BadStamp { parent, child, nanosec: stamp.nanosec });
        }
        let r = t.transform.rotation;
        let norm2 = r.x * r.x + r.y * r.y + r.z * r.z + r.w * r.w;
        if (norm2 - 1.0).abs() > QUATERNION_TOLERANCE {
            let (parent, child) = names();
            return Err(TfInsertError::Denormalised { parent, child, stamp, norm2 });
        }
        let n = norm2.sqrt();
        let rotation = TfQuaternion::from_wxyz(r.w / n, r.x / n, r.y / n, r.z / n);
        let v = t.transform.translation;
        let when = match topic {
            TfTopic::Dynamic => Stamp::At(stamp),
            TfTopic::Static => Stamp::Static,
        };
        let rejected = |source: RegistryError<Time>| {
            let (parent, child) = names();
            TfInsertError::Rejected { parent, child, stamp, source }
        };
        let transform =
            TfTransform::new(parent, child, TfVector3::new(v.x, v.y, v.z), rotation, when)
                .map_err(|e| rejected(e.into()))?;
        self.registry.add_transform(transform).map_err(rejected)?;
        if topic == TfTopic::Static {
            self.statics.retain(|s| frame_name(&s.child_frame_id) != child);
            self.statics.push(t.clone());
        }
        Ok(())
    }

    /// The transform taking coordinates in `source` to coordinates in `target` at `stamp`
    /// (tf2's `lookupTransform(target, source, stamp)`); stamp zero asks for the latest stamp every
    /// edge between the two frames knows, as in tf2.
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        stamp: Time,
    ) -> Result<RigidTransform, LookupError> {
        let (target, source) = (frame_name(target), frame_name(source));
        let stamp = if stamp == Time::default() {
            match self.registry.latest_common_time(target, source) {
                Ok(Stamp::At(latest)) => latest,
                Ok(Stamp::Static) => stamp,
                Err(e) => return Err(lookup_error(target, source, stamp, e)),
            }
        } else {
            Time::from_nanos(stamp.as_nanos())
        };
        let t = self
            .registry
            .get_transform(target, source, stamp)
            .map_err(|e| lookup_error(target, source, stamp, e))?;
        let (v, q) = (t.translation(), t.rotation());
        let rotation = UnitQuaternion::from_quaternion(NQuaternion::new(q.w, q.x, q.y, q.z))
            .to_rotation_matrix();
        Ok(RigidTransform { rotation, translation: NVector3::new(v.x, v.y, v.z) })
    }
}

/// tf2 ignores a leading slash of a frame id (`/base_link` is `base_link`).
fn frame_name(id: &str) -> &str {
    id.strip_prefix('/').unwrap_or(id)
}

fn lookup_error(
    target: &str,
    source: &str,
    requested: Time,
    e: RegistryError<Time>,
) -> LookupError {
    let (target_frame, source_frame) = (target.to_string(), source.to_string());
    match e {
        RegistryError::UnknownFrame(frame) => {
            LookupError::UnknownFrame { target_frame, source_frame, frame }
        }
        RegistryError::Disconnected { .. } => LookupError::NoPath { target_frame, source_frame },
        RegistryError::NotFoundAt { frame, covered, .. }
        | RegistryError::NoCommonTime { frame, covered, .. } => match covered {
            Some((oldest, newest)) => LookupError::OutOfRange {
                target_frame,
                source_frame,
                frame,
                requested,
                oldest,
                newest,
            },
            None => LookupError::NoData { target_frame, source_frame, frame, requested },
        },
        other => LookupError::Arithmetic {
            target_frame,
            source_frame,
            requested,
            detail: other.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::{Header, Quaternion, Transform, Vector3};
    use nalgebra::{Isometry3, Translation3};
    use std::time::Duration;

    fn iso(t: [f64; 3], axis_angle: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(NVector3::from(t)),
            UnitQuaternion::from_scaled_axis(NVector3::from(axis_angle)),
        )
    }

    fn stamped(parent: &str, child: &str, stamp: Time, pose: &Isometry3<f64>) -> TransformStamped {
        let (v, q) = (pose.translation.vector, pose.rotation);
        TransformStamped {
            header: Header { stamp, frame_id: parent.into() },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 { x: v.x, y: v.y, z: v.z },
                rotation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
            },
        }
    }

    fn message(transforms: Vec<TransformStamped>) -> TFMessage {
        TFMessage { transforms }
    }

    fn sec(s: f64) -> Time {
        Time::from_nanos((s * 1e9).round() as i64)
    }

    /// Largest difference of the images of a few points: compares the transforms, not their parts.
    fn max_error(got: &RigidTransform, want: &Isometry3<f64>) -> f64 {
        let points =
            [NVector3::zeros(), NVector3::x(), NVector3::y(), NVector3::new(0.3, -0.2, 0.5)];
        points
            .iter()
            .map(|p| {
                (got.rotation * p + got.translation
                    - want.transform_vector(p)
                    - want.translation.vector)
                    .norm()
            })
            .fold(0.0, f64::max)
    }

    fn buffer() -> TfBuffer {
        TfBuffer::new(Duration::from_secs(10))
    }

    #[test]
    fn a_chain_is_looked_up_through_the_common_ancestor() {
        // world -> base_link (moving) -> camera (static mount); world -> table (fixed)
        let world_base = iso([1.0, 2.0, 0.0], [0.0, 0.0, 0.7]);
        let base_camera = iso([0.1, 0.0, 0.5], [-1.2, 0.1, 0.3]);
        let world_table = iso([2.0, 1.0, 0.4], [0.0, 0.2, -0.5]);
        let mut tf = buffer();
        let t = sec(100.0);
        assert!(tf
            .insert(
                &message(vec![
                    stamped("world", "base_link", t, &world_base),
                    stamped("world", "table", t, &world_table)
                ]),
                TfTopic::Dynamic
            )
            .is_empty());
        assert!(tf
            .insert(
                &message(vec![stamped("base_link", "camera", t, &base_camera)]),
                TfTopic::Static
            )
            .is_empty());
        // up: camera to world
        assert!(
            max_error(&tf.lookup("world", "camera", t).unwrap(), &(world_base * base_camera))
                < 1e-12
        );
        // up and down: camera to table
        let want = world_table.inverse() * world_base * base_camera;
        assert!(max_error(&tf.lookup("table", "camera", t).unwrap(), &want) < 1e-12);
        // down: world to camera, and the identity
        assert!(
            max_error(
                &tf.lookup("camera", "world", t).unwrap(),
                &(world_base * base_camera).inverse()
            ) < 1e-12
        );
        assert!(
            max_error(&tf.lookup("camera", "camera", t).unwrap(), &Isometry3::identity()) < 1e-15
        );
    }

    #[test]
    fn dynamic_edges_are_interpolated_between_their_nearest_stamps() {
        let (a0, a1) =
            (iso([0.0, 0.0, 0.0], [0.0, 0.0, 0.2]), iso([1.0, -0.5, 0.2], [0.3, 0.0, 1.4]));
        let (b0, b1) =
            (iso([0.0, 0.1, 0.0], [0.0, 0.5, 0.0]), iso([0.2, 0.1, 0.0], [0.0, 0.9, 0.1]));
        let mut tf = buffer();
        // odom -> base at 10 s and 12 s (and a far one at 13 s), base -> arm at 10.5 s and 11.5 s
        let far = iso([9.0, 9.0, 9.0], [1.0, 1.0, 1.0]);
        tf.insert(
            &message(vec![
                stamped("odom", "base", sec(10.0), &a0),
                stamped("odom", "base", sec(13.0), &far),
            ]),
            TfTopic::Dynamic,
        );
        tf.insert(
            &message(vec![
                stamped("odom", "base", sec(12.0), &a1),
                stamped("base", "arm", sec(10.5), &b0),
                stamped("base", "arm", sec(11.5), &b1),
            ]),
            TfTopic::Dynamic,
        );
        let between = |p: &Isometry3<f64>, q: &Isometry3<f64>, s: f64| {
            let translation = p.translation.vector.lerp(&q.translation.vector, s);
            Isometry3::from_parts(Translation3::from(translation), p.rotation.slerp(&q.rotation, s))
        };
        // 11.25 s lies 0.625 of the way through a's samples (10 s, 12 s), 0.75 through b's (10.5 s, 11.5 s)
        let want = between(&a0, &a1, 0.625) * between(&b0, &b1, 0.75);
        assert!(max_error(&tf.lookup("odom", "arm", sec(11.25)).unwrap(), &want) < 1e-12);
        // exactly on a stamp: that sample
        assert!(max_error(&tf.lookup("odom", "base", sec(12.0)).unwrap(), &a1) < 1e-12);
    }

    #[test]
    fn static_edges_hold_at_every_stamp_and_are_replaced_by_newer_ones() {
        let mount = iso([0.0, 0.0, 1.0], [0.5, 0.0, 0.0]);
        let mut tf = buffer();
        tf.insert(&message(vec![stamped("base", "camera", sec(5.0), &mount)]), TfTopic::Static);
        for t in [sec(0.001), sec(5.0), sec(1e6)] {
            assert!(max_error(&tf.lookup("base", "camera", t).unwrap(), &mount) < 1e-12);
        }
        let moved = iso([0.0, 0.1, 1.0], [0.5, 0.0, 0.0]);
        tf.insert(&message(vec![stamped("base", "camera", sec(6.0), &moved)]), TfTopic::Static);
        assert!(max_error(&tf.lookup("base", "camera", sec(1.0)).unwrap(), &moved) < 1e-12);
        // stamp zero: static chains answer too
        assert!(
            max_error(&tf.lookup("camera", "base", Time::default()).unwrap(), &moved.inverse())
                < 1e-12
        );
    }

    #[test]
    fn stamp_zero_is_the_latest_stamp_every_edge_knows() {
        let mut tf = buffer();
        let at = |x: f64| iso([x, 0.0, 0.0], [0.0; 3]);
        tf.insert(
            &message(vec![
                stamped("map", "odom", sec(4.0), &at(1.0)),
                stamped("map", "odom", sec(9.0), &at(2.0)),
            ]),
            TfTopic::Dynamic,
        );
        tf.insert(
            &message(vec![
                stamped("odom", "base", sec(3.0), &at(10.0)),
                stamped("odom", "base", sec(7.0), &at(20.0)),
            ]),
            TfTopic::Dynamic,
        );
        // latest common: 7 s, where map -> odom is 1 + 3/5 and odom -> base is 20
        let got = tf.lookup("map", "base", Time::default()).unwrap();
        assert!((got.translation.x - 21.6).abs() < 1e-12, "{}", got.translation.x);
    }

    #[test]
    fn old_dynamic_transforms_expire_and_errors_say_what_is_there() {
        let pose = iso([0.0; 3], [0.0; 3]);
        let mut tf = buffer();
        for s in [0.0, 5.0, 12.0] {
            tf.insert(&message(vec![stamped("base", "camera", sec(s), &pose)]), TfTopic::Dynamic);
        }
        // 10 s back from 12 s: the sample at 0 s is gone
        let e = tf.lookup("base", "camera", sec(1.0)).unwrap_err();
        assert_eq!(
            e,
            LookupError::OutOfRange {
                target_frame: "base".into(),
                source_frame: "camera".into(),
                frame: "camera".into(),
                requested: sec(1.0),
                oldest: sec(5.0),
                newest: sec(12.0),
            }
        );
        assert!(!e.may_succeed_later());
        // newer than the newest: may come, and the message names the newest stamp
        let e = tf.lookup("base", "camera", sec(12.5)).unwrap_err();
        assert!(e.may_succeed_later());
        let text = e.to_string();
        assert!(
            text.contains("camera") && text.contains("base") && text.contains("12.000000000"),
            "{text}"
        );
        assert!(tf.lookup("base", "camera", sec(8.0)).is_ok());
    }

    #[test]
    fn missing_frames_and_links_are_errors_that_may_resolve() {
        let pose = iso([0.0; 3], [0.0; 3]);
        let mut tf = buffer();
        tf.insert(
            &message(vec![
                stamped("map", "base", sec(1.0), &pose),
                stamped("cam_rig", "camera", sec(1.0), &pose),
            ]),
            TfTopic::Dynamic,
        );
        let e = tf.lookup("base", "gripper", sec(1.0)).unwrap_err();
        assert!(matches!(&e, LookupError::UnknownFrame { frame, .. } if frame == "gripper"), "{e}");
        assert!(e.may_succeed_later());
        let e = tf.lookup("base", "camera", sec(1.0)).unwrap_err();
        assert_eq!(
            e,
            LookupError::NoPath { target_frame: "base".into(), source_frame: "camera".into() }
        );
        assert!(e.may_succeed_later());
        // the missing link arrives
        tf.insert(&message(vec![stamped("map", "cam_rig", sec(1.0), &pose)]), TfTopic::Static);
        assert!(tf.lookup("/base", "/camera", sec(1.0)).is_ok());
    }

    #[test]
    fn bad_transforms_are_refused_one_by_one() {
        let pose = iso([0.1, 0.0, 0.0], [0.0, 0.4, 0.0]);
        let mut tf = buffer();
        let mut scaled = stamped("base", "a", sec(1.0), &pose);
        let r = &mut scaled.transform.rotation;
        (r.x, r.y, r.z, r.w) = (r.x * 1.004, r.y * 1.004, r.z * 1.004, r.w * 1.004);
        let mut zero = stamped("base", "b", sec(1.0), &pose);
        zero.transform.rotation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        let mut nan = stamped("base", "c", sec(1.0), &pose);
        nan.transform.translation.y = f64::NAN;
        let mut bad_stamp = stamped("base", "d", sec(1.0), &pose);
        bad_stamp.header.stamp.nanosec = 1_500_000_000;
        let own_parent = stamped("e", "e", sec(1.0), &pose);
        let empty = stamped("", "f", sec(1.0), &pose);
        let refused = tf.insert(
            &message(vec![scaled, zero, nan, bad_stamp, own_parent, empty]),
            TfTopic::Dynamic,
        );
        let kinds: Vec<&str> = refused
            .iter()
            .map(|e| match e {
                TfInsertError::EmptyFrame { .. } => "empty",
                TfInsertError::BadStamp { .. } => "stamp",
                TfInsertError::Denormalised { .. } => "denormalised",
                TfInsertError::Rejected { source: RegistryError::NonFiniteValues, .. } => {
                    "non_finite"
                }
                TfInsertError::Rejected { source: RegistryError::SelfReferentialFrame, .. } => {
                    "own_parent"
                }
                TfInsertError::Rejected { .. } => "other",
            })
            .collect();
        assert_eq!(kinds, ["denormalised", "non_finite", "stamp", "own_parent", "empty"]);
        // slightly off unit length: normalised, as tf2 accepts it
        assert!(max_error(&tf.lookup("base", "a", sec(1.0)).unwrap(), &pose) < 1e-12);
        // a frame first static stays static
        tf.insert(&message(vec![stamped("base", "mount", sec(1.0), &pose)]), TfTopic::Static);
        let refused =
            tf.insert(&message(vec![stamped("base", "mount", sec(2.0), &pose)]), TfTopic::Dynamic);
        assert!(matches!(
            refused[..],
            [TfInsertError::Rejected { source: RegistryError::StaticDynamicConflict, .. }]
        ));
        assert!(refused[0].to_string().contains("base -> mount"), "{}", refused[0]);
    }

    #[test]
    fn clearing_forgets_dynamic_transforms_and_keeps_static_ones() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            nalgebra::UnitQuaternion::identity(),
        );
        let mut tf = TfBuffer::new(Duration::from_secs(10));
        tf.insert(&message(vec![stamped("base", "mount", sec(0.0), &pose)]), TfTopic::Static);
        tf.insert(&message(vec![stamped("mount", "cam", sec(5.0), &pose)]), TfTopic::Dynamic);
        assert!(tf.lookup("base", "cam", sec(5.0)).is_ok());
        tf.clear_dynamic();
        assert!(tf.lookup("base", "cam", sec(5.0)).unwrap_err().may_succeed_later());
        assert!(tf.lookup("base", "mount", sec(1.0)).is_ok(), "the static transform is kept");
        // a bag played again: the old timeline's stamps no longer stand in the way
        tf.insert(&message(vec![stamped("mount", "cam", sec(1.0), &pose)]), TfTopic::Dynamic);
        assert!(tf.lookup("base", "cam", sec(1.0)).is_ok());
    }

    #[test]
    fn time_is_a_time_point_of_the_registry() {
        let (a, b) = (Time::new(3, 900_000_000), Time::new(5, 100_000_000));
        assert_eq!(b.duration_since(a).unwrap(), Duration::from_millis(1200));
        assert!(a.duration_since(b).is_err());
        assert_eq!(b.checked_sub(Duration::from_millis(1200)).unwrap(), a);
        assert_eq!(Time::new(0, 0).checked_sub(Duration::from_secs(1)).unwrap(), Time::new(-1, 0));
        assert!(Time::new(i32::MIN, 0).checked_sub(Duration::from_secs(1)).is_err());
        assert_eq!(b.as_seconds_lossy(), 5.1);
    }
}
