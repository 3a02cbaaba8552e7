//! Reading an HO-3D_v3 copy as distributed: the list of annotated frames and their pickles.
//!
//! Layout: `DIR/train.txt` (or any list file) holds one `SEQ/FRAME` per line; frame `SEQ/FRAME`'s
//! annotation is the pickle `DIR/train/SEQ/meta/FRAME.pkl`, a dict from which the needed keys are
//! `handPose` (48), `handTrans` (3), `handJoints3D` (21, 3), `objTrans` (3), `objRot` (3) or (3, 1),
//! `objCorners3D` (8, 3) (float32 or float64 arrays) and `objName` (text). Other keys are ignored.
//!
//! Policy:
//! - a frame with any needed field set to None is HO-3D's normal unannotated state: it is always
//!   skipped and counted, never an error;
//! - a bad frame (no pickle, unreadable pickle, missing key, wrong shape or dtype, non-finite value,
//!   object name not text) aborts the read with its error by default; with `skip_bad` it is skipped,
//!   counted with its reason, and reading goes on;
//! - a problem with the directory or the list itself (missing, malformed line, repeated entry, no
//!   entries) always aborts: it means the wrong input was given, not that one frame is damaged.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::pickle::{self, python_shape, PickleError, PyValue};
use super::prepared::{FrameRef, PreparedSet};
use crate::layout::{hand, NUM_CORNERS, NUM_JOINTS};

/// One listed frame, `SEQ/FRAME`, with the list line it came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListEntry {
    pub sequence: String,
    pub frame: String,
    pub line: usize,
}

impl std::fmt::Display for ListEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.sequence, self.frame)
    }
}

/// One annotated frame's needed fields, as float32 in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Ho3dFrame {
    pub sequence: String,
    pub frame: String,
    pub object: String,
    pub hand_pose: Vec<f32>,   // 48
    pub hand_trans: Vec<f32>,  // 3
    pub hand_joints: Vec<f32>, // 21 x 3
    pub obj_trans: Vec<f32>,   // 3
    pub obj_rot: Vec<f32>,     // 3
    pub obj_corners: Vec<f32>, // 8 x 3
}

/// What one frame's pickle held.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameContent {
    Annotated(Ho3dFrame),
    /// Needed fields set to None (named here): HO-3D's unannotated frames.
    Unannotated {
        none_fields: Vec<&'static str>,
    },
}

/// Why one listed frame cannot be used. The message starts with `SEQ/FRAME` and names the file.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{entry}: no annotation file {}", path.display())]
    NoAnnotation { entry: String, path: PathBuf },
    #[error("{entry}: {source}")]
    Pickle { entry: String, source: PickleError },
    #[error("{entry}: {}: holds a {found}, not a dict of annotations", path.display())]
    NotADict { entry: String, path: PathBuf, found: String },
    #[error("{entry}: {}: key {key} is missing", path.display())]
    MissingKey { entry: String, path: PathBuf, key: &'static str },
    #[error("{entry}: {}: {key}: expected a float32 or float64 array of shape {expected}, found {found}", path.display())]
    WrongDtype { entry: String, path: PathBuf, key: &'static str, expected: String, found: String },
    #[error("{entry}: {}: {key}: expected a float32 or float64 array of shape {expected}, found {found}", path.display())]
    WrongShape { entry: String, path: PathBuf, key: &'static str, expected: String, found: String },
    #[error("{entry}: {}: {key}: value {index} is not finite ({value})", path.display())]
    NonFinite { entry: String, path: PathBuf, key: &'static str, index: usize, value: f32 },
    #[error("{entry}: {}: objName: expected text, found {found}", path.display())]
    NameNotText { entry: String, path: PathBuf, found: String },
}

impl FrameError {
    /// A short category, for counting skipped frames by reason.
    pub fn category(&self) -> &'static str {
        match self {
            FrameError::NoAnnotation { .. } => "no annotation file",
            FrameError::Pickle { source: PickleError::Io { .. }, .. } => "unreadable file",
            FrameError::Pickle { .. } => "not a readable pickle",
            FrameError::NotADict { .. } => "not a dict",
            FrameError::MissingKey { .. } => "missing key",
            FrameError::WrongDtype { .. } => "wrong dtype",
            FrameError::WrongShape { .. } => "wrong shape",
            FrameError::NonFinite { .. } => "non-finite value",
            FrameError::NameNotText { .. } => "object name not text",
        }
    }
}

/// Problems with the input as a whole; these always abort.
#[derive(Debug, thiserror::Error)]
pub enum Ho3dError {
    #[error("HO-3D directory {} does not exist", .0.display())]
    MissingDir(PathBuf),
    #[error("{}: no train/ directory here; is this an HO-3D_v3 copy?", .0.display())]
    NoTrainDir(PathBuf),
    #[error("list file {} does not exist", .0.display())]
    MissingList(PathBuf),
    #[error("{}: cannot read the list: {source}", path.display())]
    ListUnreadable { path: PathBuf, source: std::io::Error },
    #[error("{}: line {line}: {reason}", path.display())]
    MalformedLine { path: PathBuf, line: usize, reason: LineError },
    #[error("{}: lists no frames", .0.display())]
    EmptyList(PathBuf),
    #[error("{0} (pass --skip-bad to skip such frames and go on)")]
    BadFrame(#[source] FrameError),
}

/// What is wrong with one line of a list file.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    #[error("{0:?} is not SEQ/FRAME (e.g. ABF10/0000)")]
    NotAnEntry(String),
    #[error("{entry} repeats line {first}")]
    Repeated { entry: String, first: usize },
}

/// The needed keys, with the shapes accepted for each and the element count they hold.
const ARRAY_KEYS: [(&str, &[&[usize]]); 6] = [
    ("handPose", &[&[hand::POSE.len]]),
    ("handTrans", &[&[3]]),
    ("handJoints3D", &[&[NUM_JOINTS, 3]]),
    ("objTrans", &[&[3]]),
    ("objRot", &[&[3], &[3, 1]]),
    ("objCorners3D", &[&[NUM_CORNERS, 3]]),
];
const NAME_KEY: &str = "objName";

/// The annotation pickle of a listed frame.
pub fn annotation_path(root: &Path, entry: &ListEntry) -> PathBuf {
    root.join("train").join(&entry.sequence).join("meta").join(format!("{}.pkl", entry.frame))
}

/// The default list of a copy: `DIR/train.txt`.
pub fn default_list(root: &Path) -> PathBuf {
    root.join("train.txt")
}

/// Checks the directory layout before anything is read.
pub fn check_dir(root: &Path) -> Result<(), Ho3dError> {
    if !root.is_dir() {
        return Err(Ho3dError::MissingDir(root.to_path_buf()));
    }
    if !root.join("train").is_dir() {
        return Err(Ho3dError::NoTrainDir(root.to_path_buf()));
    }
    Ok(())
}

/// Reads a list file: `SEQ/FRAME` per line; blank lines and surrounding spaces are ignored.
pub fn read_list(path: &Path) -> Result<Vec<ListEntry>, Ho3dError> {
    if !path.is_file() {
        return Err(Ho3dError::MissingList(path.to_path_buf()));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|source| Ho3dError::ListUnreadable { path: path.to_path_buf(), source })?;
    let mut entries = Vec::new();
    let mut seen: HashMap<(String, String), usize> = HashMap::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let bad =
            |reason: LineError| Ho3dError::MalformedLine { path: path.to_path_buf(), line, reason };
        let trimmed = raw.trim();
        if trimmed.is_empty() {
            continue;
        }
        let (sequence, frame) = parse_entry(trimmed).map_err(bad)?;
        if let Some(first) = seen.insert((sequence.clone(), frame.clone()), line) {
            return Err(bad(LineError::Repeated { entry: format!("{sequence}/{frame}"), first }));
        }
        entries.push(ListEntry { sequence, frame, line });
    }
    if entries.is_empty() {
        return Err(Ho3dError::EmptyList(path.to_path_buf()));
    }
    Ok(entries)
}

/// `SEQ/FRAME`: two non-empty names of letters, digits, `_`, `-` or `.` (but not `.` or `..`).
fn parse_entry(text: &str) -> Result<(String, String), LineError> {
    let expected = || LineError::NotAnEntry(text.to_string());
    let mut parts = text.split('/');
    let (Some(sequence), Some(frame), None) = (parts.next(), parts.next(), parts.next()) else {
        return Err(expected());
    };
    let is_name = |s: &str| {
        !s.is_empty()
            && s != "."
            && s != ".."
            && s.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
    };
    if !is_name(sequence) || !is_name(frame) {
        return Err(expected());
    }
    Ok((sequence.to_string(), frame.to_string()))
}

/// Reads one listed frame's pickle and extracts its needed fields.
pub fn read_frame(root: &Path, entry: &ListEntry) -> Result<FrameContent, FrameError> {
    let path = annotation_path(root, entry);
    let name = entry.to_string();
    if !path.is_file() {
        return Err(FrameError::NoAnnotation { entry: name, path });
    }
    let value = pickle::load_file(&path)
        .map_err(|source| FrameError::Pickle { entry: name.clone(), source })?;
    FrameFields { entry: name, path, value: &value }.extract(entry)
}

/// One pickle's dict, with what is needed to name the frame in errors.
struct FrameFields<'a> {
    entry: String,
    path: PathBuf,
    value: &'a PyValue,
}

impl FrameFields<'_> {
    fn extract(&self, entry: &ListEntry) -> Result<FrameContent, FrameError> {
        if !matches!(self.value, PyValue::Dict(_)) {
            return Err(FrameError::NotADict {
                entry: self.entry.clone(),
                path: self.path.clone(),
                found: self.value.kind(),
            });
        }
        let mut none_fields = Vec::new();
        for key in ARRAY_KEYS.iter().map(|(k, _)| *k).chain([NAME_KEY]) {
            if matches!(self.get(key)?, PyValue::None) {
                none_fields.push(key);
            }
        }
        if !none_fields.is_empty() {
            return Ok(FrameContent::Unannotated { none_fields });
        }
        let [hand_pose, hand_trans, hand_joints, obj_trans, obj_rot, obj_corners] =
            ARRAY_KEYS.map(|(key, shapes)| self.floats(key, shapes));
        Ok(FrameContent::Annotated(Ho3dFrame {
            sequence: entry.sequence.clone(),
            frame: entry.frame.clone(),
            object: self.object_name()?,
            hand_pose: hand_pose?,
            hand_trans: hand_trans?,
            hand_joints: hand_joints?,
            obj_trans: obj_trans?,
            obj_rot: obj_rot?,
            obj_corners: obj_corners?,
        }))
    }

    fn get(&self, key: &'static str) -> Result<&PyValue, FrameError> {
        self.value.dict_get(key).ok_or_else(|| FrameError::MissingKey {
            entry: self.entry.clone(),
            path: self.path.clone(),
            key,
        })
    }

    /// A needed float array of one of the accepted shapes, as finite float32 in C order.
    fn floats(&self, key: &'static str, shapes: &[&[usize]]) -> Result<Vec<f32>, FrameError> {
        let expected = shapes.iter().map(|s| python_shape(s)).collect::<Vec<_>>().join(" or ");
        let (entry, path) = (self.entry.clone(), self.path.clone());
        let array = match self.get(key)? {
            PyValue::Array(a) => a,
            other => {
                return Err(FrameError::WrongDtype {
                    entry,
                    path,
                    key,
                    expected,
                    found: other.kind(),
                })
            }
        };
        let found = self.get(key)?.kind();
        if !array.dtype.is_float() {
            return Err(FrameError::WrongDtype { entry, path, key, expected, found });
        }
        if !shapes.contains(&array.shape.as_slice()) {
            return Err(FrameError::WrongShape { entry, path, key, expected, found });
        }
        let values = array.to_f32().expect("dtype checked to be float");
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(FrameError::NonFinite { entry, path, key, index, value: values[index] });
        }
        Ok(values)
    }

    fn object_name(&self) -> Result<String, FrameError> {
        let value = self.get(NAME_KEY)?;
        value.as_text().filter(|s| !s.is_empty()).ok_or_else(|| FrameError::NameNotText {
            entry: self.entry.clone(),
            path: self.path.clone(),
            found: value.kind(),
        })
    }
}

/// What reading a whole list gave, beside the frames.
#[derive(Debug, Default)]
pub struct ReadReport {
    pub listed: usize,
    /// Listed frames whose needed fields are None, with the fields.
    pub unannotated: Vec<(ListEntry, Vec<&'static str>)>,
    /// Bad frames skipped under `skip_bad`, with their errors.
    pub skipped_bad: Vec<(ListEntry, FrameError)>,
}

/// Reads every listed frame in list order. `on_frame` is told after each frame (for progress).
pub fn read_frames(
    root: &Path,
    entries: &[ListEntry],
    skip_bad: bool,
    mut on_frame: impl FnMut(),
) -> Result<(Vec<Ho3dFrame>, ReadReport), Ho3dError> {
    let mut frames = Vec::with_capacity(entries.len());
    let mut report = ReadReport { listed: entries.len(), ..ReadReport::default() };
    for entry in entries {
        match read_frame(root, entry) {
            Ok(FrameContent::Annotated(frame)) => frames.push(frame),
            Ok(FrameContent::Unannotated { none_fields }) => {
                report.unannotated.push((entry.clone(), none_fields))
            }
            Err(e) if skip_bad => report.skipped_bad.push((entry.clone(), e)),
            Err(e) => return Err(Ho3dError::BadFrame(e)),
        }
        on_frame();
    }
    Ok((frames, report))
}

/// Packs read frames into the prepared set, rows in the same order.
pub fn into_prepared(frames: Vec<Ho3dFrame>) -> PreparedSet {
    let mut set = PreparedSet::default();
    for f in frames {
        set.hand_pose.extend_from_slice(&f.hand_pose);
        set.hand_trans.extend_from_slice(&f.hand_trans);
        set.hand_joints.extend_from_slice(&f.hand_joints);
        set.obj_trans.extend_from_slice(&f.obj_trans);
        set.obj_rot.extend_from_slice(&f.obj_rot);
        set.obj_corners.extend_from_slice(&f.obj_corners);
        set.frames.push(FrameRef { sequence: f.sequence, frame: f.frame, object: f.object });
    }
    set
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value as Json;

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pickles")
    }

    /// A throw-away HO-3D layout under the system temp directory.
    struct TempHo3d(PathBuf);

    impl TempHo3d {
        fn new(name: &str) -> TempHo3d {
            // the clock too, not only the process id: a CI run once found its directory removed
            // under it, and a name no other process can hold rules that out
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0);
            let root = std::env::temp_dir()
                .join(format!("gpg-ho3d-{}-{nanos}-{name}", std::process::id()));
            std::fs::remove_dir_all(&root).ok();
            std::fs::create_dir_all(root.join("train")).unwrap();
            TempHo3d(root)
        }

        fn frame(&self, seq: &str, frame: &str, bytes: &[u8]) -> PathBuf {
            let meta = self.0.join("train").join(seq).join("meta");
            std::fs::create_dir_all(&meta).unwrap();
            let path = meta.join(format!("{frame}.pkl"));
            std::fs::write(&path, bytes).unwrap();
            path
        }

        fn list(&self, text: &str) -> PathBuf {
            let path = self.0.join("train.txt");
            std::fs::write(&path, text).unwrap();
            path
        }
    }

    impl Drop for TempHo3d {
        fn drop(&mut self) {
            std::fs::remove_dir_all(&self.0).ok();
        }
    }

    fn entry(seq: &str, frame: &str) -> ListEntry {
        ListEntry { sequence: seq.into(), frame: frame.into(), line: 1 }
    }

    fn bad_fixture(name: &str) -> Vec<u8> {
        std::fs::read(fixtures().join("bad").join(format!("{name}.pkl"))).unwrap()
    }

    fn floats(v: &Json) -> Vec<f32> {
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
    }

    #[test]
    fn frames_match_what_numpy_wrote() {
        let root = fixtures().join("ho3d_layout");
        let expected: Json =
            serde_json::from_str(&std::fs::read_to_string(root.join("expected.json")).unwrap())
                .unwrap();
        let entries = read_list(&default_list(&root)).unwrap();
        let (frames, report) = read_frames(&root, &entries, false, || {}).unwrap();
        let want = expected["frames"].as_array().unwrap();
        assert_eq!(frames.len(), want.len());
        for (got, want) in frames.iter().zip(want) {
            let what = format!("{}/{}", got.sequence, got.frame);
            assert_eq!(got.sequence, want["sequence"].as_str().unwrap(), "{what}");
            assert_eq!(got.frame, want["frame"].as_str().unwrap(), "{what}");
            assert_eq!(got.object, want["objName"].as_str().unwrap(), "{what}");
            assert_eq!(got.hand_pose, floats(&want["handPose"]), "{what}: handPose");
            assert_eq!(got.hand_trans, floats(&want["handTrans"]), "{what}: handTrans");
            assert_eq!(got.hand_joints, floats(&want["handJoints3D"]), "{what}: handJoints3D");
            assert_eq!(got.obj_trans, floats(&want["objTrans"]), "{what}: objTrans");
            assert_eq!(got.obj_rot, floats(&want["objRot"]), "{what}: objRot");
            assert_eq!(got.obj_corners, floats(&want["objCorners3D"]), "{what}: objCorners3D");
        }
        let unannotated: Vec<String> =
            report.unannotated.iter().map(|(e, _)| e.to_string()).collect();
        assert_eq!(unannotated, ["MC1/0001"]);
        assert!(report.unannotated[0].1.contains(&"handPose"));
        assert!(
            !report.unannotated[0].1.contains(&"objName"),
            "the object name stays in unannotated frames"
        );
    }

    #[test]
    fn list_lines_are_checked() {
        let d = TempHo3d::new("list");
        let path = d.list("\n  ABF10/0000  \nMC1/0001\n\n");
        let entries = read_list(&path).unwrap();
        assert_eq!(
            entries,
            [
                ListEntry { sequence: "ABF10".into(), frame: "0000".into(), line: 2 },
                ListEntry { sequence: "MC1".into(), frame: "0001".into(), line: 3 },
            ]
        );
        for (text, line) in [
            ("ABF10/0000\nABF10\n", 2),
            ("ABF10/0000/x\n", 1),
            ("/0000\n", 1),
            ("ABF10/..\n", 1),
            ("ABF 10/0000\n", 1),
        ] {
            let msg = read_list(&d.list(text)).unwrap_err().to_string();
            let want = format!("{}: line {line}: ", path.display());
            assert!(msg.starts_with(&want) && msg.contains("is not SEQ/FRAME"), "{text:?}: {msg}");
        }
        let msg = read_list(&d.list("ABF10/0000\nMC1/0000\nABF10/0000\n")).unwrap_err().to_string();
        assert!(msg.contains("line 3") && msg.contains("ABF10/0000 repeats line 1"), "{msg}");
        let msg = read_list(&d.list("\n\n")).unwrap_err().to_string();
        assert!(msg.contains("lists no frames"), "{msg}");
        let missing = d.0.join("nope.txt");
        let msg = read_list(&missing).unwrap_err().to_string();
        assert_eq!(msg, format!("list file {} does not exist", missing.display()));
    }

    #[test]
    fn the_directory_is_checked() {
        let missing = std::env::temp_dir().join("gpg-no-such-ho3d-dir");
        let msg = check_dir(&missing).unwrap_err().to_string();
        assert_eq!(msg, format!("HO-3D directory {} does not exist", missing.display()));
        let d = TempHo3d::new("no-train");
        std::fs::remove_dir(d.0.join("train")).unwrap();
        let msg = check_dir(&d.0).unwrap_err().to_string();
        assert!(
            msg.contains(&d.0.display().to_string()) && msg.contains("no train/ directory"),
            "{msg}"
        );
    }

    #[test]
    fn a_listed_frame_without_a_pickle_is_named() {
        let d = TempHo3d::new("no-pickle");
        let msg = read_frame(&d.0, &entry("ABF10", "0003")).unwrap_err().to_string();
        let path = d.0.join("train/ABF10/meta/0003.pkl");
        assert_eq!(msg, format!("ABF10/0003: no annotation file {}", path.display()));
    }

    /// Reads one bad frame and returns its error message, checked to name the frame and the file.
    fn bad_frame_message(name: &str, bytes: &[u8]) -> (FrameError, String) {
        let d = TempHo3d::new(name);
        let path = d.frame("MC1", "0007", bytes);
        let e = read_frame(&d.0, &entry("MC1", "0007")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("MC1/0007: ") && msg.contains(&path.display().to_string()),
            "{msg}"
        );
        (e, msg)
    }

    #[test]
    fn bad_frames_name_the_key_and_what_was_wrong() {
        let (e, msg) = bad_frame_message("shape", &bad_fixture("wrong_shape"));
        assert_eq!(e.category(), "wrong shape");
        assert!(msg.contains("handJoints3D: expected a float32 or float64 array of shape (21, 3), found <f8 array of shape (20, 3)"), "{msg}");

        let (e, msg) = bad_frame_message("dtype", &bad_fixture("wrong_dtype"));
        assert_eq!(e.category(), "wrong dtype");
        assert!(msg.contains("objTrans: expected a float32 or float64 array of shape (3,), found <i4 array of shape (3,)"), "{msg}");

        let (e, msg) = bad_frame_message("nan", &bad_fixture("non_finite"));
        assert_eq!(e.category(), "non-finite value");
        assert!(msg.contains("handTrans: value 1 is not finite (NaN)"), "{msg}");

        let (e, msg) = bad_frame_message("missing", &bad_fixture("missing_key"));
        assert_eq!(e.category(), "missing key");
        assert!(msg.contains("key objCorners3D is missing"), "{msg}");

        let (e, msg) = bad_frame_message("name", &bad_fixture("name_not_text"));
        assert_eq!(e.category(), "object name not text");
        assert!(msg.contains("objName: expected text, found <f8 array of shape (1,)"), "{msg}");
    }

    #[test]
    fn unreadable_pickles_name_the_file_and_the_reason() {
        let good = bad_fixture("good");
        let (e, msg) = bad_frame_message("truncated", &good[..good.len() / 2]);
        assert_eq!(e.category(), "not a readable pickle");
        assert!(msg.contains("truncated") && msg.contains("byte"), "{msg}");

        let (_, msg) = bad_frame_message("text", b"handPose: 0.1 0.2\n");
        assert!(msg.contains("not a pickle"), "{msg}");

        let (e, msg) = bad_frame_message("list", b"\x80\x02]q\x00.");
        assert_eq!(e.category(), "not a dict");
        assert!(msg.contains("holds a list, not a dict of annotations"), "{msg}");

        let d = TempHo3d::new("good");
        d.frame("MC1", "0007", &good);
        assert!(matches!(read_frame(&d.0, &entry("MC1", "0007")), Ok(FrameContent::Annotated(_))));
    }

    #[test]
    fn bad_frames_abort_unless_skipped() {
        let d = TempHo3d::new("policy");
        let good = bad_fixture("good");
        d.frame("MC1", "0000", &good);
        d.frame("MC1", "0001", &bad_fixture("wrong_shape"));
        d.frame("MC1", "0003", &good[..100]);
        d.frame("MC1", "0004", &good);
        let entries =
            read_list(&d.list("MC1/0000\nMC1/0001\nMC1/0002\nMC1/0003\nMC1/0004\n")).unwrap();

        let msg = read_frames(&d.0, &entries, false, || {}).unwrap_err().to_string();
        assert!(
            msg.starts_with("MC1/0001: ")
                && msg.contains("handJoints3D")
                && msg.contains("(20, 3)"),
            "{msg}"
        );
        assert!(msg.contains("--skip-bad"), "{msg}");

        let mut seen = 0;
        let (frames, report) = read_frames(&d.0, &entries, true, || seen += 1).unwrap();
        assert_eq!(seen, 5);
        assert_eq!(frames.iter().map(|f| f.frame.as_str()).collect::<Vec<_>>(), ["0000", "0004"]);
        let skipped: Vec<(String, &str)> =
            report.skipped_bad.iter().map(|(e, err)| (e.to_string(), err.category())).collect();
        assert_eq!(
            skipped,
            [
                ("MC1/0001".to_string(), "wrong shape"),
                ("MC1/0002".to_string(), "no annotation file"),
                ("MC1/0003".to_string(), "not a readable pickle"),
            ]
        );
        let set = into_prepared(frames);
        assert_eq!(set.len(), 2);
        set.check_consistent().unwrap();
        assert_eq!(set.frames[1].frame, "0004");
    }
}
