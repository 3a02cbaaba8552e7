//! The prepared feature file: every usable HO-3D frame's needed fields, in one safetensors file.
//!
//! `prepare` writes it once from an HO-3D copy; training, splitting and evaluation read it instead
//! of thousands of pickles. On disk (format tag `grasp_pose_gen/prepared-v1`):
//!
//! | tensor        | dtype | shape     | content                                          |
//! |---------------|-------|-----------|--------------------------------------------------|
//! | `hand_pose`   | F32   | [N, 48]   | `handPose` (MANO axis-angle)                     |
//! | `hand_trans`  | F32   | [N, 3]    | `handTrans`                                      |
//! | `hand_joints` | F32   | [N, 21, 3]| `handJoints3D`, HO-3D joint order                |
//! | `obj_trans`   | F32   | [N, 3]    | `objTrans`                                       |
//! | `obj_rot`     | F32   | [N, 3]    | `objRot` (axis-angle; HO-3D's (3, 1) flattened)  |
//! | `obj_corners` | F32   | [N, 8, 3] | `objCorners3D`                                   |
//! | `frame_sequence` | I64 | [N]      | index into the `sequences` name table            |
//! | `frame_object`   | I64 | [N]      | index into the `objects` name table              |
//!
//! Metadata (string to string, as safetensors allows): `format` = `grasp_pose_gen/prepared-v1`;
//! `sequences` and `objects` = JSON arrays of names (in order of first appearance); `frame_ids` = JSON
//! array of the N frame ids (`"0000"`, ...). Rows are in the order of the HO-3D list file. Index
//! tensors keep per-frame names compact and let a Python user select by sequence with one comparison.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use sha2::{Digest, Sha256};

use crate::layout::{condition, hand, NUM_CORNERS, NUM_JOINTS};

/// The format tag written to, and required in, the metadata.
pub const FORMAT: &str = "grasp_pose_gen/prepared-v1";

/// Where one row came from.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct FrameRef {
    pub sequence: String,
    pub frame: String,
    pub object: String,
}

/// Per-frame raw features in camera coordinates, row-major, one row per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PreparedSet {
    pub hand_pose: Vec<f32>,   // [N, 48]
    pub hand_trans: Vec<f32>,  // [N, 3]
    pub hand_joints: Vec<f32>, // [N, 21*3]
    pub obj_trans: Vec<f32>,   // [N, 3]
    pub obj_rot: Vec<f32>,     // [N, 3]
    pub obj_corners: Vec<f32>, // [N, 8*3]
    pub frames: Vec<FrameRef>,
}

#[derive(Debug, thiserror::Error)]
pub enum PreparedError {
    #[error("{file}: {reason}")]
    File { file: String, reason: String },
    #[error("{file}: tensor {name}: {reason}")]
    Tensor { file: String, name: String, reason: String },
    #[error("{file}: metadata {field}: {reason}")]
    Metadata { file: String, field: String, reason: String },
    #[error("prepared set is inconsistent: field {field} holds {found} values, {expected} expected for {frames} frames")]
    Inconsistent { field: String, found: usize, expected: usize, frames: usize },
}

/// The float tensors: name, per-frame shape, and the field holding them.
const FLOAT_TENSORS: [(&str, &[usize]); 6] = [
    ("hand_pose", &[hand::POSE.len]),
    ("hand_trans", &[hand::TRANS.len]),
    ("hand_joints", &[NUM_JOINTS, 3]),
    ("obj_trans", &[condition::TRANS.len]),
    ("obj_rot", &[condition::ROT.len]),
    ("obj_corners", &[NUM_CORNERS, 3]),
];

impl PreparedSet {
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn field(&self, name: &str) -> &[f32] {
        match name {
            "hand_pose" => &self.hand_pose,
            "hand_trans" => &self.hand_trans,
            "hand_joints" => &self.hand_joints,
            "obj_trans" => &self.obj_trans,
            "obj_rot" => &self.obj_rot,
            "obj_corners" => &self.obj_corners,
            _ => unreachable!("{name} is not a prepared tensor"),
        }
    }

    fn field_mut(&mut self, name: &str) -> &mut Vec<f32> {
        match name {
            "hand_pose" => &mut self.hand_pose,
            "hand_trans" => &mut self.hand_trans,
            "hand_joints" => &mut self.hand_joints,
            "obj_trans" => &mut self.obj_trans,
            "obj_rot" => &mut self.obj_rot,
            "obj_corners" => &mut self.obj_corners,
            _ => unreachable!("{name} is not a prepared tensor"),
        }
    }

    /// Checks that every field holds exactly one row per frame.
    pub fn check_consistent(&self) -> Result<(), PreparedError> {
        let n = self.len();
        for (name, row) in FLOAT_TENSORS {
            let expected = n * row.iter().product::<usize>();
            let found = self.field(name).len();
            if found != expected {
                return Err(PreparedError::Inconsistent {
                    field: name.into(),
                    found,
                    expected,
                    frames: n,
                });
            }
        }
        Ok(())
    }

    /// Frame `i`'s hand vector, 114 values in [`crate::layout::hand`] order.
    pub fn hand_vector(&self, i: usize) -> Vec<f32> {
        let mut v = vec![0.0; hand::DIM];
        self.write_hand(i, &mut v);
        v
    }

    /// Frame `i`'s object condition, 30 values in [`crate::layout::condition`] order.
    pub fn condition_vector(&self, i: usize) -> Vec<f32> {
        let mut v = vec![0.0; condition::DIM];
        self.write_condition(i, &mut v);
        v
    }

    /// All hand vectors, [N, 114] row-major.
    pub fn hand_matrix(&self) -> Vec<f32> {
        let mut m = vec![0.0; self.len() * hand::DIM];
        for (i, row) in m.chunks_exact_mut(hand::DIM).enumerate() {
            self.write_hand(i, row);
        }
        m
    }

    /// All conditions, [N, 30] row-major.
    pub fn condition_matrix(&self) -> Vec<f32> {
        let mut m = vec![0.0; self.len() * condition::DIM];
        for (i, row) in m.chunks_exact_mut(condition::DIM).enumerate() {
            self.write_condition(i, row);
        }
        m
    }

    fn write_hand(&self, i: usize, out: &mut [f32]) {
        copy_row(&self.hand_pose, i, out, hand::POSE.range());
        copy_row(&self.hand_trans, i, out, hand::TRANS.range());
        copy_row(&self.hand_joints, i, out, hand::JOINTS.range());
    }

    fn write_condition(&self, i: usize, out: &mut [f32]) {
        copy_row(&self.obj_trans, i, out, condition::TRANS.range());
        copy_row(&self.obj_rot, i, out, condition::ROT.range());
        copy_row(&self.obj_corners, i, out, condition::CORNERS.range());
    }

    /// Writes the set as one safetensors file (see the module documentation for the layout).
    /// The file is written beside its final name and renamed, so a failed write leaves no half file.
    pub fn save(&self, path: &Path) -> Result<(), PreparedError> {
        self.check_consistent()?;
        let file = path.display().to_string();
        let fail = |reason: String| PreparedError::File { file: file.clone(), reason };
        let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !parent.is_dir() {
            return Err(fail(format!(
                "cannot write: directory {} does not exist",
                parent.display()
            )));
        }
        let (sequences, sequence_index) =
            name_table(self.frames.iter().map(|f| f.sequence.as_str()));
        let (objects, object_index) = name_table(self.frames.iter().map(|f| f.object.as_str()));
        let frame_ids: Vec<&str> = self.frames.iter().map(|f| f.frame.as_str()).collect();

        let mut buffers: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, row) in FLOAT_TENSORS {
            let shape = [&[self.len()][..], row].concat();
            buffers.push((
                name,
                Dtype::F32,
                shape,
                self.field(name).iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
        for (name, index) in [("frame_sequence", &sequence_index), ("frame_object", &object_index)]
        {
            buffers.push((
                name,
                Dtype::I64,
                vec![self.len()],
                index.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
        let views = buffers
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.to_string(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| fail(e.to_string()))?;

        let json = |v: &Vec<&str>| serde_json::to_string(v).expect("a list of strings serialises");
        let metadata = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("sequences".to_string(), json(&sequences)),
            ("objects".to_string(), json(&objects)),
            ("frame_ids".to_string(), json(&frame_ids)),
        ]);
        let partial = path.with_file_name(format!(
            ".{}.partial",
            path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ));
        let mut bytes = safetensors::serialize(views, Some(metadata.clone()))
            .map_err(|e| fail(format!("cannot write: {e}")))?;
        if !sort_metadata(&mut bytes, &metadata) {
            return Err(fail(
                "cannot write: safetensors did not put the metadata first in the header".into(),
            ));
        }
        std::fs::write(&partial, bytes).map_err(|e| fail(format!("cannot write: {e}")))?;
        std::fs::rename(&partial, path).map_err(|e| {
            std::fs::remove_file(&partial).ok();
            fail(format!("cannot move the written file into place: {e}"))
        })
    }

    /// Reads and validates a prepared file: format tag, every tensor's dtype and shape, one row per
    /// frame everywhere, finite values, and name indices within their tables.
    pub fn load(path: &Path) -> Result<PreparedSet, PreparedError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| PreparedError::File {
            file: file.clone(),
            reason: format!("cannot read: {e}"),
        })?;
        let (_, header) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| PreparedError::File {
                file: file.clone(),
                reason: format!("not a safetensors file: {e}"),
            })?;
        let st =
            safetensors::SafeTensors::deserialize(&bytes).map_err(|e| PreparedError::File {
                file: file.clone(),
                reason: format!("not a safetensors file: {e}"),
            })?;
        let meta = Metadata { file: &file, map: header.metadata().clone().unwrap_or_default() };
        let format = meta.text("format")?;
        if format != FORMAT {
            return Err(meta.error("format", format!("is {format:?}, expected {FORMAT:?}")));
        }

        let n = frame_count(&st, &file)?;
        let mut set = PreparedSet::default();
        for (name, row) in FLOAT_TENSORS {
            *set.field_mut(name) = read_f32(&st, &file, name, n, row)?;
        }
        let sequences = meta.names("sequences")?;
        let objects = meta.names("objects")?;
        let frame_ids = meta.names("frame_ids")?;
        if frame_ids.len() != n {
            return Err(
                meta.error("frame_ids", format!("holds {} ids for {n} frames", frame_ids.len()))
            );
        }
        let sequence_index = read_index(&st, &file, "frame_sequence", n, sequences.len())?;
        let object_index = read_index(&st, &file, "frame_object", n, objects.len())?;
        set.frames = frame_ids
            .into_iter()
            .enumerate()
            .map(|(i, frame)| FrameRef {
                sequence: sequences[sequence_index[i]].clone(),
                frame,
                object: objects[object_index[i]].clone(),
            })
            .collect();
        Ok(set)
    }
}

/// safetensors writes the metadata from a `HashMap`, in an order that changes from run to run; the
/// same set must give the same bytes (a trained model records the file's SHA-256), so the metadata
/// object, which safetensors writes first in the header, is rewritten in key order. The same
/// entries in another order take the same bytes, so nothing else moves. False if the header is
/// not laid out so.
fn sort_metadata(bytes: &mut [u8], metadata: &HashMap<String, String>) -> bool {
    const OPENING: &[u8] = b"{\"__metadata__\":";
    let sorted: BTreeMap<&String, &String> = metadata.iter().collect();
    let sorted = serde_json::to_vec(&sorted).expect("a map of strings serialises");
    let start = 8 + OPENING.len();
    let written = bytes
        .get(8..start + sorted.len())
        .filter(|h| h.starts_with(OPENING))
        .map(|h| &h[OPENING.len()..]);
    match written.map(serde_json::from_slice::<HashMap<String, String>>) {
        Some(Ok(map)) if &map == metadata => {
            bytes[start..start + sorted.len()].copy_from_slice(&sorted);
            true
        }
        _ => false,
    }
}

fn copy_row(field: &[f32], i: usize, out: &mut [f32], range: std::ops::Range<usize>) {
    let width = range.len();
    out[range].copy_from_slice(&field[i * width..(i + 1) * width]);
}

/// Distinct names in order of first appearance, and each item's index into them.
fn name_table<'a>(items: impl Iterator<Item = &'a str>) -> (Vec<&'a str>, Vec<i64>) {
    let mut names = Vec::new();
    let mut position: HashMap<&str, i64> = HashMap::new();
    let index = items
        .map(|name| {
            *position.entry(name).or_insert_with(|| {
                names.push(name);
                names.len() as i64 - 1
            })
        })
        .collect();
    (names, index)
}

struct Metadata<'a> {
    file: &'a str,
    map: HashMap<String, String>,
}

impl Metadata<'_> {
    fn error(&self, field: &str, reason: String) -> PreparedError {
        PreparedError::Metadata { file: self.file.into(), field: field.into(), reason }
    }

    fn text(&self, field: &str) -> Result<String, PreparedError> {
        self.map.get(field).cloned().ok_or_else(|| self.error(field, "is missing".into()))
    }

    fn names(&self, field: &str) -> Result<Vec<String>, PreparedError> {
        serde_json::from_str(&self.text(field)?)
            .map_err(|e| self.error(field, format!("is not a JSON list of strings: {e}")))
    }
}

fn tensor_error(file: &str, name: &str, reason: String) -> PreparedError {
    PreparedError::Tensor { file: file.into(), name: name.into(), reason }
}

fn tensor<'a>(
    st: &safetensors::SafeTensors<'a>,
    file: &str,
    name: &str,
) -> Result<TensorView<'a>, PreparedError> {
    st.tensor(name).map_err(|_| tensor_error(file, name, "is missing".into()))
}

/// The number of frames, from the first tensor's leading dimension.
fn frame_count(st: &safetensors::SafeTensors, file: &str) -> Result<usize, PreparedError> {
    let view = tensor(st, file, FLOAT_TENSORS[0].0)?;
    view.shape()
        .first()
        .copied()
        .ok_or_else(|| tensor_error(file, FLOAT_TENSORS[0].0, "has no frame dimension".into()))
}

fn read_f32(
    st: &safetensors::SafeTensors,
    file: &str,
    name: &str,
    n: usize,
    row: &[usize],
) -> Result<Vec<f32>, PreparedError> {
    let view = tensor(st, file, name)?;
    let expected = [&[n][..], row].concat();
    if view.dtype() != Dtype::F32 {
        return Err(tensor_error(
            file,
            name,
            format!("has dtype {:?}, expected F32", view.dtype()),
        ));
    }
    if view.shape() != expected.as_slice() {
        return Err(tensor_error(
            file,
            name,
            format!("has shape {:?}, expected {expected:?}", view.shape()),
        ));
    }
    let values: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        let width: usize = row.iter().product();
        return Err(tensor_error(
            file,
            name,
            format!("frame {} holds a non-finite value", k / width),
        ));
    }
    Ok(values)
}

fn read_index(
    st: &safetensors::SafeTensors,
    file: &str,
    name: &str,
    n: usize,
    table_len: usize,
) -> Result<Vec<usize>, PreparedError> {
    let view = tensor(st, file, name)?;
    if view.dtype() != Dtype::I64 || view.shape() != [n] {
        return Err(tensor_error(
            file,
            name,
            format!(
                "has dtype {:?} and shape {:?}, expected I64 [{n}]",
                view.dtype(),
                view.shape()
            ),
        ));
    }
    view.data()
        .chunks_exact(8)
        .enumerate()
        .map(|(i, c)| {
            let v = i64::from_le_bytes(c.try_into().expect("8 bytes"));
            usize::try_from(v).ok().filter(|&v| v < table_len).ok_or_else(|| {
                tensor_error(file, name, format!("frame {i} refers to name {v} of {table_len}"))
            })
        })
        .collect()
}

/// SHA-256 of a file as lowercase hex, recorded as the provenance of models trained on it.
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> PreparedSet {
        let ramp = |len: usize, base: f32| {
            (0..n * len).map(|k| base + k as f32 * 0.25).collect::<Vec<f32>>()
        };
        PreparedSet {
            hand_pose: ramp(48, 0.0),
            hand_trans: ramp(3, 1000.0),
            hand_joints: ramp(63, 2000.0),
            obj_trans: ramp(3, 3000.0),
            obj_rot: ramp(3, 4000.0),
            obj_corners: ramp(24, 5000.0),
            frames: (0..n)
                .map(|i| FrameRef {
                    sequence: ["ABF10", "MC1", "ABF10"][i % 3].into(),
                    frame: format!("{i:04}"),
                    object: ["021_bleach_cleanser", "003_cracker_box", "021_bleach_cleanser"]
                        [i % 3]
                        .into(),
                })
                .collect(),
        }
    }

    fn temp_path(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("gpg-prepared-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("set.safetensors")
    }

    #[test]
    fn round_trip_keeps_values_names_and_order() {
        let set = sample(5);
        let path = temp_path("round-trip");
        set.save(&path).unwrap();
        assert_eq!(PreparedSet::load(&path).unwrap(), set);
        let empty = PreparedSet::default();
        empty.save(&path).unwrap();
        assert!(PreparedSet::load(&path).unwrap().is_empty());
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn the_same_set_is_written_as_the_same_bytes() {
        let set = sample(4);
        let path = temp_path("same-bytes");
        let written: Vec<Vec<u8>> = (0..8)
            .map(|_| {
                set.save(&path).unwrap();
                std::fs::read(&path).unwrap()
            })
            .collect();
        assert!(
            written.iter().all(|w| w == &written[0]),
            "the metadata order changes from one save to the next"
        );
        let header = String::from_utf8_lossy(&written[0][8..300]).into_owned();
        let at = |key: &str| {
            header.find(&format!("\"{key}\":")).unwrap_or_else(|| panic!("{key}: {header}"))
        };
        assert!(
            at("format") < at("frame_ids")
                && at("frame_ids") < at("objects")
                && at("objects") < at("sequences"),
            "{header}"
        );
        assert_eq!(PreparedSet::load(&path).unwrap(), set);
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn vectors_follow_the_layout() {
        let set = sample(3);
        let h = set.hand_vector(1);
        assert_eq!(h.len(), hand::DIM);
        assert_eq!(&h[hand::POSE.range()], &set.hand_pose[48..96]);
        assert_eq!(&h[hand::TRANS.range()], &set.hand_trans[3..6]);
        assert_eq!(&h[hand::JOINTS.range()], &set.hand_joints[63..126]);
        let c = set.condition_vector(2);
        assert_eq!(&c[condition::TRANS.range()], &set.obj_trans[6..9]);
        assert_eq!(&c[condition::ROT.range()], &set.obj_rot[6..9]);
        assert_eq!(&c[condition::CORNERS.range()], &set.obj_corners[48..72]);
        assert_eq!(&set.hand_matrix()[hand::DIM..2 * hand::DIM], h.as_slice());
        assert_eq!(&set.condition_matrix()[2 * condition::DIM..], c.as_slice());
    }

    #[test]
    fn an_inconsistent_set_is_not_written() {
        let mut set = sample(2);
        set.obj_rot.pop();
        let msg = set.save(&temp_path("inconsistent")).unwrap_err().to_string();
        assert!(
            msg.contains("obj_rot") && msg.contains("5 values") && msg.contains("6 expected"),
            "{msg}"
        );
    }

    /// Rewrites a saved file with one tensor replaced, to check that load() names what is wrong.
    fn save_with(
        path: &Path,
        set: &PreparedSet,
        name: &str,
        dtype: Dtype,
        shape: Vec<usize>,
        bytes: Vec<u8>,
    ) {
        set.save(path).unwrap();
        let original = std::fs::read(path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&original).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&original).unwrap();
        let mut views: Vec<(String, TensorView)> =
            st.tensors().into_iter().filter(|(n, _)| n != name).collect();
        views.push((name.to_string(), TensorView::new(dtype, shape, &bytes).unwrap()));
        safetensors::serialize_to_file(views, header.metadata().clone(), path).unwrap();
    }

    #[test]
    fn load_names_the_file_and_the_bad_tensor() {
        let set = sample(4);
        let path = temp_path("bad-tensor");
        let file = path.display().to_string();

        save_with(&path, &set, "hand_joints", Dtype::F32, vec![4, 20, 3], vec![0; 4 * 60 * 4]);
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(
            msg.contains(&file) && msg.contains("hand_joints") && msg.contains("[4, 21, 3]"),
            "{msg}"
        );

        save_with(&path, &set, "obj_rot", Dtype::F64, vec![4, 3], vec![0; 4 * 3 * 8]);
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(msg.contains("obj_rot") && msg.contains("F64"), "{msg}");

        let nan: Vec<u8> =
            (0..12).flat_map(|k| if k == 7 { f32::NAN } else { 0.0 }.to_le_bytes()).collect();
        save_with(&path, &set, "obj_trans", Dtype::F32, vec![4, 3], nan);
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(
            msg.contains("obj_trans") && msg.contains("frame 2") && msg.contains("non-finite"),
            "{msg}"
        );

        let bad_index: Vec<u8> = [0i64, 1, 9, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        save_with(&path, &set, "frame_object", Dtype::I64, vec![4], bad_index);
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(
            msg.contains("frame_object") && msg.contains("frame 2 refers to name 9 of 2"),
            "{msg}"
        );

        std::fs::write(&path, b"not a safetensors file at all").unwrap();
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(msg.contains(&file) && msg.contains("not a safetensors file"), "{msg}");
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn load_checks_the_metadata() {
        let set = sample(3);
        let path = temp_path("bad-metadata");
        set.save(&path).unwrap();
        let original = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&original).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&original).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        meta.insert("frame_ids".into(), "[\"0000\"]".into());
        safetensors::serialize_to_file(st.tensors(), Some(meta.clone()), &path).unwrap();
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(msg.contains("frame_ids") && msg.contains("1 ids for 3 frames"), "{msg}");
        meta.insert("format".into(), "something else".into());
        safetensors::serialize_to_file(st.tensors(), Some(meta), &path).unwrap();
        let msg = PreparedSet::load(&path).unwrap_err().to_string();
        assert!(msg.contains("format") && msg.contains(FORMAT), "{msg}");
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn sha256_of_a_known_file() {
        let path = temp_path("sha");
        std::fs::write(&path, b"abc").unwrap();
        assert_eq!(
            file_sha256(&path).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }
}
