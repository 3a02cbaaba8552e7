//! The layer map of `src/lib.rs`, checked: every `crate::` path in a module names a module of its
//! own layer or of one below it. A new upward import (say `data` reaching into `model_dir`, or the
//! model math into `ros`) fails here with the file and the line.

use std::collections::BTreeMap;
use std::path::Path;

/// Top-level modules, bottom up: a module may use its own layer and the layers before it.
const LAYERS: &[&[&str]] = &[
    &["layout", "geometry"],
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
