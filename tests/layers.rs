//! The layer map of `src/lib.rs`, checked: every `crate::` path in a module names a module of its
//! own layer or of one below it. A new upward import (say `data` reaching into `model_dir`, or the
//! model math into `ros`) fails here with the file and the line.

use std::collections::BTreeMap;
use std::path::Path;

/// Top-level modules, bottom up: a module may use its own layer and the layers before it.
const LAYERS: &[&[&str]] = &[
    &["layout", "geometry", "locks"],
    &["model", "data"],
    &["model_dir"],
    &["sampler", "train", "eval", "plot", "quality", "gripper"],
    &["ros"],
    &["bench"],
    &["cli"],
];

/// `model` and `data` share a layer but stay apart: the network math knows no data set and the
/// data reading knows no network.
const APART: &[(&str, &str)] = &[("model", "data"), ("data", "model")];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Every `crate::name` in `text`, with its line number.
fn crate_paths(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(at) = rest.find("crate::") {
            let tail = &rest[at + "crate::".len()..];
            let name: String =
                tail.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
            if !name.is_empty() {
                out.push((n + 1, name));
            }
            rest = tail;
        }
    }
    out
}

#[test]
fn every_module_uses_only_its_layer_and_those_below() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut violations = Vec::new();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top == "main" {
            continue;
        }
        let Some(own) = layer_of(&top) else {
            violations.push(format!(
                "{}: module {top} is not in the layer map of tests/layers.rs (and lib.rs)",
                rel.display()
            ));
            continue;
        };
        *seen.entry(top.clone()).or_default() += 1;
        for (line, used) in crate_paths(&std::fs::read_to_string(file).unwrap()) {
            let Some(theirs) = layer_of(&used) else { continue };
            if theirs > own || APART.contains(&(top.as_str(), used.as_str())) {
                violations.push(format!("{}:{line}: {top} uses crate::{used}", rel.display()));
            }
        }
    }
    assert!(violations.is_empty(), "imports against the layer map:\n{}", violations.join("\n"));
    assert!(seen.len() >= 10, "too few modules found under {}: {seen:?}", src.display());
}

#[test]
fn the_checker_sees_an_upward_import() {
    let found =
        crate_paths("use crate::ros::msgs::Time;\nlet x = crate::model_dir::FORMAT; // crate::");
    assert_eq!(found, vec![(1, "ros".to_string()), (2, "model_dir".to_string())]);
}

/// The parts of `src/ros/`, bottom up, as its module doc lists them: a part may use its own files
/// and the parts before it. Test code (`tests.rs` files, and what follows `#[cfg(test)]` in a file)
/// may use any part to build its fixtures.
const ROS_PARTS: &[&str] =
    &["msgs", "params", "graph", "diagnostics", "answer", "input", "node", "client"];

/// The module path of a file under `src/ros/`: `input/queue.rs` is `[input, queue]`,
/// `input/mod.rs` is `[input]`, `client.rs` is `[client]`.
fn ros_module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> =
        rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let file = parts.pop().unwrap();
    if file != "mod.rs" {
        parts.push(file.trim_end_matches(".rs").to_string());
    }
    parts
}

/// Every ROS part that a line of the file at `module` (its path under `ros`) names, through
/// `crate::ros::` or through `super::`, with the line number; `Err` for a path the check cannot
/// follow (`crate::ros::{...}`).
fn ros_parts_used(text: &str, module: &[String]) -> Result<Vec<(usize, String)>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("//") {
            continue;
        }
        let mut rest = line;
        while let Some(at) = rest.find("crate::ros::") {
            let tail = &rest[at + "crate::ros::".len()..];
            if tail.starts_with('{') {
                return Err(format!("line {}: name one ros part per `use`", n + 1));
            }
            let name: String =
                tail.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            out.push((n + 1, name));
            rest = tail;
        }
        let mut rest = line;
        while let Some(at) = rest.find("super::") {
            let (mut ups, mut tail) = (0, &rest[at..]);
            while let Some(t) = tail.strip_prefix("super::") {
                (ups, tail) = (ups + 1, t);
            }
            let name: String =
                tail.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            // `super` of a file `[part, file]` is `[part]`; of `[part]` it is `ros` itself
            if ups == module.len() && !name.is_empty() {
                out.push((n + 1, name));
            }
            rest = tail;
        }
    }
    Ok(out)
}

#[test]
fn every_ros_part_uses_only_itself_and_the_parts_before_it() {
    let ros = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/ros");
    let mut files = Vec::new();
    rust_files(&ros, &mut files);
    let mut violations = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(&ros).unwrap();
        let module = ros_module_path(rel);
        if module.is_empty() || module.last().is_some_and(|m| m == "tests") {
            continue;
        }
        let Some(own) = ROS_PARTS.iter().position(|p| *p == module[0]) else {
            violations.push(format!("ros/{}: {} is not in ROS_PARTS", rel.display(), module[0]));
            continue;
        };
        let text = std::fs::read_to_string(file).unwrap();
        let production = text.split("#[cfg(test)]").next().unwrap();
        match ros_parts_used(production, &module) {
            Err(e) => violations.push(format!("ros/{}: {e}", rel.display())),
            Ok(used) => {
                for (line, part) in used {
                    match ROS_PARTS.iter().position(|p| *p == part) {
                        Some(theirs) if theirs > own => violations.push(format!(
                            "ros/{}:{line}: {} uses the later part {part}",
                            rel.display(),
                            module[0]
                        )),
                        _ => {}
                    }
                }
            }
        }
    }
    assert!(violations.is_empty(), "imports against the ROS parts:\n{}", violations.join("\n"));
    assert!(files.len() >= 20, "too few files found under {}", ros.display());
}

#[test]
fn the_ros_checker_follows_super_and_crate_paths() {
    let in_part_file = ["input".to_string(), "queue".to_string()];
    let in_part_root = ["input".to_string()];
    let text =
        "use super::validate::Invalid;\nuse crate::ros::node::x;\nuse super::super::node::y;";
    assert_eq!(
        ros_parts_used(text, &in_part_file).unwrap(),
        vec![(2, "node".to_string()), (3, "node".to_string())]
    );
    assert_eq!(
        ros_parts_used("use super::node::Active;", &in_part_root).unwrap(),
        vec![(1, "node".to_string())]
    );
    assert!(ros_parts_used("use crate::ros::{msgs, node};", &in_part_root).is_err());
}
