//! `grasp_pose_gen prepare` run as a user runs it: the built binary on HO-3D-format directories.
//!
//! Values are checked twice: against what Python read from the same pickles (JSON written by
//! `tests/fixtures/pickles/make_pickle_fixtures.py`, independent of the Rust reader) and against the
//! crate's own pickle reader.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use grasp_pose_gen::data::ho3d::{self, FrameContent};
use grasp_pose_gen::data::prepared::{file_sha256, PreparedSet};
use grasp_pose_gen::layout::{condition, hand};
use serde_json::Value as Json;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn pickles() -> PathBuf {
    repo().join("tests/fixtures/pickles")
}

fn prepare(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"))
        .arg("prepare")
        .args(args)
        .output()
        .expect("the binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A scratch directory, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        let dir =
            std::env::temp_dir().join(format!("gpg-prepare-cli-{}-{name}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.0.join(rel)
    }

    fn s(&self, rel: &str) -> String {
        self.path(rel).display().to_string()
    }

    /// An HO-3D layout under `ho3d/` with the given frames (SEQ/FRAME -> pickle bytes) and list.
    fn ho3d(&self, frames: &[(&str, Vec<u8>)], list: &str) -> String {
        let root = self.path("ho3d");
        std::fs::create_dir_all(root.join("train")).unwrap();
        for (name, bytes) in frames {
            let (seq, frame) = name.split_once('/').unwrap();
            let meta = root.join("train").join(seq).join("meta");
            std::fs::create_dir_all(&meta).unwrap();
            std::fs::write(meta.join(format!("{frame}.pkl")), bytes).unwrap();
        }
        std::fs::write(root.join("train.txt"), list).unwrap();
        root.display().to_string()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

fn json(path: &Path) -> Json {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &Json) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn row(field: &[f32], i: usize, width: usize) -> &[f32] {
    &field[i * width..(i + 1) * width]
}

/// What to do when the synthetic fixture changed and its expectations did not.
const STALE: &str =
    "if tests/fixtures/ho3d_mini was regenerated, rewrite its expectations: python \
    tests/fixtures/pickles/make_pickle_fixtures.py --out tests/fixtures/pickles \
    --ho3d-mini tests/fixtures/ho3d_mini";

/// Row `i` of the set holds exactly what Python read for this frame.
fn assert_row_is(set: &PreparedSet, i: usize, want: &Json, hint: &str) {
    let what = format!("row {i} ({}/{}) {hint}", set.frames[i].sequence, set.frames[i].frame);
    assert_eq!(set.frames[i].sequence, want["sequence"].as_str().unwrap(), "{what}");
    assert_eq!(set.frames[i].frame, want["frame"].as_str().unwrap(), "{what}");
    assert_eq!(set.frames[i].object, want["objName"].as_str().unwrap(), "{what}");
    assert_eq!(row(&set.hand_pose, i, 48), floats(&want["handPose"]), "{what}: handPose");
    assert_eq!(row(&set.hand_trans, i, 3), floats(&want["handTrans"]), "{what}: handTrans");
    assert_eq!(row(&set.hand_joints, i, 63), floats(&want["handJoints3D"]), "{what}: handJoints3D");
    assert_eq!(row(&set.obj_trans, i, 3), floats(&want["objTrans"]), "{what}: objTrans");
    assert_eq!(row(&set.obj_rot, i, 3), floats(&want["objRot"]), "{what}: objRot");
    assert_eq!(row(&set.obj_corners, i, 24), floats(&want["objCorners3D"]), "{what}: objCorners3D");
    // and the vectors others train on follow the layout
    let h = set.hand_vector(i);
    assert_eq!(&h[hand::JOINTS.range()], floats(&want["handJoints3D"]).as_slice(), "{what}");
    let c = set.condition_vector(i);
    assert_eq!(&c[condition::ROT.range()], floats(&want["objRot"]).as_slice(), "{what}");
}

/// Every row equals what the crate's own reader reads from the frame's pickle.
fn assert_rows_match_reader(set: &PreparedSet, root: &Path) {
    for (i, f) in set.frames.iter().enumerate() {
        let entry =
            ho3d::ListEntry { sequence: f.sequence.clone(), frame: f.frame.clone(), line: i + 1 };
        let Ok(FrameContent::Annotated(frame)) = ho3d::read_frame(root, &entry) else {
            panic!("{entry} is not readable")
        };
        let single = ho3d::into_prepared(vec![frame]);
        assert_eq!(set.hand_vector(i), single.hand_vector(0), "{entry}");
        assert_eq!(set.condition_vector(i), single.condition_vector(0), "{entry}");
        assert_eq!(f.object, single.frames[0].object, "{entry}");
    }
}

fn listed(list: &Path) -> Vec<String> {
    std::fs::read_to_string(list)
        .unwrap()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect()
}

#[test]
fn ho3d_mini_is_prepared_value_for_value() {
    let scratch = Scratch::new("mini");
    let root = repo().join("tests/fixtures/ho3d_mini");
    let out = scratch.path("mini.safetensors");
    let run = prepare(&["--ho3d", root.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let stdout = text(&run.stdout);
    assert!(run.status.success(), "stdout:\n{stdout}\nstderr:\n{}", text(&run.stderr));

    let want = json(&pickles().join("ho3d_mini_expected.json"));
    let n = want["listed"].as_u64().unwrap() as usize;
    assert!(stdout.contains(&format!("frames listed:   {n}\n")), "{stdout}");
    assert!(stdout.contains(&format!("frames read:     {n}\n")), "{stdout}");
    assert!(stdout.contains("frames skipped:  0\n") && stdout.contains(" frames/s)"), "{stdout}");
    let names = listed(&root.join("train.txt"));
    let in_mc1 = names.iter().filter(|n| n.starts_with("MC1/")).count();
    assert!(
        stdout.contains("frames per sequence:\n")
            && stdout.contains(&format!("  {in_mc1:>6}  MC1\n")),
        "{stdout}"
    );
    assert!(
        stdout.contains("frames per object:\n") && stdout.contains("  003_cracker_box\n"),
        "{stdout}"
    );
    let sha = file_sha256(&out).unwrap();
    assert!(stdout.contains(&format!("({n} frames, sha256 {sha})")), "{stdout}");

    assert_eq!(names.len(), n, "{STALE}");
    let set = PreparedSet::load(&out).unwrap();
    assert_eq!(set.len(), n);
    let rows: Vec<String> =
        set.frames.iter().map(|f| format!("{}/{}", f.sequence, f.frame)).collect();
    assert_eq!(rows, names, "rows follow the list order");
    let frames = want["frames"].as_array().unwrap();
    assert!(frames.len() >= 20, "the expectations cover a fair sample");
    for f in frames {
        let i = f["index"].as_u64().unwrap() as usize;
        assert_row_is(&set, i, f, STALE);
    }
    assert_rows_match_reader(&set, &root);
}

#[test]
fn unannotated_frames_are_skipped_and_counted() {
    let scratch = Scratch::new("all");
    let root = repo().join("tests/fixtures/ho3d_mini");
    let out = scratch.path("all.safetensors");
    let all = root.join("all.txt");
    let run = prepare(&[
        "--ho3d",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--list",
        all.to_str().unwrap(),
    ]);
    let stdout = text(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", text(&run.stderr));
    let want = json(&pickles().join("ho3d_mini_expected.json"));
    let unannotated: Vec<&str> =
        want["unannotated"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    let listed_all = listed(&all).len();
    let read = listed_all - unannotated.len();
    assert!(
        stdout.contains(&format!("frames listed:   {listed_all}\nframes read:     {read}\n")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "  {:>6}  unannotated (needed fields are None)\n",
            unannotated.len()
        )),
        "{stdout}"
    );
    let set = PreparedSet::load(&out).unwrap();
    assert_eq!(set.len(), read);
    assert!(set
        .frames
        .iter()
        .all(|f| !unannotated.contains(&format!("{}/{}", f.sequence, f.frame).as_str())));
}

#[test]
fn mixed_protocols_and_python2_pickles_are_prepared() {
    let scratch = Scratch::new("layout");
    let root = pickles().join("ho3d_layout");
    let out = scratch.path("layout.safetensors");
    let run = prepare(&["--ho3d", root.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let want = json(&root.join("expected.json"));
    let set = PreparedSet::load(&out).unwrap();
    let frames = want["frames"].as_array().unwrap();
    assert_eq!(set.len(), frames.len());
    for (i, f) in frames.iter().enumerate() {
        assert_row_is(&set, i, f, "");
    }
    assert!(text(&run.stdout).contains("       1  unannotated"), "{}", text(&run.stdout));
}

fn good() -> Vec<u8> {
    std::fs::read(pickles().join("bad/good.pkl")).unwrap()
}

fn bad(name: &str) -> Vec<u8> {
    std::fs::read(pickles().join(format!("bad/{name}.pkl"))).unwrap()
}

/// Runs prepare expecting failure; returns stderr after checking the exit code and that nothing was written.
fn fails(scratch: &Scratch, args: &[&str]) -> String {
    let out = scratch.s("out.safetensors");
    let mut all = args.to_vec();
    all.extend(["--out", &out]);
    let run = prepare(&all);
    let stderr = text(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "stdout:\n{}\nstderr:\n{stderr}", text(&run.stdout));
    assert!(stderr.starts_with("error: ") && !stderr.contains("panicked"), "{stderr}");
    assert!(!Path::new(&out).exists(), "a failed run must not write {out}");
    stderr
}

#[test]
fn a_missing_directory_or_list_is_named() {
    let scratch = Scratch::new("missing");
    let nowhere = scratch.s("nowhere");
    let stderr = fails(&scratch, &["--ho3d", &nowhere]);
    assert!(stderr.contains(&format!("HO-3D directory {nowhere} does not exist")), "{stderr}");

    let root = scratch.ho3d(&[("MC1/0000", good())], "MC1/0000\n");
    let list = scratch.s("no-list.txt");
    let stderr = fails(&scratch, &["--ho3d", &root, "--list", &list]);
    assert!(stderr.contains(&format!("list file {list} does not exist")), "{stderr}");

    std::fs::remove_file(scratch.path("ho3d/train.txt")).unwrap();
    let stderr = fails(&scratch, &["--ho3d", &root]);
    assert!(stderr.contains(&format!("list file {root}/train.txt does not exist")), "{stderr}");
}

#[test]
fn a_malformed_list_line_is_named() {
    let scratch = Scratch::new("malformed");
    let root = scratch.ho3d(&[("MC1/0000", good())], "MC1/0000\nMC1 0001\n");
    let stderr = fails(&scratch, &["--ho3d", &root]);
    assert!(
        stderr.contains(&format!("{root}/train.txt: line 2: \"MC1 0001\" is not SEQ/FRAME")),
        "{stderr}"
    );
}

#[test]
fn a_listed_frame_without_a_pickle_is_named() {
    let scratch = Scratch::new("no-pickle");
    let root = scratch.ho3d(&[("ABF10/0000", good())], "ABF10/0000\nABF10/0003\n");
    let stderr = fails(&scratch, &["--ho3d", &root]);
    assert!(
        stderr
            .contains(&format!("ABF10/0003: no annotation file {root}/train/ABF10/meta/0003.pkl")),
        "{stderr}"
    );
    assert!(stderr.contains("--skip-bad"), "{stderr}");
}

#[test]
fn damaged_pickles_are_named_with_the_reason() {
    let g = good();
    let cases: [(&str, Vec<u8>, &[&str]); 4] = [
        ("truncated", g[..g.len() - 40].to_vec(), &["truncated", "byte"]),
        ("not-a-pickle", b"PK\x03\x04 a zip, not a pickle".to_vec(), &["not a pickle"]),
        (
            "wrong-shape",
            bad("wrong_shape"),
            &["handJoints3D", "shape (21, 3)", "found <f8 array of shape (20, 3)"],
        ),
        (
            "wrong-dtype",
            bad("wrong_dtype"),
            &["objTrans", "float32 or float64", "found <i4 array of shape (3,)"],
        ),
    ];
    for (name, bytes, reasons) in cases {
        let scratch = Scratch::new(name);
        let root =
            scratch.ho3d(&[("MC1/0000", good()), ("MC1/0001", bytes)], "MC1/0000\nMC1/0001\n");
        let stderr = fails(&scratch, &["--ho3d", &root]);
        let file = format!("{root}/train/MC1/meta/0001.pkl");
        assert!(stderr.contains(&format!("MC1/0001: {file}: ")), "{name}: {stderr}");
        for r in reasons {
            assert!(stderr.contains(r), "{name}: {r:?} missing from {stderr}");
        }
    }
}

#[test]
fn skip_bad_goes_on_and_reports_why() {
    let scratch = Scratch::new("skip-bad");
    let g = good();
    let frames = [
        ("MC1/0000", g.clone()),
        ("MC1/0001", bad("wrong_shape")),
        ("MC1/0002", g[..50].to_vec()),
        ("MC1/0004", g.clone()),
    ];
    let root = scratch.ho3d(&frames, "MC1/0000\nMC1/0001\nMC1/0002\nMC1/0003\nMC1/0004\n");
    let out = scratch.s("kept.safetensors");
    let run = prepare(&["--ho3d", &root, "--out", &out, "--skip-bad"]);
    let stdout = text(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", text(&run.stderr));
    assert!(
        stdout.contains("frames listed:   5\nframes read:     2\nframes skipped:  3\n"),
        "{stdout}"
    );
    for reason in ["bad: wrong shape", "bad: no annotation file", "bad: not a readable pickle"] {
        assert!(stdout.contains(&format!("       1  {reason}\n")), "{reason}: {stdout}");
    }
    assert!(
        stdout.contains(&format!("MC1/0003: no annotation file {root}/train/MC1/meta/0003.pkl")),
        "{stdout}"
    );
    let set = PreparedSet::load(Path::new(&out)).unwrap();
    assert_eq!(set.frames.iter().map(|f| f.frame.as_str()).collect::<Vec<_>>(), ["0000", "0004"]);
    assert_rows_match_reader(&set, Path::new(&root));

    // nothing usable at all: an error, and no file
    let scratch = Scratch::new("skip-bad-none");
    let root = scratch.ho3d(&[("MC1/0000", bad("wrong_dtype"))], "MC1/0000\n");
    let stderr = fails(&scratch, &["--ho3d", &root, "--skip-bad"]);
    assert!(
        stderr.contains("none of the 1 listed frames has annotations (0 unannotated, 1 bad)"),
        "{stderr}"
    );
}
