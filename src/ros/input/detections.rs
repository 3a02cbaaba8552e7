//! vision_msgs detections as the model's inputs: each good `Detection3D` of an array becomes one
//! object (its condition, id and name); each bad one is skipped with its reason.
//!
//! A detection's `bbox.center` is the box's pose and `bbox.size` its extents along the pose's x, y
//! and z. Its 8 corners are built in HO-3D `objCorners3D` order (x slowest, z fastest, minus before
//! plus: corner 0 is (-x, -y, -z), corner 1 (-x, -y, +z), corner 7 (+x, +y, +z), in the box's own
//! axes; [`crate::geometry::corner_sign`]). The condition's objTrans is the box centre and objRot
//! the box orientation: a detector knows no model origin, and the decoder works in the box's frame.

use nalgebra::{Quaternion as NQuaternion, UnitQuaternion, Vector3 as NVector3};

use super::validate::{
    check_pose_values, check_stamp, condition_in_model_frame, finite, invalid, Invalid,
    MIN_BOX_EXTENT,
};
use crate::geometry::{OrientedBox, RigidTransform};
use crate::layout::NUM_CORNERS;
use crate::ros::answer::{ObjectInput, Request};
use crate::ros::diagnostics::reasons::Reason;
use crate::ros::msgs::{Detection3D, Detection3DArray, Header, ObjectHypothesis, Point};
use crate::ros::params::InputConvention;
use crate::sampler::ObjectCondition;

/// One good detection, ready for the decoder.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectRequest {
    /// Position of the detection in the input array.
    pub index: usize,
    pub detection_id: String,
    /// The class id of the highest-scoring hypothesis, else the detection id.
    pub object_name: String,
    /// In the model's OpenGL frame.
    pub condition: ObjectCondition,
    /// The box's corners in the input's frame (HO-3D order).
    pub corners: [Point; NUM_CORNERS],
    /// The box orientation was not of unit length and was normalised (worth a warning).
    pub normalised: bool,
}

/// A detection that gets no grasps, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedDetection {
    pub index: usize,
    pub detection_id: String,
    pub invalid: Invalid,
}

/// What one Detection3DArray gave: its good objects and its skipped detections, each in input order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DetectionBatch {
    pub objects: Vec<ObjectRequest>,
    pub skipped: Vec<SkippedDetection>,
}

impl DetectionBatch {
    /// The request that answers the batch's good detections, stamped with `header`.
    pub fn request(&self, header: Header) -> Request {
        let objects = self
            .objects
            .iter()
            .map(|o| ObjectInput {
                detection_id: o.detection_id.clone(),
                object_name: o.object_name.clone(),
                condition: o.condition.clone(),
                corners: o.corners,
            })
            .collect();
        Request { header, objects }
    }
}

/// Splits an array into good objects and skipped detections. Only a bad stamp of the array's
/// header rejects the whole message: it stamps the answer and seeds the latents.
pub fn detection_requests(
    msg: &Detection3DArray,
    convention: InputConvention,
    max_object_size: f64,
) -> Result<DetectionBatch, Invalid> {
    check_stamp(&msg.header.stamp)?;
    let mut batch = DetectionBatch::default();
    for (index, d) in msg.detections.iter().enumerate() {
        match object_request(index, d, convention, max_object_size) {
            Ok(object) => batch.objects.push(object),
            Err(invalid) => {
                batch.skipped.push(SkippedDetection { index, detection_id: d.id.clone(), invalid })
            }
        }
    }
    Ok(batch)
}

fn object_request(
    index: usize,
    d: &Detection3D,
    convention: InputConvention,
    max_object_size: f64,
) -> Result<ObjectRequest, Invalid> {
    let pose = &d.bbox.center;
    let normalised = check_pose_values(pose)?.normalised;
    let size = d.bbox.size.to_array();
    check_size(size, max_object_size)?;
    let corners = box_corners(pose.position.to_array(), pose.orientation.to_xyzw(), size);
    Ok(ObjectRequest {
        index,
        detection_id: d.id.clone(),
        object_name: object_name(d),
        condition: condition_in_model_frame(pose, &corners, convention),
        corners,
        normalised,
    })
}

fn check_size(size: [f64; 3], max_object_size: f64) -> Result<(), Invalid> {
    let [x, y, z] = size;
    if !finite(&size) {
        return Err(invalid(Reason::NonFinite, format!("bbox.size ({x}, {y}, {z}) is not finite")));
    }
    if size.iter().any(|&s| s <= 0.0) {
        return Err(invalid(
            Reason::NonPositiveSize,
            format!("bbox.size ({x}, {y}, {z}) has a zero or negative extent"),
        ));
    }
    if size.iter().any(|&s| s < MIN_BOX_EXTENT) {
        return Err(invalid(
            Reason::DegenerateBox,
            format!(
                "bbox.size ({x}, {y}, {z}) spans no volume (an extent below {MIN_BOX_EXTENT} m)"
            ),
        ));
    }
    let largest = x.max(y).max(z);
    if largest > max_object_size {
        return Err(invalid(
            Reason::ObjectTooLarge,
            format!("bbox.size ({x}, {y}, {z}) has an extent of {largest} m (max_object_size {max_object_size} m)"),
        ));
    }
    Ok(())
}

/// The 8 corners, in HO-3D order, of a box of extents `size` along the axes of the pose
/// (`centre`, orientation `xyzw`, normalised here; the caller rejects a zero quaternion).
pub fn box_corners(centre: [f64; 3], xyzw: [f64; 4], size: [f64; 3]) -> [Point; NUM_CORNERS] {
    let rotation =
        UnitQuaternion::from_quaternion(NQuaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]))
            .to_rotation_matrix();
    let frame = RigidTransform { rotation, translation: NVector3::from(centre) };
    OrientedBox { frame, half_extents: size.map(|s| s / 2.0) }.corners().map(Point::from_f32)
}

/// The class id of the highest-scoring hypothesis (the first of equals; a NaN score never wins),
/// else the detection id.
fn object_name(d: &Detection3D) -> String {
    let mut best: Option<&ObjectHypothesis> = None;
    for h in d.results.iter().map(|r| &r.hypothesis) {
        if best.map_or(!h.score.is_nan(), |b| h.score > b.score) {
            best = Some(h);
        }
    }
    match best {
        Some(h) if !h.class_id.is_empty() => h.class_id.clone(),
        _ => d.id.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::ho3d::{annotation_path, read_frame, FrameContent, ListEntry};
    use crate::data::pickle::{self, PyValue};
    use crate::geometry::{axis_angle_to_quaternion, to_vec3};
    use crate::ros::input::validate::build_condition;
    use crate::ros::msgs::{
        BoundingBox3D, Header, ObjectBox, ObjectHypothesisWithPose, Pose, PoseStamped, Quaternion,
        Time, Vector3,
    };
    use std::path::Path;

    fn detection(id: &str, centre: [f64; 3], xyzw: [f64; 4], size: [f64; 3]) -> Detection3D {
        Detection3D {
            header: Header { stamp: Time::new(2, 0), frame_id: "cam".into() },
            results: Vec::new(),
            bbox: BoundingBox3D {
                center: Pose {
                    position: Point { x: centre[0], y: centre[1], z: centre[2] },
                    orientation: Quaternion { x: xyzw[0], y: xyzw[1], z: xyzw[2], w: xyzw[3] },
                },
                size: Vector3 { x: size[0], y: size[1], z: size[2] },
            },
            id: id.into(),
        }
    }

    fn hypothesis(class_id: &str, score: f64) -> ObjectHypothesisWithPose {
        ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: class_id.into(), score },
            ..Default::default()
        }
    }

    fn array(detections: Vec<Detection3D>) -> Detection3DArray {
        Detection3DArray {
            header: Header { stamp: Time::new(2, 0), frame_id: "cam".into() },
            detections,
        }
    }

    const Q: [f64; 4] = [0.1, -0.3, 0.2, 0.927_361_849_549_570_4]; // unit: 0.01 + 0.09 + 0.04 + w^2 = 1

    /// The values of a float array of a pickle's dict, as f64.
    fn pickle_floats(path: &Path, key: &str) -> Vec<f64> {
        let value = pickle::load_file(path).unwrap();
        match value.dict_get(key) {
            Some(PyValue::Array(a)) => a.to_f64().unwrap(),
            other => panic!("{key}: {other:?}"),
        }
    }

    #[test]
    fn corners_reproduce_an_ho3d_frame_from_its_box_pose_and_size() {
        // A synthetic HO-3D frame: objCorners3D is objCorners3DRest (the box in the object's own
        // frame, not centred on the model's origin) moved by objRot, objTrans.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ho3d_mini");
        let entry = ListEntry { sequence: "MC1".into(), frame: "0001".into(), line: 1 };
        let FrameContent::Annotated(frame) = read_frame(&root, &entry).unwrap() else {
            panic!("MC1/0001 is annotated")
        };
        let rest = pickle_floats(&annotation_path(&root, &entry), "objCorners3DRest");
        // the box in the object's frame: its centre and extents, read off the rest corners
        let axis = |i: usize| rest.iter().skip(i).step_by(3).copied();
        let lo = [0, 1, 2].map(|i| axis(i).fold(f64::INFINITY, f64::min));
        let hi = [0, 1, 2].map(|i| axis(i).fold(f64::NEG_INFINITY, f64::max));
        let size = [0, 1, 2].map(|i| hi[i] - lo[i]);
        let rest_centre = to_vec3([0, 1, 2].map(|i| ((lo[i] + hi[i]) / 2.0) as f32));
        // the box pose in the camera: the object's rotation, its centre moved with the object
        let obj_rot = [frame.obj_rot[0], frame.obj_rot[1], frame.obj_rot[2]];
        let pose = RigidTransform::from_axis_angle(
            obj_rot,
            [frame.obj_trans[0], frame.obj_trans[1], frame.obj_trans[2]],
        );
        let centre = pose.rotation * rest_centre + pose.translation;
        let d = detection("d", centre.into(), axis_angle_to_quaternion(obj_rot), size);
        let batch = detection_requests(&array(vec![d]), InputConvention::OpenGl, 0.5).unwrap();
        let cond = &batch.objects[0].condition;
        for k in 0..NUM_CORNERS {
            let want = &frame.obj_corners[3 * k..3 * k + 3];
            let err = (0..3).map(|i| (cond.corners[k][i] - want[i]).abs()).fold(0.0, f32::max);
            assert!(err < 1e-6, "corner {k}: {:?} vs {want:?}", cond.corners[k]);
        }
        assert!(
            cond.obj_rot.iter().zip(obj_rot).all(|(a, b)| (a - b).abs() < 1e-6),
            "{:?}",
            cond.obj_rot
        );
        assert_eq!(cond.obj_trans, [centre.x as f32, centre.y as f32, centre.z as f32]);
    }

    #[test]
    fn corner_order_is_x_slowest_z_fastest_in_the_box_axes() {
        // a quarter turn about z: the box's x axis points along the frame's y
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let c = box_corners([1.0, 2.0, 3.0], [0.0, 0.0, h, h], [0.2, 0.1, 0.04]);
        let near = |p: Point, q: [f64; 3]| (0..3).all(|i| (p.to_array()[i] - q[i]).abs() < 1e-6);
        // corner 0 (-x, -y, -z) of the box: box -x is frame -y, box -y is frame +x
        assert!(near(c[0], [1.05, 1.9, 2.98]), "{:?}", c[0]);
        assert!(near(c[1], [1.05, 1.9, 3.02]), "{:?}", c[1]);
        assert!(near(c[2], [0.95, 1.9, 2.98]), "{:?}", c[2]);
        assert!(near(c[4], [1.05, 2.1, 2.98]), "{:?}", c[4]);
        assert!(near(c[7], [0.95, 2.1, 3.02]), "{:?}", c[7]);
    }

    #[test]
    fn a_detection_gives_the_condition_of_the_same_pose_and_box_pair() {
        // the pose + box path and the detection path agree in both conventions
        let (centre, size) = ([0.05, 0.02, 0.5], [0.1, 0.06, 0.04]);
        let d = detection("d", centre, Q, size);
        let pose = PoseStamped { header: d.header.clone(), pose: d.bbox.center };
        let boxed = ObjectBox {
            header: d.header.clone(),
            object_name: String::new(),
            corners: box_corners(centre, Q, size),
        };
        for convention in [InputConvention::OpenGl, InputConvention::Optical] {
            let want = build_condition(&pose, &boxed, convention, 0.5).unwrap();
            let got = detection_requests(&array(vec![d.clone()]), convention, 0.5).unwrap();
            assert_eq!(got.objects[0].condition, want);
        }
        // optical: the box now lies in front of an OpenGL camera, along -z
        let optical = detection_requests(&array(vec![d]), InputConvention::Optical, 0.5).unwrap();
        assert!(optical.objects[0].condition.corners.iter().all(|c| c[2] < -0.4));
    }

    #[test]
    fn the_name_is_the_best_hypothesis_else_the_id() {
        let mut d = detection("det_7", [0.0, 0.0, 0.5], Q, [0.1, 0.1, 0.1]);
        let name = |d: &Detection3D| {
            detection_requests(&array(vec![d.clone()]), InputConvention::OpenGl, 0.5)
                .unwrap()
                .objects[0]
                .object_name
                .clone()
        };
        assert_eq!(name(&d), "det_7");
        d.results = vec![
            hypothesis("bowl", 0.3),
            hypothesis("mug", 0.8),
            hypothesis("cup", f64::NAN),
            hypothesis("jar", 0.8),
        ];
        assert_eq!(name(&d), "mug");
        d.results = vec![hypothesis("", 0.9), hypothesis("mug", 0.1)];
        assert_eq!(name(&d), "det_7");
        let only_nan = Detection3D { results: vec![hypothesis("cup", f64::NAN)], ..d.clone() };
        assert_eq!(name(&only_nan), "det_7");
    }

    #[test]
    fn bad_detections_are_skipped_with_their_reason_and_the_others_kept() {
        let good = |id: &str| detection(id, [0.0, 0.0, 0.5], Q, [0.1, 0.06, 0.04]);
        let mut non_finite = good("nan");
        non_finite.bbox.center.position.y = f64::NAN;
        let mut inf_size = good("inf_size");
        inf_size.bbox.size.z = f64::INFINITY;
        let mut zero = good("zero");
        zero.bbox.size.x = 0.0;
        let mut negative = good("negative");
        negative.bbox.size.y = -0.05;
        let mut thin = good("thin");
        thin.bbox.size.y = 1e-6;
        let mut large = good("large");
        large.bbox.size.x = 0.9;
        let mut no_rotation = good("no_rotation");
        no_rotation.bbox.center.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        let msg = array(vec![
            good("a"),
            non_finite,
            inf_size,
            zero,
            negative,
            thin,
            large,
            no_rotation,
            good("b"),
        ]);
        let batch = detection_requests(&msg, InputConvention::OpenGl, 0.5).unwrap();
        let ids: Vec<(usize, &str)> =
            batch.objects.iter().map(|o| (o.index, o.detection_id.as_str())).collect();
        assert_eq!(ids, [(0, "a"), (8, "b")]);
        let reasons: Vec<(&str, Reason)> =
            batch.skipped.iter().map(|s| (s.detection_id.as_str(), s.invalid.reason)).collect();
        assert_eq!(
            reasons,
            [
                ("nan", Reason::NonFinite),
                ("inf_size", Reason::NonFinite),
                ("zero", Reason::NonPositiveSize),
                ("negative", Reason::NonPositiveSize),
                ("thin", Reason::DegenerateBox),
                ("large", Reason::ObjectTooLarge),
                ("no_rotation", Reason::ZeroQuaternion),
            ]
        );
        let large = &batch.skipped[5].invalid.detail;
        assert!(large.contains("max_object_size 0.5") && large.contains("0.9"), "{large}");
    }

    #[test]
    fn a_scaled_quaternion_is_normalised_and_an_empty_array_is_empty() {
        let s = Q.map(|v| 3.0 * v);
        let batch = detection_requests(
            &array(vec![detection("d", [0.0, 0.0, 0.5], s, [0.1, 0.06, 0.04])]),
            InputConvention::OpenGl,
            0.5,
        )
        .unwrap();
        assert!(batch.objects[0].normalised);
        assert_eq!(
            batch.objects[0].condition.corners,
            box_corners([0.0, 0.0, 0.5], Q, [0.1, 0.06, 0.04])
                .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        );
        assert_eq!(
            detection_requests(&array(vec![]), InputConvention::OpenGl, 0.5).unwrap(),
            DetectionBatch::default()
        );
    }

    #[test]
    fn a_bad_array_stamp_rejects_the_message() {
        let mut msg = array(vec![detection("d", [0.0, 0.0, 0.5], Q, [0.1, 0.06, 0.04])]);
        msg.header.stamp.nanosec = 1_000_000_000;
        assert_eq!(
            detection_requests(&msg, InputConvention::OpenGl, 0.5).unwrap_err().reason,
            Reason::BadStamp
        );
    }
}
