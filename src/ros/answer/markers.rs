//! RViz markers of an answer: each sample's skeleton (LINE_LIST) and joints (SPHERE_LIST) in its own
//! namespace `grasp_<i>`, with its gripper grasp (LINE_LIST) in the same namespace and colour, and the
//! object's box (LINE_LIST, namespace `object_box`).

use nalgebra::{Quaternion as NQuaternion, UnitQuaternion, Vector3 as NVector3};

use super::Answered;
use crate::layout::{skeleton_edges, NUM_CORNERS};
use crate::ros::msgs::{
    ColorRGBA, GripperGrasp, HandGrasp, Header, Marker, MarkerArray, ObjectBox, Point, Pose,
    PoseArray, Time, Vector3,
};

/// Line width of bones and box edges, metres.
const LINE_WIDTH: f64 = 0.002;
/// Diameter of joint spheres, metres.
const JOINT_DIAMETER: f64 = 0.006;

const SKELETON_ID: i32 = 0;
const JOINTS_ID: i32 = 1;
const GRIPPER_ID: i32 = 2;

/// Length (m) of the drawn gripper fingers, from the palm bar to the fingertips.
const FINGER_LENGTH: f64 = 0.04;
/// Opacity of a gripper wider than the gripper can open: still shown, visibly not usable.
const INFEASIBLE_ALPHA: f32 = 0.3;

/// The markers of one answer, in the frame and at the stamp of `header`.
pub fn grasp_markers(
    header: &Header,
    grasps: &[HandGrasp],
    object: Option<&ObjectBox>,
) -> MarkerArray {
    let mut markers = Vec::with_capacity(2 * grasps.len() + 1);
    for (i, g) in grasps.iter().enumerate() {
        let color = sample_color(i, grasps.len());
        let ns = format!("grasp_{}", g.sample_index);
        let bones = skeleton_edges().flat_map(|(a, b)| [g.joints[a], g.joints[b]]).collect();
        markers.push(marker(header, &ns, SKELETON_ID, Marker::LINE_LIST, LINE_WIDTH, color, bones));
        markers.push(marker(
            header,
            &ns,
            JOINTS_ID,
            Marker::SPHERE_LIST,
            JOINT_DIAMETER,
            color,
            g.joints.to_vec(),
        ));
    }
    if let Some(b) = object {
        let grey = ColorRGBA { r: 0.8, g: 0.8, b: 0.8, a: 1.0 };
        let points = match box_edges(&b.corners) {
            Some(edges) => edges.iter().flat_map(|&(i, j)| [b.corners[i], b.corners[j]]).collect(),
            // not a parallelepiped: show the corners alone
            None => b.corners.to_vec(),
        };
        let kind =
            if points.len() == NUM_CORNERS { Marker::SPHERE_LIST } else { Marker::LINE_LIST };
        let width = if kind == Marker::LINE_LIST { LINE_WIDTH } else { JOINT_DIAMETER };
        markers.push(marker(header, "object_box", 0, kind, width, grey, points));
    }
    MarkerArray { markers }
}

/// Each gripper grasp as a two-finger outline, in the namespace and colour of the hand it was derived
/// from: `grippers[k]` belongs to `hands[k]` (`None`: left out). `tcp_offset` is the distance (m)
/// from the pose's origin to the fingertip centre along the approach (the node's
/// `gripper_tcp_offset`).
pub fn gripper_markers(
    header: &Header,
    hands: &[HandGrasp],
    grippers: &[Option<GripperGrasp>],
    tcp_offset: f64,
) -> Vec<Marker> {
    hands
        .iter()
        .zip(grippers)
        .enumerate()
        .filter_map(|(i, (hand, gripper))| {
            let g = gripper.as_ref()?;
            let mut color = sample_color(i, hands.len());
            if !g.feasible {
                color.a = INFEASIBLE_ALPHA;
            }
            let ns = format!("grasp_{}", hand.sample_index);
            Some(marker(
                header,
                &ns,
                GRIPPER_ID,
                Marker::LINE_LIST,
                LINE_WIDTH,
                color,
                gripper_outline(g, tcp_offset),
            ))
        })
        .collect()
}

/// The outline of a parallel-jaw gripper as LINE_LIST point pairs, in the grasp's axes (z the
/// approach, y the closing axis): two fingers of [`FINGER_LENGTH`] ending `width` apart at the
/// fingertip centre, the palm bar joining their bases, and a stem from the palm back along the
/// approach to the pose's origin (the parent link), at least half a finger long.
pub fn gripper_outline(g: &GripperGrasp, tcp_offset: f64) -> Vec<Point> {
    let q = g.pose.orientation;
    let rotation = UnitQuaternion::from_quaternion(NQuaternion::new(q.w, q.x, q.y, q.z));
    let (closing, approach) = (rotation * NVector3::y(), rotation * NVector3::z());
    let origin = NVector3::from(g.pose.position.to_array());
    let centre = origin + tcp_offset * approach;
    let half = 0.5 * g.width * closing;
    let palm = centre - FINGER_LENGTH * approach;
    let stem_end = centre - tcp_offset.max(1.5 * FINGER_LENGTH) * approach;
    let segments = [
        (centre + half, palm + half),
        (centre - half, palm - half),
        (palm + half, palm - half),
        (palm, stem_end),
    ];
    let point = |v: NVector3<f64>| Point { x: v.x, y: v.y, z: v.z };
    segments.iter().flat_map(|&(a, b)| [point(a), point(b)]).collect()
}

/// The gripper poses for RViz and simple planners (`grasp/gripper_poses`).
pub fn gripper_poses<'a>(
    header: &Header,
    grippers: impl IntoIterator<Item = &'a GripperGrasp>,
) -> PoseArray {
    PoseArray { header: header.clone(), poses: grippers.into_iter().map(|g| g.pose).collect() }
}

fn marker(
    header: &Header,
    ns: &str,
    id: i32,
    kind: i32,
    width: f64,
    color: ColorRGBA,
    points: Vec<Point>,
) -> Marker {
    Marker {
        header: header.clone(),
        ns: ns.to_string(),
        id,
        marker_type: kind,
        action: Marker::ADD,
        pose: Pose::default(),
        scale: Vector3 { x: width, y: width, z: width },
        color,
        points,
        ..Default::default()
    }
}

/// Distinct, saturated hues around the colour wheel, one per sample.
fn sample_color(i: usize, n: usize) -> ColorRGBA {
    let h = 6.0 * i as f32 / n.max(1) as f32;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    ColorRGBA { r, g, b, a: 1.0 }
}

/// The 12 edges of a box given by its 8 corners in any order, found without knowing the order: in a
/// parallelepiped every edge vector occurs on 4 corner pairs, a face diagonal on 2, a body diagonal
/// on 1. `None` when the corners do not form one.
pub fn box_edges(corners: &[Point; NUM_CORNERS]) -> Option<Vec<(usize, usize)>> {
    let pairs: Vec<(usize, usize)> =
        (0..NUM_CORNERS).flat_map(|i| (i + 1..NUM_CORNERS).map(move |j| (i, j))).collect();
    let diff = |(i, j): (usize, usize)| {
        let (a, b) = (corners[i], corners[j]);
        [b.x - a.x, b.y - a.y, b.z - a.z]
    };
    let size = pairs.iter().map(|&p| norm(diff(p))).fold(0.0, f64::max);
    let tol = 1e-3 * size;
    let parallel_equal = |u: [f64; 3], v: [f64; 3]| {
        let same = norm([u[0] - v[0], u[1] - v[1], u[2] - v[2]]) < tol;
        let opposite = norm([u[0] + v[0], u[1] + v[1], u[2] + v[2]]) < tol;
        same || opposite
    };
    let edges: Vec<(usize, usize)> = pairs
        .iter()
        .copied()
        .filter(|&p| pairs.iter().filter(|&&q| parallel_equal(diff(p), diff(q))).count() == 4)
        .collect();
    (edges.len() == 12).then_some(edges)
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The markers of an answer: every object's hands, gripper outlines and box. A detection array's
/// objects get namespaces prefixed `object_<i>/`, so that their grasps' markers do not replace
/// each other.
pub fn answer_markers(answered: &Answered, tcp_offset: f64, prefixed: bool) -> MarkerArray {
    let mut all = Vec::new();
    for (i, (hands, corners)) in answered.objects.iter().zip(&answered.corners).enumerate() {
        let object = ObjectBox {
            header: hands.header.clone(),
            object_name: hands.object_name.clone(),
            corners: *corners,
        };
        let mut m = grasp_markers(&hands.header, &hands.grasps, Some(&object)).markers;
        let grippers: Vec<Option<GripperGrasp>> =
            hands.grasps.iter().map(|g| Some(g.gripper)).collect();
        m.extend(gripper_markers(&hands.header, &hands.grasps, &grippers, tcp_offset));
        if prefixed {
            m.iter_mut().for_each(|marker| marker.ns = format!("object_{i}/{}", marker.ns));
        }
        all.extend(m);
    }
    MarkerArray { markers: all }
}

/// Which answers get markers: at most one per `1 / markers_max_rate` seconds of *input stamp* time,
/// so that a replay, at any speed, draws markers for the same answers.
#[derive(Debug, Clone)]
pub struct MarkerThrottle {
    /// None: every answer.
    period_ns: Option<i64>,
    last_ns: Option<i64>,
}

impl MarkerThrottle {
    pub fn new(max_rate_hz: f64) -> MarkerThrottle {
        // 1 % slack, so that 30 fps stamps (33,333,333 ns apart after rounding) pass at 30 Hz
        let period_ns = (max_rate_hz > 0.0).then(|| (0.99e9 / max_rate_hz) as i64);
        MarkerThrottle { period_ns, last_ns: None }
    }

    /// Follows a changed `markers_max_rate`; the last drawn stamp is kept.
    pub fn set_rate(&mut self, max_rate_hz: f64) {
        self.period_ns = MarkerThrottle::new(max_rate_hz).period_ns;
    }

    /// Whether the answer for `stamp` gets markers (and, if so, counts it as drawn). A stamp before
    /// the last drawn one (a bag started again) draws at once.
    pub fn admit(&mut self, stamp: Time) -> bool {
        let ns = stamp.sec as i64 * 1_000_000_000 + stamp.nanosec as i64;
        let due = match (self.period_ns, self.last_ns) {
            (None, _) | (_, None) => true,
            (Some(period), Some(last)) => ns < last || ns - last >= period,
        };
        if due {
            self.last_ns = Some(ns);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RigidTransform;
    use crate::ros::input::validate::tests::box_at;
    use crate::ros::msgs::{Quaternion, Time, Vector3};

    fn grasp(index: u32) -> HandGrasp {
        HandGrasp {
            joints: std::array::from_fn(|j| Point { x: j as f64 * 0.01, y: 0.0, z: -0.5 }),
            mano_pose: [0.0; 48],
            mano_trans: Vector3::default(),
            mano_betas: [0.0; 10],
            sample_index: index,
            score: -1.0,
            quality: Default::default(),
            gripper: Default::default(),
        }
    }

    #[test]
    fn one_namespace_per_sample_with_bones_and_joints() {
        let header = Header { stamp: Time::new(3, 4), frame_id: "cam".into() };
        let b = box_at([0.0, 0.0, -0.5], header.stamp, "cam");
        let m = grasp_markers(&header, &[grasp(0), grasp(1)], Some(&b));
        assert_eq!(m.markers.len(), 5);
        let skeleton = &m.markers[2];
        assert_eq!((skeleton.ns.as_str(), skeleton.marker_type), ("grasp_1", Marker::LINE_LIST));
        assert_eq!(skeleton.points.len(), 2 * 20);
        assert_eq!(m.markers[3].marker_type, Marker::SPHERE_LIST);
        assert_eq!(m.markers[3].points.len(), 21);
        assert!(m.markers.iter().all(|k| k.header == header && k.pose.orientation.w == 1.0));
        assert_ne!(m.markers[0].color, m.markers[2].color);
        let boxed = &m.markers[4];
        assert_eq!((boxed.ns.as_str(), boxed.points.len()), ("object_box", 24));
    }

    #[test]
    fn box_edges_are_found_in_any_corner_order_and_pose() {
        let b = box_at([0.0, 0.0, 0.0], Time::default(), "");
        let pose = RigidTransform::from_axis_angle([0.3, -1.1, 0.4], [0.1, 0.2, -0.6]);
        let mut corners = b.corners.map(|c| {
            let p = pose.apply([c.x as f32, c.y as f32, c.z as f32]);
            Point::from_f32(p)
        });
        corners.swap(0, 5);
        corners.swap(2, 7);
        let edges = box_edges(&corners).expect("a box");
        let mut lengths: Vec<i64> = edges
            .iter()
            .map(|&(i, j)| {
                let d = [
                    corners[j].x - corners[i].x,
                    corners[j].y - corners[i].y,
                    corners[j].z - corners[i].z,
                ];
                (norm(d) * 1000.0).round() as i64
            })
            .collect();
        lengths.sort();
        assert_eq!(lengths, [40, 40, 40, 40, 60, 60, 60, 60, 100, 100, 100, 100]);
    }

    #[test]
    fn a_non_box_is_drawn_as_corners() {
        let header = Header::default();
        let mut b = box_at([0.0, 0.0, -0.5], Time::default(), "");
        b.corners[0].x += 0.03;
        assert!(box_edges(&b.corners).is_none());
        let m = grasp_markers(&header, &[], Some(&b));
        assert_eq!((m.markers[0].marker_type, m.markers[0].points.len()), (Marker::SPHERE_LIST, 8));
    }

    fn gripper(width: f64, feasible: bool) -> GripperGrasp {
        // the grasp's axes as columns: x along world y, y (closing) along world z, z (approach) along world x
        let axes = nalgebra::Matrix3::from_columns(&[NVector3::y(), NVector3::z(), NVector3::x()]);
        let q =
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(axes));
        let pose = Pose {
            position: Point { x: 0.2, y: 0.1, z: 0.5 },
            orientation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
        };
        GripperGrasp {
            pose,
            pregrasp_pose: pose,
            approach: Vector3 { x: 1.0, y: 0.0, z: 0.0 },
            width,
            mode: GripperGrasp::PINCH,
            feasible,
        }
    }

    fn v(p: Point) -> NVector3<f64> {
        NVector3::new(p.x, p.y, p.z)
    }

    #[test]
    fn a_gripper_is_two_fingers_width_apart_on_a_palm_bar_with_a_stem_to_its_pose() {
        let g = gripper(0.06, true);
        let tcp = 0.1;
        let p = gripper_outline(&g, tcp);
        assert_eq!(p.len(), 8);
        let (approach, closing, origin): (NVector3<f64>, NVector3<f64>, _) =
            (NVector3::x(), NVector3::z(), NVector3::new(0.2, 0.1, 0.5));
        let tcp_point = origin + tcp * approach;
        // fingertips: width apart along the closing axis, centred on the tool centre point
        assert!((v(p[0]) - v(p[2]) - 0.06 * closing).norm() < 1e-12);
        assert!(((v(p[0]) + v(p[2])) / 2.0 - tcp_point).norm() < 1e-12);
        // fingers run back along the approach, the palm bar joins their bases
        for (tip, base) in [(p[0], p[1]), (p[2], p[3])] {
            assert!((v(tip) - v(base) - FINGER_LENGTH * approach).norm() < 1e-12);
        }
        assert_eq!((p[4], p[5]), (p[1], p[3]));
        // the stem ends at the parent link's origin
        assert!((v(p[7]) - origin).norm() < 1e-12);
        assert!((v(p[6]) - (tcp_point - FINGER_LENGTH * approach)).norm() < 1e-12);
        // an origin between the fingers still gets a stem behind the palm
        let short = gripper_outline(&g, 0.0);
        assert!((v(short[6]) - v(short[7]) - 0.5 * FINGER_LENGTH * approach).norm() < 1e-12);
    }

    #[test]
    fn grippers_share_their_hands_namespace_and_colour() {
        let header = Header { stamp: Time::new(3, 4), frame_id: "base_link".into() };
        let hands = [grasp(0), grasp(1), grasp(2)];
        let grippers = [Some(gripper(0.05, true)), None, Some(gripper(0.12, false))];
        let m = gripper_markers(&header, &hands, &grippers, 0.1);
        let hand_markers = grasp_markers(&header, &hands, None);
        assert_eq!(m.len(), 2);
        assert_eq!(
            (m[0].ns.as_str(), m[0].id, m[0].marker_type),
            ("grasp_0", GRIPPER_ID, Marker::LINE_LIST)
        );
        assert_eq!(m[0].color, hand_markers.markers[0].color);
        assert_eq!(m[1].ns, "grasp_2");
        let hand = hand_markers.markers[4].color;
        assert_eq!(
            (m[1].color.r, m[1].color.g, m[1].color.b, m[1].color.a),
            (hand.r, hand.g, hand.b, INFEASIBLE_ALPHA)
        );
        assert!(m.iter().all(|k| k.header == header && k.points.len() == 8));
        let poses = gripper_poses(&header, grippers.iter().flatten());
        assert_eq!(poses.poses, [grippers[0].unwrap().pose, grippers[2].unwrap().pose]);
        assert_eq!(poses.header, header);
    }
}
