//! Truncated, corrupted and mismatched model files at start-up (issue 17, item 4): copies of
//! models/default with config.json, model.safetensors and latent_bank.safetensors cut short at
//! many points, bits flipped, values and tensors of the wrong kind, and files missing. Loading
//! (`GraspModel::load`, what the node does first) must fail with an error naming the file, or
//! succeed, never panic nor hold memory far beyond the files; and the `node` binary must exit
//! non-zero with a message and no panic.

mod hostile_support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use grasp_pose_gen::sampler::GraspModel;
use hostile_support::*;
use rand::seq::SliceRandom;
use rand::Rng;
use safetensors::tensor::{Dtype, TensorView};
use serde_json::Value as Json;

#[global_allocator]
static ALLOC: MeteredAlloc = MeteredAlloc;

const CONFIG: &str = "config.json";
const WEIGHTS: &str = "model.safetensors";
const BANK: &str = "latent_bank.safetensors";
const FILES: [&str; 3] = [CONFIG, WEIGHTS, BANK];

/// models/default seen from a directory of this test's own, its files linked to the originals;
/// each case replaces one link by a changed file and links it again after.
struct ModelCopy {
    dir: PathBuf,
    source: PathBuf,
    originals: BTreeMap<&'static str, Vec<u8>>,
}

impl ModelCopy {
    fn new(name: &str) -> ModelCopy {
        let dir =
            std::env::temp_dir().join(format!("gpg_hostile_model_{}_{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
        let originals =
            FILES.iter().map(|&f| (f, std::fs::read(source.join(f)).unwrap())).collect();
        let copy = ModelCopy { dir, source, originals };
        FILES.iter().for_each(|f| copy.restore(f));
        copy
    }

    fn original(&self, file: &str) -> &[u8] {
        &self.originals[file]
    }

    /// Links `file` to the original again.
    fn restore(&self, file: &str) {
        let path = self.dir.join(file);
        let _ = std::fs::remove_file(&path);
        std::os::unix::fs::symlink(self.source.join(file), &path).unwrap();
    }

    /// Puts `bytes` in `file` (None: no file), never through the link to the original.
    fn replace(&self, file: &str, bytes: Option<&[u8]>) {
        let path = self.dir.join(file);
        std::fs::remove_file(&path).unwrap();
        if let Some(b) = bytes {
            std::fs::write(&path, b).unwrap();
        }
    }

    /// Loads the model with `file` holding `bytes` (None: the file missing), then restores it.
    fn load_with(&self, file: &'static str, bytes: Option<&[u8]>, what: &str) -> Loaded {
        self.replace(file, bytes);
        let loaded = self.load(file, what);
        self.restore(file);
        loaded
    }

    /// Loads the model as the node does, failing the test on a panic, an error that names no
    /// file of the model, or memory far beyond the files' size.
    fn load(&self, file: &str, what: &str) -> Loaded {
        let case = format!("{file}: {what}");
        let m = no_panic(&case, || {
            metered(|| GraspModel::load(&self.dir).map(drop).map_err(|e| e.to_string()))
        });
        let files: usize = self.originals.values().map(Vec::len).sum();
        assert!(m.peak <= 8 * files + (64 << 20), "{case}: loading held {} bytes at once", m.peak);
        if let Err(msg) = &m.value {
            // what config.json says decides what the other files must hold: a config at odds with
            // them may be reported as an error of theirs
            let named = if file == CONFIG { FILES.to_vec() } else { vec![file] };
            let names = named.iter().any(|f| msg.contains(&self.dir.join(f).display().to_string()));
            assert!(names, "{case}: the error does not name the file: {msg}");
        }
        m.value
    }
}

impl Drop for ModelCopy {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A model, or the error's message.
type Loaded = Result<(), String>;

/// How hard each file is tried. The bank is read last, after the 6.5 MB of weights, so each of
/// its cases costs a whole load: it gets fewer.
struct Plan {
    file: &'static str,
    /// Every `header_step`-th cut in the header (all of config.json) and the last 64 bytes of
    /// it, and `data_cuts` in the data.
    header_step: usize,
    data_cuts: usize,
    /// Bits flipped in the 8-byte length field, in the header and in the data; random mutations.
    length_flips: usize,
    header_flips: usize,
    data_flips: usize,
    mutations: usize,
}

const PLANS: [Plan; 3] = [
    Plan {
        file: CONFIG,
        header_step: 5,
        data_cuts: 0,
        length_flips: 0,
        header_flips: 150,
        data_flips: 0,
        mutations: 40,
    },
    Plan {
        file: WEIGHTS,
        header_step: 1,
        data_cuts: 40,
        length_flips: 64,
        header_flips: 150,
        data_flips: 20,
        mutations: 40,
    },
    Plan {
        file: BANK,
        header_step: 4,
        data_cuts: 10,
        length_flips: 16,
        header_flips: 40,
        data_flips: 10,
        mutations: 10,
    },
];

/// Where a file's header ends: all of config.json; the length field and JSON of a safetensors file.
fn header_end(file: &str, bytes: &[u8]) -> usize {
    if file == CONFIG {
        bytes.len()
    } else {
        8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize
    }
}

#[test]
fn truncated_model_files_are_errors_naming_the_file() {
    let copy = ModelCopy::new("truncated");
    let mut cases = 0;
    for plan in &PLANS {
        let bytes = copy.original(plan.file).to_vec();
        let end = header_end(plan.file, &bytes);
        let mut cuts: Vec<usize> =
            (0..end).step_by(plan.header_step).chain(end.saturating_sub(64)..end).collect();
        cuts.sort_unstable();
        cuts.dedup();
        cuts.extend(
            (1..=plan.data_cuts).map(|k| end + (bytes.len() - end) * k / (plan.data_cuts + 1)),
        );
        for len in cuts {
            let loaded =
                copy.load_with(plan.file, Some(&bytes[..len]), &format!("first {len} bytes"));
            // config.json ends with a newline, which JSON does without
            let cut_only_space = bytes[len..].iter().all(u8::is_ascii_whitespace);
            assert!(loaded.is_err() != cut_only_space, "{} cut at {len}: {loaded:?}", plan.file);
            cases += 1;
        }
    }
    report("model files, truncated: config.json at every 5th length, the safetensors files through their headers and data", cases);
}

#[test]
fn missing_model_files_are_errors_naming_the_file() {
    let copy = ModelCopy::new("missing");
    for file in FILES {
        assert!(copy.load_with(file, None, "missing").is_err(), "{file} missing loaded");
    }
    // a directory where a file should be
    copy.replace(WEIGHTS, None);
    std::fs::create_dir(copy.dir.join(WEIGHTS)).unwrap();
    assert!(copy.load(WEIGHTS, "a directory").is_err());
    std::fs::remove_dir(copy.dir.join(WEIGHTS)).unwrap();
    copy.restore(WEIGHTS);
    assert_eq!(copy.load(WEIGHTS, "restored"), Ok(()));
    report("model files, each missing or a directory", FILES.len() + 1);
}

#[test]
fn flipped_bits_in_model_files_load_or_fail_naming_the_file() {
    let copy = ModelCopy::new("flipped");
    let mut rng = rng(20);
    let (mut cases, mut errors) = (0, 0);
    for plan in &PLANS {
        let bytes = copy.original(plan.file);
        let end = header_end(plan.file, bytes);
        let mut bits: Vec<(usize, u8)> =
            (0..8).flat_map(|at| (0..8).map(move |b| (at, b))).collect();
        bits.shuffle(&mut rng);
        bits.truncate(plan.length_flips);
        let mut flip_in = |range: std::ops::Range<usize>, n: usize| {
            (0..n).map(|_| (rng.gen_range(range.clone()), rng.gen_range(0..8))).collect::<Vec<_>>()
        };
        bits.extend(flip_in(if plan.file == CONFIG { 0..end } else { 8..end }, plan.header_flips));
        bits.extend(flip_in(end..bytes.len(), plan.data_flips));
        for (at, bit) in bits {
            let mut flipped = bytes.to_vec();
            flipped[at] ^= 1 << bit;
            errors += copy
                .load_with(plan.file, Some(&flipped), &format!("bit {bit} of byte {at} flipped"))
                .is_err() as usize;
            cases += 1;
        }
        for _ in 0..plan.mutations {
            let (what, header) = mutate(&bytes[..end], &mut rng);
            let mutated = [&header[..], &bytes[end..]].concat();
            errors += copy
                .load_with(plan.file, Some(&mutated), &format!("{what} (in the header)"))
                .is_err() as usize;
            cases += 1;
        }
    }
    assert!(errors > 0 && errors < cases, "{errors} of {cases} corrupted files were errors");
    report(
        &format!("model files, bit flips and mutations of the three files ({errors} errors)"),
        cases,
    );
}

/// Values that a config field of the wrong kind might hold.
fn odd_values() -> Vec<Json> {
    serde_json::from_str(
        r#"[-1, 0, 1e308, 18446744073709551616, 1.5, "", "x", null, [], {}, true]"#,
    )
    .unwrap()
}

/// Every leaf of a JSON document, by its path of keys and indices.
fn leaves(v: &Json, path: &mut Vec<Json>, out: &mut Vec<Vec<Json>>) {
    match v {
        Json::Object(m) => m.iter().for_each(|(k, inner)| {
            path.push(Json::from(k.as_str()));
            leaves(inner, path, out);
            path.pop();
        }),
        Json::Array(a) => a.iter().enumerate().for_each(|(i, inner)| {
            path.push(Json::from(i));
            leaves(inner, path, out);
            path.pop();
        }),
        _ => out.push(path.clone()),
    }
}

fn set_at(v: &mut Json, path: &[Json], value: Json) {
    let slot = path.iter().fold(v, |v, k| match k {
        Json::String(k) => &mut v[k.as_str()],
        k => &mut v[k.as_u64().unwrap() as usize],
    });
    *slot = value;
}

#[test]
fn config_fields_of_the_wrong_kind_load_or_fail_naming_the_file() {
    let copy = ModelCopy::new("fields");
    let config: Json = serde_json::from_slice(copy.original(CONFIG)).unwrap();
    let mut all = Vec::new();
    leaves(&config, &mut Vec::new(), &mut all);
    // every field but the scalers' values and the provenance record, and 10 of each of those
    let sampled = |p: &Vec<Json>| (p.len() > 3 && p[0] == "scalers") || p[0] == "provenance";
    let (many, mut fields): (Vec<_>, Vec<_>) = all.into_iter().partition(sampled);
    let (scalers, provenance): (Vec<_>, Vec<_>) = many.into_iter().partition(|p| p[0] == "scalers");
    let mut rng = rng(21);
    fields.extend(scalers.choose_multiple(&mut rng, 10).cloned());
    fields.extend(provenance.choose_multiple(&mut rng, 10).cloned());
    let (mut cases, mut errors) = (0, 0);
    for path in &fields {
        for value in odd_values() {
            let mut c = config.clone();
            set_at(&mut c, path, value.clone());
            let text = serde_json::to_vec_pretty(&c).unwrap();
            errors += copy
                .load_with(CONFIG, Some(&text), &format!("{path:?} set to {value}"))
                .is_err() as usize;
            cases += 1;
        }
    }
    assert!(errors > 0 && errors < cases, "{errors} of {cases} odd config values were errors");
    report(
        &format!(
            "model files, config.json fields set to values of the wrong kind ({errors} errors)"
        ),
        cases,
    );
}

/// A safetensors file of the given tensors: (name, dtype, shape, little-endian bytes).
fn safetensors_bytes(tensors: &Tensors) -> Vec<u8> {
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, None).unwrap()
}

/// The tensors of a safetensors file, as (name, dtype, shape, bytes), in name order.
fn tensors_of(bytes: &[u8]) -> Tensors {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let mut out: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// float32 bytes as another float type, value by value.
fn convert(bytes: &[u8], dtype: Dtype) -> Vec<u8> {
    let values = bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()));
    match dtype {
        Dtype::F64 => values.flat_map(|v| (v as f64).to_le_bytes()).collect(),
        Dtype::F16 => values.flat_map(|v| half::f16::from_f32(v).to_le_bytes()).collect(),
        Dtype::BF16 => values.flat_map(|v| half::bf16::from_f32(v).to_le_bytes()).collect(),
        _ => unreachable!("not a float type"),
    }
}

type Tensors = Vec<(String, Dtype, Vec<usize>, Vec<u8>)>;
type Edit = fn(&mut Tensors);

/// The first matrix of a file: what the edits below change.
fn matrix(t: &mut Tensors) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
    t.iter_mut().find(|t| t.2.len() == 2).expect("a file of matrices")
}

/// Every tensor converted from float32 to another float type.
fn as_float(t: &mut Tensors, dtype: Dtype) {
    for t in t.iter_mut() {
        t.3 = convert(&t.3, dtype);
        t.1 = dtype;
    }
}

/// Changes to the tensors of a file, each with whether the model must still load.
fn tensor_edits() -> Vec<(&'static str, Edit, bool)> {
    vec![
        ("a matrix transposed", |t| matrix(t).2.reverse(), false),
        (
            "a matrix one row short",
            |t| {
                let m = matrix(t);
                let len = m.3.len() - 4 * m.2[1];
                m.2[0] -= 1;
                m.3.truncate(len);
            },
            false,
        ),
        (
            "a matrix flattened",
            |t| {
                let m = matrix(t);
                m.2 = vec![m.2[0] * m.2[1]];
            },
            false,
        ),
        ("a matrix as I32", |t| matrix(t).1 = Dtype::I32, false),
        (
            "a matrix as U8",
            |t| {
                let m = matrix(t);
                m.1 = Dtype::U8;
                m.2 = vec![m.3.len()];
            },
            false,
        ),
        (
            "a matrix as BOOL",
            |t| {
                let m = matrix(t);
                m.1 = Dtype::BOOL;
                m.2 = vec![m.3.len()];
                m.3.iter_mut().for_each(|b| *b &= 1);
            },
            false,
        ),
        (
            "a matrix holding NaN",
            |t| matrix(t).3[..4].copy_from_slice(&f32::NAN.to_le_bytes()),
            false,
        ),
        (
            "a matrix holding infinity",
            |t| matrix(t).3[4..8].copy_from_slice(&f32::INFINITY.to_le_bytes()),
            false,
        ),
        (
            "a tensor missing",
            |t| {
                t.remove(0);
            },
            false,
        ),
        (
            "a tensor more",
            |t| {
                let extra = (format!("{}.extra", t[0].0), Dtype::F32, vec![2], vec![0; 8]);
                t.push(extra);
            },
            false,
        ),
        ("a tensor renamed", |t| t[0].0.push('x'), false),
        ("every tensor as F64", |t| as_float(t, Dtype::F64), true),
        ("every tensor as F16", |t| as_float(t, Dtype::F16), true),
        ("every tensor as BF16", |t| as_float(t, Dtype::BF16), true),
        ("no tensors", |t| t.clear(), false),
    ]
}

#[test]
fn tensors_of_the_wrong_shape_or_dtype_are_errors_naming_the_file() {
    let copy = ModelCopy::new("tensors");
    let mut cases = 0;
    for file in [WEIGHTS, BANK] {
        for (what, edit, loads) in tensor_edits() {
            let mut tensors = tensors_of(copy.original(file));
            edit(&mut tensors);
            let got = copy.load_with(file, Some(&safetensors_bytes(&tensors)), what);
            assert_eq!(got.is_ok(), loads, "{file}: {what}: {got:?}");
            cases += 1;
        }
    }
    // a bank whose deviations are not positive
    let mut tensors = tensors_of(copy.original(BANK));
    let std = tensors.iter_mut().find(|t| t.0 == "std").unwrap();
    std.3[..4].copy_from_slice(&0f32.to_le_bytes());
    assert!(copy.load_with(BANK, Some(&safetensors_bytes(&tensors)), "a zero deviation").is_err());
    report("model files, tensors of the wrong shape, dtype, name or value", cases + 1);
}

/// Runs `grasp_pose_gen node` on a model directory, expecting it to fail at start-up.
fn failing_node(dir: &Path, what: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"))
        .args([
            "node",
            "--ros-args",
            "-p",
            &format!("model_path:={}", dir.display()),
            "-p",
            "stats_period:=0",
        ])
        .env("ROS_DOMAIN_ID", "191")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RUST_LOG")
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{what}: the node started: {stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{what}: a panic instead of an error: {stderr}"
    );
    assert!(stderr.contains("error: cannot load the model"), "{what}: {stderr}");
    stderr
}

#[test]
fn the_node_binary_refuses_damaged_model_files_with_a_message() {
    let copy = ModelCopy::new("binary");
    let mut rng = rng(22);
    let mut cases = 0;
    for file in FILES {
        let bytes = copy.original(file);
        let path = copy.dir.join(file);
        let cut = rng.gen_range(1..bytes.len());
        let mut damaged = vec![
            (format!("cut at {cut}"), Some(bytes[..cut].to_vec())),
            ("missing".to_string(), None),
        ];
        if file != CONFIG {
            let mut tensors = tensors_of(bytes);
            matrix(&mut tensors).1 = Dtype::I32;
            damaged.push(("a tensor as I32".into(), Some(safetensors_bytes(&tensors))));
        }
        for (what, content) in damaged {
            copy.replace(file, content.as_deref());
            let stderr = failing_node(&copy.dir, &format!("{file} {what}"));
            assert!(
                stderr.contains(&path.display().to_string()),
                "{file} {what}: the message does not name the file: {stderr}"
            );
            copy.restore(file);
            cases += 1;
        }
    }
    report("node binary, model files cut short, missing or of the wrong dtype", cases);
}
