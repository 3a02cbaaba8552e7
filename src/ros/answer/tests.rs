use super::markers::{answer_markers, MarkerThrottle};
use super::messages::{all_gripper_poses, pair_answer};
use super::*;
use crate::geometry::axis_angle_to_rotation;
use crate::model_dir::quality_calibration::tests::example as example_calibration;
use crate::quality::ranking::approach;
use crate::ros::input::detections::detection_requests;
use crate::ros::input::validate::build_condition;
use crate::ros::input::validate::tests::{box_at, pose_at};
use crate::ros::msgs::{
    self, BoundingBox3D, Detection3D, Detection3DArray, HandGrasp, Pose, Quaternion, Time, Vector3,
};
use crate::sampler::object_seed;

fn request(centre: [f64; 3], stamp: Time, convention: InputConvention) -> Request {
    let pose = pose_at(centre, [0.2, -0.4, 0.1], stamp, "cam");
    let object = box_at(centre, stamp, "cam");
    let condition = build_condition(&pose, &object, convention, 0.5).unwrap();
    Request::pair(pose.header, &object, condition)
}

fn settings(convention: InputConvention) -> AnswerSettings {
    AnswerSettings {
        num_samples: 5,
        oversample: 4,
        convention,
        mano_betas: [0.5; 10],
        ..AnswerSettings::new(5, 11)
    }
}

fn answer(model: &GraspModel, s: &AnswerSettings, req: &Request) -> Answered {
    answer_objects(model, s, req, &Placement::input_frame(&req.header), &mut Scratch::default())
        .unwrap()
}

fn hands(model: &GraspModel, s: &AnswerSettings, req: &Request) -> HandGraspArray {
    pair_answer(&answer(model, s, req))
}

/// The shipped model, whose calibration gives its grasps scores that differ.
fn calibrated() -> GraspModel {
    let model =
        GraspModel::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default"))
            .unwrap();
    assert!(model.quality_calibration().is_some(), "models/default has a quality calibration");
    model
}

/// An upright box the shipped model grasps with scores that differ.
fn scored_request() -> Request {
    detection_request(vec![detection("a", [0.0, 0.05, -0.6], [0.06, 0.2, 0.06])])
}

#[test]
fn answers_carry_the_input_header_and_every_sample() {
    let model = GraspModel::synthetic(1).unwrap();
    let req = request([0.0, 0.0, -0.5], Time::new(7, 8), InputConvention::OpenGl);
    let a = answer(&model, &settings(InputConvention::OpenGl), &req);
    let h = pair_answer(&a);
    assert_eq!(h.header, req.header);
    assert_eq!((h.object_name.as_str(), h.detection_id.as_str()), ("003_cracker_box", ""));
    assert_eq!(h.model_id, model.model_id());
    assert_eq!((h.requested, h.message.as_str()), (5, ""));
    let idx: Vec<u32> = h.grasps.iter().map(|g| g.sample_index).collect();
    assert_eq!(idx, vec![0, 1, 2, 3, 4], "without a calibration: the draw order");
    assert!(h.grasps.iter().all(|g| g.mano_betas == [0.5; 10] && g.score == -1.0));
    assert!(h
        .grasps
        .iter()
        .all(|g| g.quality.anatomical == msgs::GraspQuality::ANATOMICAL_UNKNOWN));
    // 2 per hand, 1 gripper per hand, the box
    assert_eq!(answer_markers(&a, 0.1, false).markers.len(), 3 * 5 + 1);
    assert_eq!(all_gripper_poses(&a, &h.header).poses.len(), 5);
    assert_ne!(h.grasps[0].joints, h.grasps[1].joints);
}

#[test]
fn same_seed_and_stamp_give_the_same_answer() {
    let model = calibrated();
    let s = settings(InputConvention::OpenGl);
    let req = request([0.0, 0.0, -0.5], Time::new(7, 8), InputConvention::OpenGl);
    let first = answer(&model, &s, &req);
    let other = request([0.1, 0.0, -0.6], Time::new(9, 0), InputConvention::OpenGl);
    answer(&model, &s, &other);
    let again = answer(&model, &s, &req);
    assert_eq!((again.objects, again.corners), (first.objects.clone(), first.corners));
    let later = request([0.0, 0.0, -0.5], Time::new(7, 9), InputConvention::OpenGl);
    assert_ne!(hands(&model, &s, &later).grasps, first.objects[0].grasps);
}

/// The GL request's pose and box seen from an optical frame: every point and the orientation
/// mapped through diag(1, -1, -1).
fn optical_twin(centre: [f64; 3], stamp: Time) -> Request {
    use crate::geometry::{axis_angle_to_quaternion, rotation_to_axis_angle};
    let mut pose = pose_at(centre, [0.2, -0.4, 0.1], stamp, "cam");
    let mut object = box_at(centre, stamp, "cam");
    let flip = |p: &mut Point| (p.y, p.z) = (-p.y, -p.z);
    flip(&mut pose.pose.position);
    object.corners.iter_mut().for_each(flip);
    let r = opengl_from_optical().rotation * axis_angle_to_rotation([0.2, -0.4, 0.1]);
    let q = axis_angle_to_quaternion(rotation_to_axis_angle(&r));
    pose.pose.orientation = Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] };
    let condition = build_condition(&pose, &object, InputConvention::Optical, 0.5).unwrap();
    Request::pair(pose.header, &object, condition)
}

#[test]
fn optical_answers_mirror_the_opengl_ones() {
    let model = GraspModel::synthetic(1).unwrap();
    let t = Time::new(7, 8);
    let centre = [0.02, -0.03, -0.5];
    let gl_req = request(centre, t, InputConvention::OpenGl);
    let opt_req = optical_twin(centre, t);
    let diff = gl_req.objects[0]
        .condition
        .to_vector()
        .iter()
        .zip(opt_req.objects[0].condition.to_vector())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(diff < 1e-5, "the model sees a different condition ({diff})");
    let gl = hands(&model, &settings(InputConvention::OpenGl), &gl_req);
    let opt = hands(&model, &settings(InputConvention::Optical), &opt_req);
    for (a, b) in gl.grasps.iter().zip(&opt.grasps) {
        for (p, q) in a.joints.iter().zip(&b.joints) {
            assert!(
                (p.x - q.x).abs() < 1e-4 && (p.y + q.y).abs() < 1e-4 && (p.z + q.z).abs() < 1e-4,
                "{p:?} vs {q:?}"
            );
        }
        // MANO's rest wrist (wrist - translation) depends on the hand shape alone, not the frame
        let rest = |g: &HandGrasp| {
            [
                g.joints[0].x - g.mano_trans.x,
                g.joints[0].y - g.mano_trans.y,
                g.joints[0].z - g.mano_trans.z,
            ]
        };
        let (u, v) = (rest(a), rest(b));
        assert!(u.iter().zip(v).all(|(x, y)| (x - y).abs() < 1e-4), "{u:?} vs {v:?}");
    }
}

#[test]
fn ranked_grasps_come_best_first_and_keep_naming_their_draw() {
    let model = calibrated();
    let req = scored_request();
    let ranked = hands(
        &model,
        &AnswerSettings { num_samples: 8, ..settings(InputConvention::OpenGl) },
        &req,
    );
    let unranked = hands(
        &model,
        &AnswerSettings { num_samples: 8, rank: false, ..settings(InputConvention::OpenGl) },
        &req,
    );
    let scores: Vec<f32> = ranked.grasps.iter().map(|g| g.score).collect();
    assert!(
        scores.windows(2).all(|w| w[0] >= w[1]) && scores.iter().all(|s| (0.0..=1.0).contains(s)),
        "{scores:?}"
    );
    assert_eq!(
        unranked.grasps.iter().map(|g| g.sample_index).collect::<Vec<_>>(),
        (0..8).collect::<Vec<_>>()
    );
    for g in &ranked.grasps {
        assert_eq!(
            g, &unranked.grasps[g.sample_index as usize],
            "ranking reorders the same grasps"
        );
    }
    assert!(ranked
        .grasps
        .iter()
        .all(|g| g.quality.anatomical != msgs::GraspQuality::ANATOMICAL_UNKNOWN));
}

#[test]
fn min_score_drops_lower_grasps_and_says_so() {
    let model = calibrated();
    let req = scored_request();
    let s = AnswerSettings { num_samples: 8, ..settings(InputConvention::OpenGl) };
    let all = hands(&model, &s, &req);
    let mut scores: Vec<f32> = all.grasps.iter().map(|g| g.score).collect();
    scores.dedup();
    assert!(scores.len() >= 2, "the test needs distinct scores: {scores:?}");
    let floor = scores[scores.len() / 2] as f64;
    let kept = hands(&model, &AnswerSettings { min_score: floor, ..s.clone() }, &req);
    let expected: Vec<&HandGrasp> = all.grasps.iter().filter(|g| g.score as f64 >= floor).collect();
    assert_eq!(kept.grasps.iter().collect::<Vec<_>>(), expected);
    assert_eq!(kept.requested, 8);
    assert!(
        kept.message
            .contains(&format!("{} of 8 grasps scored below min_score", 8 - expected.len())),
        "{}",
        kept.message
    );
    // without a calibration a positive floor is refused before any answer
    assert!(AnswerSettings { min_score: 0.2, ..s.clone() }
        .check(&GraspModel::synthetic(1).unwrap())
        .is_err());
    let example =
        GraspModel::synthetic(1).unwrap().with_quality_calibration(Some(example_calibration()));
    assert!(AnswerSettings { min_score: 0.2, ..s.clone() }.check(&example).is_ok());
    assert!(AnswerSettings { min_score: 0.2, ..s }.check(&model).is_ok());
}

#[test]
fn the_cone_keeps_approaches_inside_it_and_says_when_too_few_are() {
    let model = calibrated();
    let req = scored_request();
    let base = AnswerSettings { num_samples: 4, ..settings(InputConvention::OpenGl) };
    let free = hands(&model, &base, &req);
    // the mean approach of the unconstrained grasps, and a cone of 60 degrees round it
    let mean: nalgebra::Vector3<f64> = free
        .grasps
        .iter()
        .map(|g| {
            approach(&g.joints.map(|p| [p.x as f32, p.y as f32, p.z as f32])).unwrap().into_inner()
        })
        .sum();
    for (direction, angle) in [(mean, 60.0), (-mean, 20.0)] {
        let cone = ApproachCone::new(direction.into(), angle).unwrap();
        let got = hands(&model, &AnswerSettings { cone, ..base.clone() }, &req);
        let c = cone.unwrap();
        assert!(got
            .grasps
            .iter()
            .all(|g| c.contains(&g.joints.map(|p| [p.x as f32, p.y as f32, p.z as f32]))));
        let scores: Vec<f32> = got.grasps.iter().map(|g| g.score).collect();
        assert!(scores.windows(2).all(|w| w[0] >= w[1]));
        match got.grasps.len() {
            4 => assert_eq!(got.message, ""),
            n => assert!(
                got.message.contains(&format!(
                    "only {n} of {} draws approach within {angle} degrees",
                    4 * 4 * CONE_DRAWS
                )),
                "{}",
                got.message
            ),
        }
    }
    let opposite = answer(
        &model,
        &AnswerSettings { cone: ApproachCone::new((-mean).into(), 5.0).unwrap(), ..base },
        &req,
    );
    assert_eq!(opposite.cone_short, 1, "a 5 degree cone opposite the usual approach is short");
}

#[test]
fn infeasible_grippers_are_marked_or_left_out() {
    let model = GraspModel::synthetic(1).unwrap();
    let req = request([0.0, 0.0, -0.5], Time::new(7, 8), InputConvention::OpenGl);
    let narrow = GripperParams::new(1e-6, 0.1, 0.05).unwrap();
    let marked = hands(
        &model,
        &AnswerSettings { gripper: narrow, ..settings(InputConvention::OpenGl) },
        &req,
    );
    assert_eq!(marked.grasps.len(), 5);
    assert!(marked.grasps.iter().all(|g| !g.gripper.feasible && g.gripper.width > 1e-6));
    let dropped = hands(
        &model,
        &AnswerSettings {
            gripper: narrow,
            drop_infeasible: true,
            ..settings(InputConvention::OpenGl)
        },
        &req,
    );
    assert!(dropped.grasps.is_empty());
    assert!(
        dropped.message.contains("5 grasps wider than gripper_max_width"),
        "{}",
        dropped.message
    );
    let wide = hands(
        &model,
        &AnswerSettings {
            drop_infeasible: true,
            gripper: GripperParams::new(10.0, 0.1, 0.05).unwrap(),
            ..settings(InputConvention::OpenGl)
        },
        &req,
    );
    assert_eq!(wide.grasps.len(), 5);
    // the gripper grasp is that of the published hand
    let g = &marked.grasps[2];
    let joints = g.joints.map(|p| [p.x as f32, p.y as f32, p.z as f32]);
    let own = gripper_grasp(&joints, &g.quality.fingertip_contact, &narrow);
    assert_eq!(g.gripper.width, own.width);
}

fn detection(id: &str, centre: [f64; 3], size: [f64; 3]) -> Detection3D {
    Detection3D {
        bbox: BoundingBox3D {
            center: Pose {
                position: Point { x: centre[0], y: centre[1], z: centre[2] },
                orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
            },
            size: Vector3 { x: size[0], y: size[1], z: size[2] },
        },
        id: id.into(),
        ..Default::default()
    }
}

fn detection_request(detections: Vec<Detection3D>) -> Request {
    let msg = Detection3DArray {
        header: Header { stamp: Time::new(30, 40), frame_id: "cam".into() },
        detections,
    };
    detection_requests(&msg, InputConvention::OpenGl, 1.0).unwrap().request(msg.header.clone())
}

#[test]
fn a_detection_batch_equals_its_objects_answered_alone() {
    let model = calibrated();
    let s = settings(InputConvention::OpenGl);
    let dets = vec![
        detection("a", [0.0, 0.0, -0.5], [0.1, 0.06, 0.04]),
        detection("b", [0.2, 0.0, -0.6], [0.05, 0.05, 0.2]),
        detection("c", [-0.1, 0.1, -0.4], [0.08, 0.08, 0.08]),
    ];
    let batch = answer(&model, &s, &detection_request(dets.clone()));
    assert_eq!(
        batch.objects.iter().map(|o| o.detection_id.as_str()).collect::<Vec<_>>(),
        ["a", "b", "c"]
    );
    for (i, d) in dets.iter().enumerate() {
        let alone = answer(
            &model,
            &AnswerSettings { seed: object_seed(s.seed, i), ..s.clone() },
            &detection_request(vec![d.clone()]),
        );
        assert_eq!(alone.objects[0], batch.objects[i], "object {i}");
    }
    // objects are independent: another object 1 leaves objects 0 and 2 as they were
    let mut changed = dets.clone();
    changed[1] = detection("b", [0.3, 0.1, -0.7], [0.02, 0.1, 0.1]);
    let other = answer(&model, &s, &detection_request(changed));
    assert_eq!((&other.objects[0], &other.objects[2]), (&batch.objects[0], &batch.objects[2]));
    assert_ne!(other.objects[1].grasps, batch.objects[1].grasps);
    // distinct objects draw distinct latents even for the same box
    let twins = answer(&model, &s, &detection_request(vec![dets[0].clone(), dets[0].clone()]));
    assert_ne!(twins.objects[0].grasps, twins.objects[1].grasps);
    let markers = answer_markers(&batch, 0.1, true);
    assert!(markers.markers.iter().any(|m| m.ns == "object_2/object_box"));
    assert_eq!(answer(&model, &s, &detection_request(Vec::new())).objects, Vec::new());
}

#[test]
fn an_answer_is_the_same_on_any_number_of_threads() {
    let model = calibrated();
    // 7 objects x 5 grasps x 4 draws: 140 rows, split by rows, objects judged by thread; one
    // object: 20 rows, by columns, its grasps judged (and refined) in one part per thread
    let dets: Vec<Detection3D> = (0..7)
        .map(|i| {
            detection(
                &format!("d{i}"),
                [0.05 * i as f64 - 0.15, 0.02, -0.5],
                [0.05, 0.08 + 0.01 * i as f64, 0.06],
            )
        })
        .collect();
    for req in [detection_request(dets.clone()), detection_request(dets[..1].to_vec())] {
        let cone = AnswerSettings {
            cone: ApproachCone::new([0.0, 0.0, -1.0], 70.0).unwrap(),
            ..settings(InputConvention::OpenGl)
        };
        let refined = AnswerSettings { refine_steps: 3, ..settings(InputConvention::OpenGl) };
        for s in [settings(InputConvention::OpenGl), cone, refined] {
            let one = answer(&model, &s, &req);
            for threads in [2, 3] {
                let many = answer_objects(
                    &model,
                    &s,
                    &req,
                    &Placement::input_frame(&req.header),
                    &mut Scratch::with_threads(threads),
                )
                .unwrap();
                assert_eq!(
                    many.objects,
                    one.objects,
                    "{threads} threads, {} objects",
                    req.objects.len()
                );
            }
        }
    }
}

#[test]
fn a_placement_moves_every_output_by_its_transform() {
    let model = calibrated();
    let s = settings(InputConvention::OpenGl);
    let req = request([0.0, 0.0, -0.5], Time::new(7, 8), InputConvention::OpenGl);
    let here = answer(&model, &s, &req);
    let t = RigidTransform {
        rotation: axis_angle_to_rotation([0.3, -1.2, 0.5]),
        translation: nalgebra::Vector3::new(0.4, -0.2, 1.1),
    };
    let placement = Placement { frame_id: "base_link".into(), output_from_input: Some(t) };
    let there = answer_objects(&model, &s, &req, &placement, &mut Scratch::default()).unwrap();
    let (a, b) = (&here.objects[0], &there.objects[0]);
    assert_eq!(b.header, Header { stamp: req.header.stamp, frame_id: "base_link".into() });
    let moved = |p: &Point| t.rotation * nalgebra::Vector3::new(p.x, p.y, p.z) + t.translation;
    let near = |u: nalgebra::Vector3<f64>, p: &Point| {
        (u - nalgebra::Vector3::new(p.x, p.y, p.z)).norm() < 1e-5
    };
    for (g, h) in a.grasps.iter().zip(&b.grasps) {
        assert_eq!((g.sample_index, g.score, g.quality), (h.sample_index, h.score, h.quality));
        assert!(g.joints.iter().zip(&h.joints).all(|(p, q)| near(moved(p), q)));
        assert!(near(moved(&g.gripper.pose.position), &h.gripper.pose.position));
        let wrist_rest = |x: &HandGrasp| {
            nalgebra::Vector3::new(
                x.joints[0].x - x.mano_trans.x,
                x.joints[0].y - x.mano_trans.y,
                x.joints[0].z - x.mano_trans.z,
            )
        };
        assert!(
            (wrist_rest(g) - wrist_rest(h)).norm() < 1e-5,
            "the MANO translation follows the wrist"
        );
    }
    assert!(here.corners[0].iter().zip(&there.corners[0]).all(|(p, q)| near(moved(p), q)));
}

#[test]
fn markers_follow_stamp_time_not_arrival() {
    let at_ms = |ms: i64| Time::new((ms / 1000) as i32, ((ms % 1000) * 1_000_000) as u32);
    let mut throttle = MarkerThrottle::new(10.0);
    let drawn: Vec<i64> = (0..50).map(|i| i * 7).filter(|&ms| throttle.admit(at_ms(ms))).collect();
    assert_eq!(drawn, vec![0, 105, 210, 315]); // each the first at least 99 ms after the last drawn
    assert!(throttle.admit(at_ms(5)), "a stamp from before (a bag played again) draws at once");
    let mut video = MarkerThrottle::new(30.0);
    let all_frames = (0..90)
        .all(|i| video.admit(Time::new(i / 30, ((i % 30) as i64 * 1_000_000_000 / 30) as u32)));
    assert!(all_frames, "30 fps stamps all get markers at 30 Hz");
    let mut every = MarkerThrottle::new(0.0);
    assert!(
        (0..10).all(|_| every.admit(at_ms(1))),
        "0 draws every answer, even for repeated stamps"
    );
}
