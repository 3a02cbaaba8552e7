//! Reading PyTorch checkpoints (`torch.save(model.state_dict(), ...)`, the zip format of PyTorch
//! 1.6 and later) into host tensors.
//!
//! Such a file is a zip holding `<name>/data.pkl`, a pickled `OrderedDict` whose values rebuild
//! tensors (`torch._utils._rebuild_tensor_v2`) from storages stored as `<name>/data/<key>`. candle's
//! pickle reader decodes the dict into (name, dtype, shape, strides, offset, storage); the storage
//! bytes are read here, so that any stride and offset is honoured and every failure names the file.

use std::io::Read;
use std::path::Path;

use candle_core::pickle::{Object, Stack, TensorInfo};
use candle_core::DType;

use super::weights::{HostTensor, NamedTensors, NotFloat, WeightsError};

/// Keys under which training scripts commonly nest the state dict in a larger checkpoint dict.
const NESTED_STATE_DICT_KEYS: [&str; 2] = ["state_dict", "model_state_dict"];

/// Reads every floating-point tensor of a `.pth` state dict as float32, row-major.
/// Integer tensors are refused, except BatchNorm's `num_batches_tracked` counters, which are skipped.
pub fn read_pth(path: &Path) -> Result<NamedTensors, WeightsError> {
    let err = |source: PthError| WeightsError::Pth { file: path.display().to_string(), source };
    let mut zip = open_checkpoint_zip(path).map_err(err)?;
    let infos = read_tensor_infos(&mut zip).map_err(err)?;
    let mut out = NamedTensors::new();
    for info in infos {
        if info.name.ends_with("num_batches_tracked") {
            continue;
        }
        let tensor = read_tensor(&mut zip, &info)
            .map_err(|e| err(PthError::Tensor { name: info.name.clone(), source: Box::new(e) }))?;
        out.insert(info.name, tensor);
    }
    Ok(out)
}

/// What is wrong with a `.pth` checkpoint (the file is named by [`WeightsError::Pth`]).
#[derive(Debug, thiserror::Error)]
pub enum PthError {
    #[error("cannot open: {0}")]
    Open(std::io::Error),
    #[error("not a zip archive ({0}); a PyTorch checkpoint saved by torch.save is a zip holding data.pkl")]
    NotZip(zip::result::ZipError),
    #[error("storages are {0:?}-endian; only little-endian checkpoints are supported")]
    NotLittleEndian(String),
    #[error("cannot read {entry}: {reason}")]
    Entry { entry: String, reason: String },
    #[error("no data.pkl in the zip archive: not a PyTorch checkpoint")]
    NoPickle,
    #[error("cannot parse data.pkl: {0}")]
    Unpickle(String),
    #[error("data.pkl does not hold a dict; expected a state dict saved with torch.save")]
    NotADict,
    #[error("data.pkl holds no tensors; expected a state dict saved with torch.save")]
    NoTensors,
    #[error("tensor {name}: {source}")]
    Tensor { name: String, source: Box<PthError> },
    #[error("malformed tensor record in data.pkl")]
    MalformedRecord,
    #[error("{0}")]
    Record(String),
    #[error("storage {path} missing from the archive: {reason}")]
    StorageMissing { path: String, reason: zip::result::ZipError },
    #[error("storage size {0} overflows")]
    StorageOverflow(usize),
    #[error("storage {path} holds {found} bytes, the pickle says {expected}")]
    StorageSize { path: String, found: u64, expected: usize },
    #[error("cannot read storage {path}: {reason}")]
    ReadStorage { path: String, reason: std::io::Error },
    #[error(transparent)]
    NotFloat(#[from] NotFloat),
    #[error("shape {shape:?} and strides {stride:?} differ in rank")]
    Rank { shape: Vec<usize>, stride: Vec<usize> },
    #[error("element count overflows")]
    CountOverflow,
    #[error("strides overflow")]
    StrideOverflow,
    #[error("shape {shape:?} with strides {stride:?} at offset {offset} reaches element {last}, beyond the storage's {len}")]
    BeyondStorage { shape: Vec<usize>, stride: Vec<usize>, offset: usize, last: usize, len: usize },
}

type Zip = zip::ZipArchive<std::io::BufReader<std::fs::File>>;

/// Opens the zip and checks it looks like a PyTorch checkpoint, before the pickle is parsed.
fn open_checkpoint_zip(path: &Path) -> Result<Zip, PthError> {
    let f = std::fs::File::open(path).map_err(PthError::Open)?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(f)).map_err(PthError::NotZip)?;
    let byteorder = zip.file_names().find(|n| n.ends_with("/byteorder")).map(str::to_owned);
    if let Some(order) = byteorder {
        let text = String::from_utf8_lossy(&read_entry(&mut zip, &order)?).trim().to_owned();
        if text != "little" {
            return Err(PthError::NotLittleEndian(text));
        }
    }
    Ok(zip)
}

fn read_entry(zip: &mut Zip, name: &str) -> Result<Vec<u8>, PthError> {
    let failed = |reason: String| PthError::Entry { entry: name.to_owned(), reason };
    let mut entry = zip.by_name(name).map_err(|e| failed(e.to_string()))?;
    let mut bytes = Vec::new();
    entry.read_to_end(&mut bytes).map_err(|e| failed(e.to_string()))?;
    Ok(bytes)
}

/// Parses data.pkl with candle's unpickler and lists the tensors of the state dict (or of a state
/// dict nested under a common key of a larger checkpoint dict).
fn read_tensor_infos(zip: &mut Zip) -> Result<Vec<TensorInfo>, PthError> {
    let pickle =
        zip.file_names().find(|n| n.ends_with("/data.pkl") || *n == "data.pkl").map(str::to_owned);
    let pickle = pickle.ok_or(PthError::NoPickle)?;
    let bytes = read_entry(zip, &pickle)?;
    let entries = match unpickle(&bytes)? {
        Object::Dict(entries) => entries,
        _ => return Err(PthError::NotADict),
    };
    let storage_dir = Path::new(pickle.strip_suffix(".pkl").unwrap_or(&pickle)).to_path_buf();
    let mut infos = tensor_infos(entries.clone(), &storage_dir)?;
    if infos.is_empty() {
        if let Some(nested) = nested_state_dict(entries) {
            infos = tensor_infos(nested, &storage_dir)?;
        }
    }
    if infos.is_empty() {
        return Err(PthError::NoTensors);
    }
    Ok(infos)
}

fn unpickle(bytes: &[u8]) -> Result<Object, PthError> {
    let mut stack = Stack::empty();
    stack.read_loop(&mut std::io::Cursor::new(bytes)).map_err(|e| PthError::Unpickle(plain(e)))?;
    stack.finalize().map_err(|e| PthError::Unpickle(plain(e)))
}

/// A candle error's message without the backtrace candle attaches when RUST_BACKTRACE is set.
fn plain(e: candle_core::Error) -> String {
    match e {
        candle_core::Error::WithBacktrace { inner, .. } => plain(*inner),
        candle_core::Error::Context { inner, context } => format!("{context}: {}", plain(*inner)),
        other => other.to_string().trim().to_owned(),
    }
}

fn nested_state_dict(entries: Vec<(Object, Object)>) -> Option<Vec<(Object, Object)>> {
    entries.into_iter().find_map(|(k, v)| match (k, v) {
        (Object::Unicode(k), Object::Dict(d)) if NESTED_STATE_DICT_KEYS.contains(&k.as_str()) => {
            Some(d)
        }
        _ => None,
    })
}

/// The tensors among a dict's entries; other values (non-tensor metadata) are passed over.
fn tensor_infos(
    entries: Vec<(Object, Object)>,
    storage_dir: &Path,
) -> Result<Vec<TensorInfo>, PthError> {
    let mut infos = Vec::new();
    for (key, value) in entries {
        let Object::Unicode(name) = &key else { continue };
        let name = name.clone();
        let in_tensor = |e: PthError| PthError::Tensor { name: name.clone(), source: Box::new(e) };
        if !rebuild_is_well_formed(&value) {
            return Err(in_tensor(PthError::MalformedRecord));
        }
        match value.into_tensor_info(key, storage_dir) {
            Ok(Some(info)) => infos.push(info),
            Ok(None) => {}
            Err(e) => return Err(in_tensor(PthError::Record(plain(e)))),
        }
    }
    Ok(infos)
}

/// candle's `into_tensor_info` indexes the rebuild tuples without checking their length, so a
/// corrupt record would panic inside it; the lengths it relies on are checked here first. Other
/// malformations (a non-tuple where a tuple belongs, ...) candle reports as errors itself, and
/// values that are not tensor records at all it ignores.
fn rebuild_is_well_formed(value: &Object) -> bool {
    let Object::Reduce { callable, args } = value else { return true };
    let Object::Class { module_name, class_name } = callable.as_ref() else { return true };
    let tuple = |o: &Object| match o {
        Object::Tuple(t) => Some(t.len()),
        _ => None,
    };
    match (module_name.as_str(), class_name.as_str(), args.as_ref()) {
        ("torch._tensor", "_rebuild_from_type_v2", Object::Tuple(t)) => {
            t.len() >= 3
                && rebuild_is_well_formed(&Object::Reduce {
                    callable: Box::new(t[0].clone()),
                    args: Box::new(t[2].clone()),
                })
        }
        ("torch._utils", "_rebuild_parameter", Object::Tuple(t)) => {
            t.first().is_some_and(rebuild_is_well_formed)
        }
        ("torch._utils", "_rebuild_tensor_v2", Object::Tuple(t)) => {
            t.len() >= 4
                && matches!(&t[0], Object::PersistentLoad(storage) if tuple(storage).is_some_and(|n| n >= 5))
        }
        _ => true,
    }
}

/// Reads one tensor's storage and gathers its elements in row-major order.
fn read_tensor(zip: &mut Zip, info: &TensorInfo) -> Result<HostTensor, PthError> {
    let element_bytes = float_element_bytes(info.dtype)?;
    let path = info.path.clone();
    let mut entry = zip
        .by_name(&info.path)
        .map_err(|reason| PthError::StorageMissing { path: path.clone(), reason })?;
    let expected_bytes = info
        .storage_size
        .checked_mul(element_bytes)
        .ok_or(PthError::StorageOverflow(info.storage_size))?;
    if entry.size() != expected_bytes as u64 {
        return Err(PthError::StorageSize { path, found: entry.size(), expected: expected_bytes });
    }
    let mut bytes = Vec::with_capacity(expected_bytes);
    entry.read_to_end(&mut bytes).map_err(|reason| PthError::ReadStorage { path, reason })?;
    let storage = decode_floats(&bytes, info.dtype);
    let shape = info.layout.dims().to_vec();
    let offset = info.layout.start_offset() / element_bytes;
    let data = gather_strided(&storage, &shape, info.layout.stride(), offset)?;
    Ok(HostTensor::new(shape, data))
}

fn float_element_bytes(dtype: DType) -> Result<usize, NotFloat> {
    match dtype {
        DType::F32 => Ok(4),
        DType::F64 => Ok(8),
        DType::F16 | DType::BF16 => Ok(2),
        other => Err(NotFloat(format!("{other:?}"))),
    }
}

/// Little-endian storage bytes to float32.
fn decode_floats(bytes: &[u8], dtype: DType) -> Vec<f32> {
    match dtype {
        DType::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        DType::F16 => {
            bytes.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect()
        }
        DType::BF16 => bytes
            .chunks_exact(2)
            .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        _ => bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect(),
    }
}

/// Elements `offset + sum(index_d * stride_d)` for every index in row-major order, bounds-checked.
fn gather_strided(
    storage: &[f32],
    shape: &[usize],
    stride: &[usize],
    offset: usize,
) -> Result<Vec<f32>, PthError> {
    if shape.len() != stride.len() {
        return Err(PthError::Rank { shape: shape.to_vec(), stride: stride.to_vec() });
    }
    let count =
        shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).ok_or(PthError::CountOverflow)?;
    if count == 0 {
        return Ok(Vec::new());
    }
    let last = shape
        .iter()
        .zip(stride)
        .try_fold(offset, |acc, (&d, &s)| (d - 1).checked_mul(s).and_then(|x| acc.checked_add(x)))
        .ok_or(PthError::StrideOverflow)?;
    if last >= storage.len() {
        return Err(PthError::BeyondStorage {
            shape: shape.to_vec(),
            stride: stride.to_vec(),
            offset,
            last,
            len: storage.len(),
        });
    }
    let mut data = Vec::with_capacity(count);
    let mut index = vec![0usize; shape.len()];
    for _ in 0..count {
        let at = offset + index.iter().zip(stride).map(|(i, s)| i * s).sum::<usize>();
        data.push(storage[at]);
        // odometer increment, last axis fastest
        for axis in (0..shape.len()).rev() {
            index[axis] += 1;
            if index[axis] < shape[axis] {
                break;
            }
            index[axis] = 0;
        }
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contiguous_and_transposed_layouts_gather_row_major() {
        let storage: Vec<f32> = (0..10).map(|v| v as f32).collect();
        assert_eq!(
            gather_strided(&storage, &[2, 3], &[3, 1], 1).unwrap(),
            vec![1., 2., 3., 4., 5., 6.]
        );
        // a [2, 3] view of a transposed [3, 2] storage
        assert_eq!(
            gather_strided(&storage, &[2, 3], &[1, 2], 0).unwrap(),
            vec![0., 2., 4., 1., 3., 5.]
        );
        assert_eq!(gather_strided(&storage, &[], &[], 4).unwrap(), vec![4.0]);
        assert!(gather_strided(&storage, &[0, 3], &[3, 1], 0).unwrap().is_empty());
    }

    #[test]
    fn a_view_past_its_storage_is_refused() {
        let storage = vec![0.0f32; 6];
        let msg = gather_strided(&storage, &[2, 3], &[3, 1], 1).unwrap_err().to_string();
        assert!(msg.contains("beyond the storage"), "{msg}");
    }

    #[test]
    fn integer_storages_are_refused_by_name() {
        assert!(float_element_bytes(DType::I64)
            .unwrap_err()
            .to_string()
            .contains("not a floating-point"));
        assert_eq!(float_element_bytes(DType::BF16), Ok(2));
    }
}
