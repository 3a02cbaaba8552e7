//! Hostile bytes for what the node reads from outside (issue 17, item 4): the CDR payload of every
//! input message type, decoded the way the node's subscriptions decode it, and the node over DDS
//! counting garbage as undecodable; the params file; the `--ros-args` command line. Each input
//! must give an error or a value, never a panic.

mod hostile_support;
mod node_support;

use std::fmt::Debug;
use std::time::Duration;

use grasp_pose_gen::ros::diagnostics::reasons::Reason;
use grasp_pose_gen::ros::graph::args::parse_ros_args;
use grasp_pose_gen::ros::msgs::*;
use grasp_pose_gen::ros::params::{parse_params_yaml, NodeParams};
use hostile_support::*;
use node_support::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rustdds::no_key::DeserializerAdapter;
use rustdds::serialization::to_writer_with_rep_id;
use rustdds::{CDRDeserializerAdapter, RepresentationIdentifier};
use serde::de::DeserializeOwned;
use serde::{Serialize, Serializer};

/// The representations a DDS reader accepts for these types (rustdds's CDR adapter).
const REPRESENTATIONS: [RepresentationIdentifier; 3] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::PL_CDR_LE,
];

/// Decodes a sample as the node's subscription does: ros2-client's reader hands the payload and
/// the representation it arrived in to rustdds's CDR adapter; an error is an undecodable sample.
fn decode<T: DeserializeOwned + 'static>(
    bytes: &[u8],
    rep: RepresentationIdentifier,
) -> Result<T, String> {
    CDRDeserializerAdapter::<T>::from_bytes(bytes, rep).map_err(|e| format!("{e:?}"))
}

/// One input type of the node: valid samples of it, encoded in each representation, and its
/// decoder.
struct InputType {
    name: &'static str,
    valid: Vec<(RepresentationIdentifier, Vec<u8>)>,
    decode: fn(&[u8], RepresentationIdentifier) -> Result<(), String>,
}

impl InputType {
    /// The samples, checked to decode back to themselves in every representation.
    fn of<T: Serialize + DeserializeOwned + PartialEq + Debug + 'static>(
        name: &'static str,
        samples: &[T],
    ) -> InputType {
        let mut valid = Vec::new();
        for sample in samples {
            for rep in REPRESENTATIONS {
                let mut bytes = Vec::new();
                to_writer_with_rep_id(&mut bytes, sample, rep).unwrap();
                assert_eq!(&decode::<T>(&bytes, rep).unwrap(), sample, "{name} in {rep:?}");
                valid.push((rep, bytes));
            }
        }
        InputType { name, valid, decode: |bytes, rep| decode::<T>(bytes, rep).map(drop) }
    }
}

/// Every input type of the node, each with a few valid samples: adding a type is one line here.
fn input_types() -> Vec<InputType> {
    let t = Time::new(FIRST_STAMP, 123_456_789);
    let mut long_names = good_box(t);
    long_names.header.frame_id = "camera_color_optical_frame".repeat(4);
    long_names.object_name = String::new();
    let header = Header { stamp: t, frame_id: "camera".into() };
    let detections = Detection3DArray {
        header: header.clone(),
        detections: vec![detection(&header, "mug", "d0"), detection(&header, "", "")],
    };
    let edge = |parent: &str, child: &str| TransformStamped {
        header: Header { stamp: t, frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 { x: 0.1, y: -0.2, z: 0.3 },
            rotation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 },
        },
    };
    let request = GenerateGraspsRequest {
        detections: detections.clone(),
        num_samples: 4,
        use_seed: true,
        seed: u64::MAX,
        target_frame: "base_link".into(),
        approach_direction: Vector3 { x: 0.0, y: 0.0, z: -1.0 },
        approach_max_angle: 45.0,
    };
    vec![
        InputType::of(
            "geometry_msgs/PoseStamped",
            &[good_pose(t), pose_at(CENTRE, [0.0; 3], Time::new(-1, 0), "")],
        ),
        InputType::of("grasp_pose_msgs/ObjectBox", &[good_box(t), long_names]),
        InputType::of("vision_msgs/Detection3DArray", &[detections, Detection3DArray::default()]),
        InputType::of(
            "tf2_msgs/TFMessage",
            &[TFMessage {
                transforms: vec![edge("base_link", "camera"), edge("world", "base_link")],
            }],
        ),
        InputType::of(
            "grasp_pose_msgs/GenerateGrasps_Request",
            &[request, GenerateGraspsRequest::default()],
        ),
    ]
}

/// A detection of a box 6 x 8 x 20 cm, 60 cm in front of the camera, with one hypothesis when
/// `class_id` is not empty.
fn detection(header: &Header, class_id: &str, id: &str) -> Detection3D {
    let results = if class_id.is_empty() {
        Vec::new()
    } else {
        vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: class_id.into(), score: 0.9 },
            pose: PoseWithCovariance::default(),
        }]
    };
    Detection3D {
        header: header.clone(),
        results,
        bbox: BoundingBox3D {
            center: Pose {
                position: Point { x: 0.05, y: -0.02, z: -0.6 },
                orientation: Quaternion { x: 0.0, y: 0.6, z: 0.0, w: 0.8 },
            },
            size: Vector3 { x: 0.06, y: 0.08, z: 0.2 },
        },
        id: id.into(),
    }
}

/// Decodes `bytes` as `ty`, failing the test on a panic; true when it decoded.
fn decodes(ty: &InputType, rep: RepresentationIdentifier, case: &str, bytes: &[u8]) -> bool {
    let what = format!("{} in {rep:?}, {case}", ty.name);
    no_panic(&what, || (ty.decode)(bytes, rep)).is_ok()
}

#[test]
fn every_input_type_decodes_hostile_payloads_or_reports_them_undecodable() {
    let mut rng = rng(10);
    for ty in input_types() {
        let mut cases = 0;
        for (rep, bytes) in &ty.valid {
            for (len, prefix) in truncations(bytes) {
                assert!(
                    !decodes(&ty, *rep, &format!("first {len} bytes"), prefix),
                    "{}: a {len}-byte prefix decoded",
                    ty.name
                );
                cases += 1;
            }
            for (at, bit, flipped) in bit_flips(bytes) {
                decodes(&ty, *rep, &format!("bit {bit} of byte {at} flipped"), &flipped);
                cases += 1;
            }
            for _ in 0..1000 {
                let (what, mutated) = mutate(bytes, &mut rng);
                decodes(&ty, *rep, &what, &mutated);
                cases += 1;
            }
        }
        for rep in REPRESENTATIONS {
            for _ in 0..3000 {
                let garbage = random_bytes(&mut rng, 400);
                decodes(&ty, rep, &format!("{} random bytes", garbage.len()), &garbage);
                cases += 1;
            }
        }
        report(&format!("CDR decoder, {}: every truncation and bit flip of {} valid payloads, random mutations and random bytes", ty.name, ty.valid.len()), cases);
    }
}

/// Bytes published as they are: a tuple of bytes has no length prefix in CDR.
#[derive(Debug)]
struct RawPayload(Vec<u8>);

impl Serialize for RawPayload {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

/// Payloads the node cannot decode as `ty` (a publisher writes little-endian CDR): truncations
/// and mutations of a valid one, and random bytes. Their lengths are multiples of 4, as DDS pads
/// a payload to one (with zeros that might make it decodable).
fn undecodable(ty: &InputType, rng: &mut rand_chacha::ChaCha8Rng, n: usize) -> Vec<Vec<u8>> {
    let rep = RepresentationIdentifier::CDR_LE;
    let valid = &ty.valid.iter().find(|(r, _)| *r == rep).unwrap().1;
    let mut out = Vec::new();
    while out.len() < n {
        let candidate = match out.len() % 3 {
            0 => valid[..rng.gen_range(1..valid.len())].to_vec(),
            1 => mutate(valid, rng).1,
            _ => random_bytes(rng, 200),
        };
        let candidate = &candidate[..candidate.len() / 4 * 4];
        if !candidate.is_empty() && (ty.decode)(candidate, rep).is_err() {
            out.push(candidate.to_vec());
        }
    }
    out
}

#[test]
fn garbage_under_the_real_type_names_is_counted_undecodable_and_the_node_keeps_answering() {
    let node = start_node(190, &[]);
    let mut client = test_client(190);
    let raw_pose =
        raw_publisher::<RawPayload>(&mut client, "/object/pose", type_names::pose_stamped());
    let raw_box = raw_publisher::<RawPayload>(&mut client, "/object/box", type_names::object_box());
    warm_up(&client);
    let types = input_types();
    let mut rng = rng(11);
    let (poses, boxes) =
        (undecodable(&types[0], &mut rng, 12), undecodable(&types[1], &mut rng, 12));
    for p in &poses {
        raw_pose.publish(RawPayload(p.clone())).unwrap();
    }
    for b in &boxes {
        raw_box.publish(RawPayload(b.clone())).unwrap();
    }
    let t = stamp(FIRST_STAMP);
    client.send(&good_pose(t), &good_box(t)).unwrap();
    assert!(
        client.wait_for(t, Duration::from_secs(5)).is_some(),
        "no answer to a good pair after the garbage"
    );
    // the garbage came from other writers: give what is still on its way time to arrive
    std::thread::sleep(Duration::from_millis(300));
    let c = node.stop();
    assert_eq!(c.invalid_for(Reason::Undecodable), (poses.len() + boxes.len()) as u64, "{c:?}");
    report(
        "node over DDS, undecodable payloads under the real type names",
        poses.len() + boxes.len(),
    );
}

const NODE: &str = "/grasp_pose_gen";
const SOURCE: &str = "hostile.yaml";

/// The shipped params file, and the same parameters in the other shapes a params file takes.
fn params_files() -> Vec<String> {
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/params/grasp_pose_gen.yaml"))
            .unwrap();
    vec![
        shipped,
        "grasp_pose_gen:\n  ros__parameters:\n    num_samples: 8\n    seed: 3\n    sync_slop: 0.01\n    mano_betas: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n".into(),
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    other_node_param: 1\n/grasp_pose_gen:\n  ros__parameters:\n    log_level: debug\n    qos_reliability: best_effort\n".into(),
        "{/grasp_pose_gen: {ros__parameters: {input_convention: optical, queue_size: 100, stats_period: 0}}}\n".into(),
    ]
}

/// Text that makes YAML mean something else: structure, types, extremes, anchors and tags.
const YAML_TOKENS: [&str; 40] = [
    ":",
    "- ",
    "[",
    "]",
    "{",
    "}",
    ",",
    "'",
    "\"",
    "#",
    "&a ",
    "*a",
    "!!binary ",
    "!!str ",
    "|",
    ">",
    "\n",
    "\t",
    "  ",
    "~",
    "null",
    ".inf",
    "-.inf",
    ".nan",
    "1e400",
    "-1",
    "0",
    "18446744073709551616",
    "99999999999999999999999",
    "true",
    "yes",
    "0x1F",
    "0o17",
    "1_000",
    "ros__parameters",
    "/**",
    "*",
    "é",
    "\u{0}",
    "---\n",
];

/// One random textual mutation of a params file.
fn mutate_yaml(text: &str, rng: &mut rand_chacha::ChaCha8Rng) -> (String, String) {
    let mut lines: Vec<&str> = text.lines().collect();
    let k = rng.gen_range(0..lines.len());
    match rng.gen_range(0..5) {
        0 => {
            lines.remove(k);
            (format!("line {k} deleted"), lines.join("\n"))
        }
        1 => {
            let j = rng.gen_range(0..lines.len());
            lines.swap(k, j);
            (format!("lines {k} and {j} swapped"), lines.join("\n"))
        }
        2 => {
            let line = lines[k];
            lines.insert(k, line);
            (format!("line {k} repeated"), lines.join("\n"))
        }
        3 => {
            let at = rng.gen_range(0..=text.len());
            let at = (0..=at).rev().find(|&i| text.is_char_boundary(i)).unwrap();
            let token = YAML_TOKENS.choose(rng).unwrap();
            (
                format!("{token:?} inserted at {at}"),
                format!("{}{token}{}", &text[..at], &text[at..]),
            )
        }
        _ => {
            let (what, bytes) = mutate(text.as_bytes(), rng);
            (what, String::from_utf8_lossy(&bytes).into_owned())
        }
    }
}

/// Reads a params file as the node does; a failure must name the file.
fn read_params(case: &str, text: &str, node: &str) -> bool {
    let result = no_panic(&case, || {
        parse_params_yaml(text, node, SOURCE).and_then(|o| NodeParams::from_overrides(&o))
    });
    match result {
        Ok(_) => true,
        Err(e) => {
            let msg = format!("{e:#}");
            assert!(msg.contains(SOURCE), "{case}: the error does not name the file: {msg}");
            false
        }
    }
}

#[test]
fn mutated_params_files_are_parameters_or_errors_naming_the_file() {
    let mut rng = rng(12);
    let (mut cases, mut accepted) = (0, 0);
    for (f, text) in params_files().iter().enumerate() {
        assert!(read_params(&format!("file {f}"), text, NODE), "file {f} as written must be read");
        for (len, _) in text.char_indices() {
            accepted +=
                read_params(&format!("file {f}, first {len} bytes"), &text[..len], NODE) as usize;
            cases += 1;
        }
        for _ in 0..1500 {
            let (what, mutated) = mutate_yaml(text, &mut rng);
            for node in [NODE, "/robot/grasp_pose_gen"] {
                accepted +=
                    read_params(&format!("file {f}, {what}, node {node}"), &mutated, node) as usize;
                cases += 1;
            }
        }
    }
    assert!(
        accepted > 0 && accepted < cases,
        "{accepted} of {cases} mutated params files were accepted"
    );
    report(
        &format!(
            "params file, every truncation and seeded mutations of 4 files ({accepted} accepted)"
        ),
        cases,
    );
}

#[test]
fn crafted_params_files_are_refused_or_read_without_blowing_up() {
    // deeper than serde_yaml's recursion limit (deeper still takes quadratic time: see below)
    let deep_list = format!("a: {}{}", "[".repeat(2_000), "]".repeat(2_000));
    let deep_map = format!("{}1{}", "{a: ".repeat(2_000), "}".repeat(2_000));
    let mut laughs = String::from("a: &a [x, x, x, x, x, x, x, x, x, x]\n");
    for k in 1..12 {
        let prev = (b'a' + k - 1) as char;
        let this = (b'a' + k) as char;
        laughs += &format!("{this}: &{this} [*{prev}, *{prev}, *{prev}, *{prev}, *{prev}, *{prev}, *{prev}, *{prev}, *{prev}, *{prev}]\n");
    }
    let section = |params: &str| format!("/grasp_pose_gen:\n  ros__parameters:\n{params}");
    let cases = [
        deep_list,
        deep_map,
        laughs.clone(),
        section(&format!("    mano_betas: {}\n", laughs.replace('\n', " "))),
        section("    num_samples: 1e400\n    seed: 18446744073709551616\n"),
        section("    mano_betas: [.nan, .inf, -.inf, 1e400, 0, 0, 0, 0, 0, 0]\n"),
        section(&format!("    model_path: {}\n", "x".repeat(1 << 20))),
        section("    num_samples: !!binary aGVsbG8=\n"),
        section("    queue_size: -9223372036854775808\n    qos_depth: 9223372036854775807\n"),
        format!("{}:\n  ros__parameters:\n    seed: 1\n", "/x".repeat(10_000)),
        // `**` spans any number of name tokens: 40 of them against a one-token node name
        format!("{}/no_such_node:\n  ros__parameters:\n    seed: 1\n", "/**".repeat(40)),
        "---\na: 1\n---\nb: 2\n".into(),
        "\u{feff}/grasp_pose_gen:\n  ros__parameters: {}\n".into(),
        String::new(),
    ];
    for (k, text) in cases.iter().enumerate() {
        read_params(&format!("crafted file {k}"), text, NODE);
    }
    report("params file, crafted (deep nesting, alias bombs, extremes, tags)", cases.len());
}

/// Reads a params file in a thread; true if it was read (or refused) within `limit`.
fn read_within(what: &'static str, text: String, limit: Duration) -> bool {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(read_params(what, &text, NODE)));
    rx.recv_timeout(limit).is_ok()
}

#[test]
/// Found two hangs once: `*`s tried every split of the node name, and deep flow nesting took the
/// YAML parser minutes.
fn params_files_with_many_wildcards_or_deep_nesting_are_read_in_reasonable_time() {
    let limit = Duration::from_secs(20);
    let stars = format!("/{}x:\n  ros__parameters:\n    seed: 1\n", "*".repeat(40));
    assert!(
        read_within("a token of 40 `*`", stars, limit),
        "a section name of 40 `*` is matched against {NODE} for ever"
    );
    let deep = format!("a: {}{}", "[".repeat(100_000), "]".repeat(100_000));
    assert!(
        read_within("100 000 nested lists", deep, limit),
        "a params file of 100 000 nested lists takes minutes"
    );
}

/// Arguments the node's command line knows, and values that stress them.
const ARG_TOKENS: [&str; 36] = [
    "--ros-args",
    "--",
    "-p",
    "--param",
    "-r",
    "--remap",
    "--params-file",
    "--log-level",
    "--disable-rosout-logs",
    "--enable-rosout-logs",
    "-e",
    "--enclave",
    "num_samples:=8",
    "num_samples:=-1",
    "seed:=1e400",
    "mano_betas:=[1,2]",
    "model_path:=",
    ":=",
    "a:=b:=c",
    "__ns:=/robot",
    "__ns:=",
    "__ns:=//",
    "__node:=gen",
    "__node:=",
    "gen:__ns:=/x",
    "object/pose:=/cam/pose",
    "~/x:=y",
    "/:=/",
    "log_level:=debug",
    "info",
    "gen:=warn",
    "x",
    "",
    "é:=ü",
    "[[[[",
    "*:=*",
];

fn arg_lists(dir: &std::path::Path) -> Vec<Vec<String>> {
    let good = dir.join("good.yaml");
    std::fs::write(&good, &params_files()[1]).unwrap();
    let s = |v: &[&str]| v.iter().map(|a| a.to_string()).collect::<Vec<_>>();
    vec![
        s(&[
            "--ros-args",
            "-p",
            "num_samples:=8",
            "-r",
            "__ns:=/robot",
            "-r",
            "__node:=gen",
            "-r",
            "object/pose:=/cam/pose",
        ]),
        s(&[
            "--ros-args",
            "--params-file",
            &good.display().to_string(),
            "--log-level",
            "debug",
            "--disable-rosout-logs",
            "--",
        ]),
        s(&[
            "--ros-args",
            "-r",
            "gen:__ns:=/x",
            "--param",
            "mano_betas:=[1,2,3,4,5,6,7,8,9,10]",
            "--remap",
            "~/hands:=/out",
        ]),
    ]
}

/// One random mutation of an argument list: a token deleted, repeated, swapped, replaced, cut
/// short or given odd characters.
fn mutate_args(args: &[String], rng: &mut rand_chacha::ChaCha8Rng) -> (String, Vec<String>) {
    let mut a = args.to_vec();
    if a.is_empty() {
        let token = ARG_TOKENS.choose(rng).unwrap().to_string();
        return (format!("{token:?} given alone"), vec![token]);
    }
    let k = rng.gen_range(0..a.len());
    let what = match rng.gen_range(0..6) {
        0 => {
            a.remove(k);
            format!("argument {k} deleted")
        }
        1 => {
            a.insert(k, a[k].clone());
            format!("argument {k} repeated")
        }
        2 => {
            let j = rng.gen_range(0..a.len());
            a.swap(k, j);
            format!("arguments {k} and {j} swapped")
        }
        3 => {
            a[k] = ARG_TOKENS.choose(rng).unwrap().to_string();
            format!("argument {k} replaced by {:?}", a[k])
        }
        4 => {
            a.truncate(k);
            format!("cut after {k} arguments")
        }
        _ => {
            let odd = [":=", "/", "~", "*", "{", "}", " ", "\0", "é", "__"].choose(rng).unwrap();
            let at = (0..=a[k].len()).filter(|&i| a[k].is_char_boundary(i)).collect::<Vec<_>>();
            let at = *at.choose(rng).unwrap();
            a[k].insert_str(at, odd);
            format!("{odd:?} inserted in argument {k}")
        }
    };
    (what, a)
}

/// Parses a command line as the node does, then resolves everything the node resolves.
fn parse_args(case: &str, args: &[String]) -> bool {
    no_panic(&case, || {
        let Ok(ros) = parse_ros_args(args) else { return false };
        let _ = (ros.namespace(), ros.node_fqn(), ros.node_params());
        for topic in ["object/pose", "object/box", "grasp/hands", "~/x", "/absolute"] {
            let _ = ros.resolve_topic(topic);
        }
        true
    })
}

#[test]
fn mutated_ros_args_are_settings_or_errors() {
    let dir = std::env::temp_dir().join(format!("gpg_hostile_args_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = rng(13);
    let (mut cases, mut parsed) = (0, 0);
    for (l, args) in arg_lists(&dir).iter().enumerate() {
        assert!(parse_args(&format!("list {l}"), args), "list {l} as written must parse");
        for _ in 0..3000 {
            let (what, mut mutated) = mutate_args(args, &mut rng);
            for _ in 0..rng.gen_range(0..3) {
                mutated = mutate_args(&mutated, &mut rng).1;
            }
            parsed += parse_args(&format!("list {l}, {what} (and more)"), &mutated) as usize;
            cases += 1;
        }
    }
    for _ in 0..3000 {
        let random: Vec<String> = (0..rng.gen_range(0..12))
            .map(|_| ARG_TOKENS.choose(&mut rng).unwrap().to_string())
            .collect();
        parsed += parse_args(&format!("random arguments {random:?}"), &random) as usize;
        cases += 1;
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(parsed > 0 && parsed < cases, "{parsed} of {cases} mutated command lines parsed");
    report(&format!("--ros-args parser, seeded mutations of 3 command lines and random ones ({parsed} parsed)"), cases);
}

#[test]
fn namespaces_of_slashes_alone_are_refused() {
    for ns in ["//", "///", "////"] {
        let args: Vec<String> =
            ["--ros-args", "-r", &format!("__ns:={ns}")].iter().map(|a| a.to_string()).collect();
        let ros = parse_ros_args(&args).unwrap();
        let e = no_panic(&ns, || ros.node_fqn()).expect_err(ns);
        assert!(format!("{e:#}").contains("empty name token"), "{ns}: {e:#}");
    }
}
