//! The declarations against params files, `-p` values, the shipped params file and the README.

use super::*;

const FILE: &str = "
/**:
  ros__parameters:
    use_sim_time: false
    seed: 3
    other_nodes_param: 1
grasp_pose_gen:
  ros__parameters:
    num_samples: 4
    sync_slop: 0
    mano_betas: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9.5]
robot:
  grasp_pose_gen:
    ros__parameters:
      num_samples: 8
      input_convention: optical
";

#[test]
fn sections_match_as_rcl_matches_them() {
    let root = parse_params_yaml(FILE, "/grasp_pose_gen", "f.yaml").unwrap();
    let p = NodeParams::from_overrides(&root).unwrap();
    assert_eq!((p.seed, p.num_samples, p.input_convention), (3, 4, InputConvention::OpenGl));
    assert_eq!(p.mano_betas[9], 9.5);

    let ns = parse_params_yaml(FILE, "/robot/grasp_pose_gen", "f.yaml").unwrap();
    let p = NodeParams::from_overrides(&ns).unwrap();
    assert_eq!((p.seed, p.num_samples, p.input_convention), (3, 8, InputConvention::Optical));

    let other = parse_params_yaml(FILE, "/robot/other", "f.yaml").unwrap();
    assert_eq!(NodeParams::from_overrides(&other).unwrap().num_samples, 16);

    // a section naming this node under any namespace still catches typos
    let typo = "/**/grasp_pose_gen:\n  ros__parameters:\n    num_sampels: 4\n";
    let o = parse_params_yaml(typo, "/robot/grasp_pose_gen", "f.yaml").unwrap();
    assert!(NodeParams::from_overrides(&o).is_err());
}

#[test]
fn wildcards() {
    assert!(node_pattern_matches("/**", "/a/b/c"));
    assert!(node_pattern_matches("/**/node", "/node"));
    assert!(node_pattern_matches("/**/node", "/a/b/node"));
    assert!(node_pattern_matches("/a/*", "/a/node"));
    assert!(!node_pattern_matches("/a/*", "/a/b/node"));
    assert!(node_pattern_matches("/grasp_*", "/grasp_pose_gen"));
    assert!(!node_pattern_matches("node", "/ns/node"));
    assert!(node_pattern_matches("/**/**/a/**", "/x/a"));
    assert!(!node_pattern_matches("/**/b/**", "/x/a"));
    assert!(node_pattern_matches("/*_pose_*", "/grasp_pose_gen"));
    assert!(node_pattern_matches("/g*s*_*e*n", "/grasp_pose_gen"));
    assert!(!node_pattern_matches("/g*s*_*e*x", "/grasp_pose_gen"));
    assert!(!node_pattern_matches("/grasp_*_gen_*x", "/grasp_pose_gen"));
    assert!(node_pattern_matches("/*", "/a") && node_pattern_matches("/a*", "/a"));
}

#[test]
fn bad_values_name_the_source_and_parameter() {
    let text = "grasp_pose_gen:\n  ros__parameters:\n    num_samples: 0\n";
    let o = parse_params_yaml(text, "/grasp_pose_gen", "p.yaml").unwrap();
    let e = format!("{:#}", NodeParams::from_overrides(&o).unwrap_err());
    assert!(e.contains("p.yaml") && e.contains("num_samples") && e.contains("got 0"), "{e}");

    let text = "grasp_pose_gen:\n  ros__parameters:\n    num_sampels: 4\n";
    let o = parse_params_yaml(text, "/grasp_pose_gen", "p.yaml").unwrap();
    let e = format!("{:#}", NodeParams::from_overrides(&o).unwrap_err());
    assert!(e.contains("num_sampels") && e.contains("unknown parameter"), "{e}");

    for (name, value) in [
        ("mano_betas", "[1, 2]"),
        ("input_convention", "sideways"),
        ("qos_reliability", "maybe"),
        ("sync_timeout", "0"),
        ("sync_slop", "-1"),
        ("seed", "-1"),
        ("model_path", "3"),
        ("log_level", "loud"),
    ] {
        let o = Override {
            name: name.into(),
            value: parse_value_text(value).unwrap(),
            source: "-p".into(),
        };
        assert!(NodeParams::from_overrides(&[o]).is_err(), "{name}:={value} was accepted");
    }
}

#[test]
fn malformed_files_are_errors() {
    assert!(parse_params_yaml("a: [1", "/n", "x").is_err());
    assert!(parse_params_yaml("ros__parameters: {a: 1}", "/n", "x").is_err());
    assert!(parse_params_yaml("- 1\n- 2", "/n", "x").is_err());
    assert!(parse_params_yaml("n: 3", "/n", "x").is_err());
}

#[test]
fn nested_parameters_get_dotted_names() {
    let o = parse_params_yaml("n:\n  ros__parameters:\n    a:\n      b: 1\n", "/n", "x").unwrap();
    assert_eq!(o[0].name, "a.b");
}

#[test]
fn every_default_meets_its_own_rule_and_reads_back() {
    for (spec, (name, value)) in PARAMETERS.iter().zip(NodeParams::default().to_ros_parameters()) {
        assert_eq!(spec.name, name);
        let text = yaml_value(&value);
        let o = Override {
            name: name.into(),
            value: parse_value_text(&text).unwrap(),
            source: "default".into(),
        };
        let back = NodeParams::from_overrides(&[o])
            .unwrap_or_else(|e| panic!("{name}'s default {text} is refused: {e}"));
        assert_eq!(back, NodeParams::default(), "{name}: {text} does not read back as the default");
        assert!(
            !spec.description.is_empty() && !spec.description.contains('\n'),
            "{name}: one line of description"
        );
    }
}

/// The file a user copies from, as the declarations write it.
#[test]
fn the_shipped_params_file_is_the_declarations() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("params/grasp_pose_gen.yaml");
    let shipped = std::fs::read_to_string(&path).unwrap();
    assert!(
        shipped == params_file_text(),
        "{} differs from the parameter declarations in src/ros/params/mod.rs; rewrite it with\n  target/release/grasp_pose_gen params --yaml > params/grasp_pose_gen.yaml",
        path.display()
    );
    let o = parse_params_yaml(&shipped, "/robot/grasp_pose_gen", "shipped").unwrap();
    assert_eq!(o.len(), PARAMETERS.len());
    assert_eq!(NodeParams::from_overrides(&o).unwrap(), NodeParams::default());
}

#[test]
fn the_readme_table_is_the_declarations() {
    let readme =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
            .unwrap();
    assert!(
        readme.contains(&markdown_table()),
        "README.md's parameter table differs from the declarations in src/ros/params/mod.rs; print it with\n  target/release/grasp_pose_gen params --markdown"
    );
}

#[test]
fn rules_describe_what_they_accept() {
    assert_eq!(spec("num_samples").unwrap().rule.accepted(), "1 to 1024");
    assert_eq!(spec("input_convention").unwrap().rule.accepted(), "opengl | optical");
    assert_eq!(spec("sync_timeout").unwrap().rule.accepted(), "> 0");
    assert_eq!(spec("mano_betas").unwrap().rule.ros_type(), "double array");
    assert!(spec("no_such").is_none());
}
