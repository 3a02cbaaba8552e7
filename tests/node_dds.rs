//! The node over DDS on loopback: a Rust client publishes pose + box pairs, the node (running in
//! this process) answers, the client receives. Every test has its own ROS domain.

mod node_support;

use std::time::Duration;

use grasp_pose_gen::model::kernels::Scratch;
use grasp_pose_gen::ros::answer::messages::pair_answer;
use grasp_pose_gen::ros::answer::{answer_objects, Placement, Request};
use grasp_pose_gen::ros::diagnostics::reasons::DropReason;
use grasp_pose_gen::ros::diagnostics::reasons::Reason;
use grasp_pose_gen::ros::input::validate::build_condition;
use grasp_pose_gen::ros::msgs::*;
use grasp_pose_gen::ros::node::{answer_settings, load_model};
use grasp_pose_gen::ros::params::InputConvention;
use grasp_pose_gen::sampler::DEFAULT_OVERSAMPLE;
use node_support::*;

const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);

#[test]
fn a_pair_is_answered_with_every_sample_and_its_markers() {
    let node =
        start_node(150, &["-p", "num_samples:=4", "-p", "mano_betas:=[1,2,3,4,5,6,7,8,9,10]"]);
    let client = test_client(150);
    warm_up(&client);
    let t = Time::new(FIRST_STAMP, 123_456_789);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    let hands = client.wait_for(t, ANSWER_TIMEOUT).expect("an answer");
    assert_eq!(hands.header, good_pose(t).header);
    assert_eq!(hands.object_name, "006_mustard_bottle");
    assert_eq!(hands.model_id, "synthetic-cvae_02_3-seed5");
    let idx: Vec<u32> = hands.grasps.iter().map(|g| g.sample_index).collect();
    assert_eq!(idx, vec![0, 1, 2, 3]);
    assert_eq!(hands.grasps[3].mano_betas, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
    let markers = client.wait_for_markers(t, ANSWER_TIMEOUT).expect("markers");
    assert_eq!(markers.markers.len(), 3 * 4 + 1); // skeleton, joints and gripper per grasp, the box
    assert!(markers.markers.iter().all(|m| m.header.frame_id == "camera"));
    assert_eq!(markers.markers[6].ns, "grasp_3");
    let c = node.stop();
    assert!(c.published >= 2 && c.invalid_total() == 0, "{c:?}");
}

/// What the node must answer for `t`, computed here without DDS.
fn expected(seed: u64, num_samples: usize, oversample: usize, t: Time) -> HandGraspArray {
    let params = grasp_pose_gen::ros::params::NodeParams {
        model_path: model_dir(),
        seed,
        num_samples,
        oversample,
        ..Default::default()
    };
    let model = load_model(&params).unwrap();
    let (pose, object) = (good_pose(t), good_box(t));
    let condition = build_condition(&pose, &object, InputConvention::OpenGl, 0.5).unwrap();
    let settings = answer_settings(&params, &model).unwrap();
    let req = Request::pair(pose.header, &object, condition);
    pair_answer(
        &answer_objects(
            &model,
            &settings,
            &req,
            &Placement::input_frame(&req.header),
            &mut Scratch::default(),
        )
        .unwrap(),
    )
}

#[test]
fn the_answer_depends_on_seed_and_input_alone() {
    let t = stamp(FIRST_STAMP + 500);
    // a fresh node answers t first ...
    let node = start_node(151, &["-p", "seed:=42", "-p", "num_samples:=3"]);
    let client = test_client(151);
    warm_up(&client);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    let first = client.wait_for(t, ANSWER_TIMEOUT).expect("an answer");
    node.stop();
    // ... another answers other inputs before it
    let node = start_node(152, &["-p", "seed:=42", "-p", "num_samples:=3"]);
    let client = test_client(152);
    warm_up(&client);
    for k in 0..20 {
        let other = stamp(FIRST_STAMP + k);
        client
            .send(
                &pose_at([0.1, 0.0, -0.6], [1.0, 0.0, 0.0], other, "camera"),
                &box_at([0.1, 0.0, -0.6], other, "camera"),
            )
            .unwrap();
    }
    client.send(&good_pose(t), &good_box(t)).unwrap();
    let second = client.wait_for(t, ANSWER_TIMEOUT).expect("an answer");
    node.stop();
    assert_eq!(first, second);
    // and it is exactly what the model gives for that input
    assert_eq!(first, expected(42, 3, DEFAULT_OVERSAMPLE, t));
    assert_ne!(first.grasps, expected(43, 3, DEFAULT_OVERSAMPLE, t).grasps);
}

#[test]
fn with_oversampling_the_answer_is_representatives_of_more_draws() {
    let t = stamp(FIRST_STAMP + 7);
    let node = start_node(166, &["-p", "seed:=5", "-p", "num_samples:=4", "-p", "oversample:=4"]);
    let client = test_client(166);
    warm_up(&client);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    let got = client.wait_for(t, ANSWER_TIMEOUT).expect("an answer");
    node.stop();
    assert_eq!(got, expected(5, 4, 4, t));
    let independent = expected(5, 4, 1, t);
    assert_eq!(got.grasps[0], independent.grasps[0], "sample 0 is the first draw either way");
    assert_ne!(got.grasps, independent.grasps);
}

/// Sends `bad`, then a good pair; the good one must be answered and the bad one not.
fn rejects_and_keeps_answering(
    domain: u16,
    extra: &[&str],
    bad: impl FnOnce(&TestClient, Time),
) -> grasp_pose_gen::ros::diagnostics::stats::Counters {
    let node = start_node(domain, extra);
    let client = test_client(domain);
    warm_up(&client);
    let t_bad = stamp(FIRST_STAMP);
    bad(&client, t_bad);
    let t_good = stamp(FIRST_STAMP + 10);
    client.send(&good_pose(t_good), &good_box(t_good)).unwrap();
    let answers = client.collect_hands(Duration::from_millis(500), ANSWER_TIMEOUT);
    assert!(
        answers.iter().any(|a| a.header.stamp == t_good),
        "the good pair after the bad input got no answer: {:?}",
        answers.iter().map(|a| a.header.stamp).collect::<Vec<_>>()
    );
    assert!(answers.iter().all(|a| a.header.stamp != t_bad), "the bad input was answered");
    node.stop()
}

#[test]
fn non_finite_values_are_rejected() {
    let c = rejects_and_keeps_answering(153, &["-p", "sync_timeout:=0.3"], |client, t| {
        let mut p = good_pose(t);
        p.pose.position.x = f64::NAN;
        client.send(&p, &good_box(t)).unwrap();
        let t2 = Time::new(t.sec, 5);
        let mut b = good_box(t2);
        b.corners[6].y = f64::INFINITY;
        client.send(&good_pose(t2), &b).unwrap();
        let t3 = Time::new(t.sec, 9);
        let mut p = good_pose(t3);
        p.pose.orientation.z = f64::NEG_INFINITY;
        client.send(&p, &good_box(t3)).unwrap();
        std::thread::sleep(Duration::from_millis(600));
    });
    assert_eq!(c.invalid_for(Reason::NonFinite), 3, "{c:?}");
    // the good partners of the bad messages wait in vain and are dropped
    assert_eq!(c.dropped_for(DropReason::UnpairedTimeout), 3, "{c:?}");
}

#[test]
fn zero_quaternions_are_rejected() {
    let c = rejects_and_keeps_answering(154, &[], |client, t| {
        let mut p = good_pose(t);
        p.pose.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        client.send(&p, &good_box(t)).unwrap();
    });
    assert_eq!(c.invalid_for(Reason::ZeroQuaternion), 1, "{c:?}");
}

#[test]
fn non_unit_quaternions_are_normalised_and_answered() {
    let node = start_node(155, &["-p", "num_samples:=2"]);
    let client = test_client(155);
    warm_up(&client);
    let t = stamp(FIRST_STAMP);
    let mut p = good_pose(t);
    let q = &mut p.pose.orientation;
    (q.x, q.y, q.z, q.w) = (q.x * 3.0, q.y * 3.0, q.z * 3.0, q.w * 3.0);
    client.send(&p, &good_box(t)).unwrap();
    let a = client.wait_for(t, ANSWER_TIMEOUT).expect("a normalised quaternion is answered");
    let want = expected(0, 2, DEFAULT_OVERSAMPLE, t);
    let worst = a
        .grasps
        .iter()
        .zip(&want.grasps)
        .flat_map(|(x, y)| x.joints.iter().zip(&y.joints))
        .map(|(p, q)| (p.x - q.x).abs().max((p.y - q.y).abs()).max((p.z - q.z).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-5, "answer differs from the unit quaternion's by {worst}");
    let c = node.stop();
    assert_eq!(c.normalised_quaternions, 1);
    assert_eq!(c.invalid_total(), 0);
}

#[test]
fn degenerate_boxes_are_rejected() {
    let c = rejects_and_keeps_answering(156, &[], |client, t| {
        let mut b = good_box(t);
        b.corners = [b.corners[0]; 8];
        client.send(&good_pose(t), &b).unwrap();
        let t2 = Time::new(t.sec, 1);
        let mut flat = good_box(t2);
        flat.corners.iter_mut().for_each(|c| c.z = CENTRE[2]);
        client.send(&good_pose(t2), &flat).unwrap();
    });
    assert_eq!(c.invalid_for(Reason::DegenerateBox), 2, "{c:?}");
}

#[test]
fn boxes_far_from_the_pose_are_rejected() {
    let c = rejects_and_keeps_answering(157, &["-p", "max_box_offset:=0.3"], |client, t| {
        client
            .send(&good_pose(t), &box_at([CENTRE[0] + 0.5, CENTRE[1], CENTRE[2]], t, "camera"))
            .unwrap();
    });
    assert_eq!(c.invalid_for(Reason::BoxTooFar), 1, "{c:?}");
}

#[test]
fn pose_and_box_in_different_frames_are_rejected() {
    let c = rejects_and_keeps_answering(158, &[], |client, t| {
        client.send(&good_pose(t), &box_at(CENTRE, t, "other_camera")).unwrap();
    });
    assert_eq!(c.invalid_for(Reason::FrameMismatch), 1, "{c:?}");
}

#[test]
fn a_stamp_sent_again_is_answered_again_and_small_reordering_is_paired() {
    let node = start_node(159, &[]);
    let client = test_client(159);
    warm_up(&client);
    let (t1, t0) =
        (stamp(FIRST_STAMP + 1), Time::from_nanos(stamp(FIRST_STAMP + 1).as_nanos() - 5_000_000));
    client.send(&good_pose(t1), &good_box(t1)).unwrap();
    let first = client.wait_for(t1, ANSWER_TIMEOUT).expect("answered");
    client.send(&good_pose(t1), &good_box(t1)).unwrap(); // the same stamp again
    let again = client.wait_for(t1, ANSWER_TIMEOUT).expect("a stamp sent again is answered again");
    assert_eq!(again.grasps, first.grasps, "the same input gets the same grasps");
    // a box before its pose, 5 ms before the newest stamp: still paired
    client.boxes.publish(good_box(t0)).unwrap();
    client.pose.publish(good_pose(t0)).unwrap();
    assert!(client.wait_for(t0, ANSWER_TIMEOUT).is_some(), "a slightly older pair is answered");
    let c = node.stop();
    assert_eq!((c.invalid_total(), c.dropped_total(), c.time_jumps), (0, 0, 0), "{c:?}");
}

/// Three passes of the same 2.25 s of stamps, as `ros2 bag play --loop` sends them: every pass is
/// answered in full, with the first pass's grasps, and each restart is one time jump.
#[test]
fn a_looped_replay_is_answered_on_every_pass() {
    let node = start_node(167, &[]);
    let client = test_client(167);
    warm_up(&client);
    let stamps: Vec<Time> = (0..10)
        .map(|k| Time::from_nanos(stamp(FIRST_STAMP).as_nanos() + 250_000_000 * k))
        .collect();
    let mut passes = Vec::new();
    for _ in 0..3 {
        let mut answers = Vec::new();
        for &t in &stamps {
            client.send(&good_pose(t), &good_box(t)).unwrap();
            answers.push(
                client
                    .wait_for(t, ANSWER_TIMEOUT)
                    .unwrap_or_else(|| panic!("pass {}: no answer for {t}", passes.len() + 1))
                    .grasps,
            );
        }
        passes.push(answers);
    }
    assert!(
        passes[1] == passes[0] && passes[2] == passes[0],
        "every pass gets the first pass's grasps"
    );
    let c = node.stop();
    assert_eq!(c.time_jumps, 2, "{c:?}");
    assert_eq!((c.invalid_total(), c.dropped_total()), (0, 0), "{c:?}");
}

#[test]
fn a_jump_back_in_time_clears_the_waiting_messages() {
    restart_after_a_waiting_late_pose(168, |client, restart| {
        client.send(&good_pose(restart), &good_box(restart)).unwrap()
    });
}

#[test]
fn a_box_that_overtakes_its_pose_across_a_jump_still_pairs() {
    // what a looped bag can deliver: the new pass's box before its pose, so that the pose is the
    // message that shows the jump (CI once saw this order in the test above)
    restart_after_a_waiting_late_pose(173, |client, restart| {
        client.boxes.publish(good_box(restart)).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        client.pose.publish(good_pose(restart)).unwrap();
    });
}

/// A pose 100 s ahead waits for a box that never comes; then `send_restart` sends the pair of the
/// first stamp again. That pair is answered, and the late pose alone is dropped for the jump.
fn restart_after_a_waiting_late_pose(domain: u16, send_restart: impl Fn(&TestClient, Time)) {
    let node = start_node(domain, &["-p", "sync_timeout:=30"]);
    let client = test_client(domain);
    warm_up(&client);
    client.pose.publish(good_pose(stamp(FIRST_STAMP + 100))).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let restart = stamp(FIRST_STAMP);
    send_restart(&client, restart);
    assert!(
        client.wait_for(restart, ANSWER_TIMEOUT).is_some(),
        "pairing goes on from the new stamps"
    );
    let c = node.stop();
    assert_eq!((c.time_jumps, c.dropped_for(DropReason::TimeJump)), (1, 1), "{c:?}");
}

#[test]
fn undecodable_samples_are_counted() {
    let node = start_node(160, &[]);
    let mut client = test_client(160);
    let raw = raw_publisher::<Truncated>(&mut client, "/object/pose", type_names::pose_stamped());
    warm_up(&client);
    raw.publish(Truncated { stamp_sec: 5 }).unwrap();
    let t = stamp(FIRST_STAMP);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    assert!(client.wait_for(t, ANSWER_TIMEOUT).is_some());
    std::thread::sleep(Duration::from_millis(200));
    let c = node.stop();
    assert_eq!(c.invalid_for(Reason::Undecodable), 1, "{c:?}");
}

#[test]
fn unpaired_messages_time_out_and_are_counted() {
    let node = start_node(161, &["-p", "sync_timeout:=0.2"]);
    let client = test_client(161);
    warm_up(&client);
    let t = stamp(FIRST_STAMP);
    client.pose.publish(good_pose(t)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    // its box comes too late: it waits in its turn and times out as well
    client.boxes.publish(good_box(t)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let t2 = stamp(FIRST_STAMP + 1);
    client.send(&good_pose(t2), &good_box(t2)).unwrap();
    assert!(client.wait_for(t2, ANSWER_TIMEOUT).is_some());
    let c = node.stop();
    assert_eq!(c.dropped_for(DropReason::UnpairedTimeout), 2, "{c:?}");
}

#[test]
fn bursts_beyond_the_queues_are_counted_and_the_node_recovers() {
    let node = start_node(
        162,
        &[
            "-p",
            "queue_size:=3",
            "-p",
            "num_samples:=64",
            "-p",
            "qos_depth:=1000",
            "-p",
            "sync_timeout:=0.5",
        ],
    );
    let client = test_client(162);
    warm_up(&client);
    // poses alone overflow the pairing queue
    for k in 0..20 {
        client.pose.publish(good_pose(stamp(FIRST_STAMP + k))).unwrap();
    }
    // pairs faster than a 64-sample decode overflow the decode queue (or the pairing queues)
    for k in 100..300 {
        let t = stamp(FIRST_STAMP + k);
        client.send(&good_pose(t), &good_box(t)).unwrap();
    }
    let burst = client.collect_hands(Duration::from_millis(1000), Duration::from_secs(30));
    let t = stamp(FIRST_STAMP + 1000);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    assert!(client.wait_for(t, ANSWER_TIMEOUT).is_some(), "no answer after the burst");
    let c = node.stop();
    assert!(c.dropped_for(DropReason::QueueFull) >= 17, "{c:?}");
    // every message is accounted for: answered or dropped with a pair, or dropped alone
    let answered = burst.iter().filter(|a| a.header.stamp.sec >= FIRST_STAMP + 100).count() as u64;
    let in_pairs = 2 * (answered + c.dropped_for(DropReason::DecodeBacklog));
    let alone = c.dropped_for(DropReason::QueueFull) + c.dropped_for(DropReason::UnpairedTimeout);
    assert_eq!(in_pairs + alone, 20 + 2 * 200, "{c:?}");
    assert!(answered < 200, "the burst fitted the queues: {c:?}");
}

#[test]
fn namespace_and_remaps_move_the_topics() {
    let node = start_node(
        163,
        &["-r", "__ns:=/robot", "-r", "__node:=gen", "-r", "object/pose:=/camera/object_pose"],
    );
    let client = client_on(
        163,
        &ClientTopics {
            pose: "/camera/object_pose".into(),
            ..ClientTopics::in_namespace("/robot")
        },
        reliable(100),
    );
    warm_up(&client);
    assert_eq!(node.setup.node_fqn(), "/robot/gen");
    node.stop();
}

#[test]
fn approximate_pairing_accepts_near_stamps() {
    let node = start_node(164, &["-p", "sync_slop:=0.01"]);
    let client = test_client(164);
    warm_up(&client);
    let t = stamp(FIRST_STAMP);
    client.send(&good_pose(t), &good_box(Time::new(FIRST_STAMP, 4_000_000))).unwrap();
    let a = client.wait_for(t, ANSWER_TIMEOUT).expect("paired within the slop");
    assert_eq!(a.header.stamp, t, "the answer carries the pose's header");
    let t2 = stamp(FIRST_STAMP + 1);
    client.send(&good_pose(t2), &good_box(Time::new(FIRST_STAMP + 1, 50_000_000))).unwrap();
    assert!(client.wait_for(t2, Duration::from_millis(500)).is_none(), "paired beyond the slop");
    node.stop();
}

#[test]
fn markers_are_drawn_at_most_at_their_rate_of_stamp_time_while_every_pair_is_answered() {
    let node = start_node(165, &["-p", "num_samples:=2", "-p", "markers_max_rate:=10.0"]);
    let client = test_client(165);
    warm_up(&client);
    while let Ok(Some(_)) = markers_of(&client).take() {} // the probes' markers
                                                          // 20 pairs 20 ms apart in stamp time, sent as fast as they go
    let stamps: Vec<Time> = (0..20).map(|i| Time::new(FIRST_STAMP, i * 20_000_000)).collect();
    for &t in &stamps {
        client.send(&good_pose(t), &good_box(t)).unwrap();
    }
    let hands = client.collect_hands(Duration::from_millis(500), ANSWER_TIMEOUT);
    assert_eq!(
        hands.iter().map(|h| h.header.stamp).collect::<Vec<_>>(),
        stamps,
        "every pair is answered"
    );
    let mut drawn = Vec::new();
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_millis(500) {
        match markers_of(&client).take() {
            Ok(Some((m, _))) => drawn.push(m.markers[0].header.stamp.nanosec / 1_000_000),
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    assert_eq!(drawn, vec![0, 100, 200, 300], "one MarkerArray per 100 ms of stamps");
    node.stop();
}

/// Markers are the dearest part of an answer to make, and on a robot nobody may be watching: none
/// are drawn while grasp/markers has no reader, and they come as soon as one subscribes.
#[test]
fn markers_are_drawn_only_while_someone_reads_them() {
    let node = start_node(170, &["-p", "num_samples:=2", "-p", "markers_max_rate:=0.0"]); // every answer
    let blind = NodeClient::new(
        170,
        &ClientTopics::in_namespace("/"),
        reliable(1000),
        reliable(1000),
        false,
    )
    .expect("the test client starts");
    warm_up(&blind);
    let stamps: Vec<Time> = (0..5).map(|i| Time::new(FIRST_STAMP, i * 1_000_000)).collect();
    for &t in &stamps {
        blind.send(&good_pose(t), &good_box(t)).unwrap();
    }
    assert_eq!(blind.collect_hands(Duration::from_millis(500), ANSWER_TIMEOUT).len(), stamps.len());
    let watcher = test_client(170);
    warm_up(&watcher);
    let t = Time::new(FIRST_STAMP + 1, 0);
    watcher.send(&good_pose(t), &good_box(t)).unwrap();
    assert!(
        watcher.wait_for_markers(t, ANSWER_TIMEOUT).is_some(),
        "markers once someone reads them"
    );
    let c = node.stop();
    // unread: the 5 pairs and at least the blind client's answered probe
    let unread = stamps.len() as u64 + 1;
    assert!(c.markers_drawn >= 1 && c.markers_drawn + unread <= c.published, "{c:?}");
}

/// A planner that reads slowly beside one that keeps up (both reliable): the fast one gets every
/// answer while the slow one reads nothing, and the slow one then finds the newest answers, at
/// least its history depth of them. Neither the node nor the fast reader waits for the slow one.
#[test]
fn a_slow_reliable_subscriber_gets_its_depth_and_does_not_hold_up_the_others() {
    const SLOW_DEPTH: usize = 10;
    let node = start_node(169, &[]);
    let topics = ClientTopics::in_namespace("/");
    let fast = test_client(169);
    let slow = client_on(169, &topics, reliable(SLOW_DEPTH));
    warm_up(&fast);
    warm_up(&slow);
    while slow.hands.take().ok().flatten().is_some() {} // the probes' answers
    let stamps: Vec<Time> = (0..200)
        .map(|k| Time::from_nanos(stamp(FIRST_STAMP).as_nanos() + 10_000_000 * k))
        .collect();
    for &t in &stamps {
        client_send_and_wait(&fast, t);
    }
    // what the slow reader holds, once the last answer reached it too
    let (mut late, last) = (Vec::new(), stamps[stamps.len() - 1]);
    let deadline = std::time::Instant::now() + ANSWER_TIMEOUT;
    while late.last() != Some(&last) && std::time::Instant::now() < deadline {
        match slow.hands.take() {
            Ok(Some((m, _))) => late.push(m.header.stamp),
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    // the newest answers, in order, at least as many as its depth (a RustDDS reader keeps some
    // more than its KeepLast depth until they are taken; an rclpy one keeps exactly that many)
    assert!(
        late.len() >= SLOW_DEPTH,
        "the slow reader holds {} answers, fewer than its depth {SLOW_DEPTH}",
        late.len()
    );
    assert_eq!(
        late,
        stamps[stamps.len() - late.len()..],
        "the slow reader holds the newest answers, in order"
    );
    let c = node.stop();
    assert_eq!((c.invalid_total(), c.dropped_total()), (0, 0), "{c:?}");
}

/// Sends one pair and waits for its answer: the fast reader keeps up with every one.
fn client_send_and_wait(client: &TestClient, t: Time) {
    client.send(&good_pose(t), &good_box(t)).unwrap();
    assert!(
        client.wait_for(t, ANSWER_TIMEOUT).is_some(),
        "the fast reader got no answer for {t:?} while the slow one read nothing"
    );
}
