//! Named weight tensors on the host, independent of any tensor library: what a `.pth` import
//! produces, what `model.safetensors` holds, and what both the candle model and the small-batch
//! kernel are built from.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use super::arch::ArchSpec;

/// A dense float32 tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl HostTensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "tensor data does not fill its shape"
        );
        Self { shape, data }
    }
}

/// Tensors by PyTorch state-dict name (`decoder.0.weight`, ...).
pub type NamedTensors = BTreeMap<String, HostTensor>;

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{file}: {reason}")]
    File { file: String, reason: String },
    #[error("{file}: {source}")]
    Pth { file: String, source: super::pth::PthError },
    #[error("tensor {name}: expected shape {expected:?}, found {found:?}")]
    Shape { name: String, expected: Vec<usize>, found: Vec<usize> },
    #[error("tensor {name} is missing")]
    Missing { name: String },
    #[error("tensor {name} is not part of a {arch} model")]
    Unexpected { name: String, arch: String },
    #[error("tensor {name} holds a non-finite value")]
    NonFinite { name: String },
}

/// The tensors an architecture needs, with their shapes, in PyTorch naming.
pub fn expected_shapes(arch: &ArchSpec) -> BTreeMap<String, Vec<usize>> {
    let mut out = BTreeMap::new();
    for (net, linears) in [("encoder", arch.encoder_linears()), ("decoder", arch.decoder_linears())]
    {
        let hidden = linears.len() - 1;
        for (k, (inp, outp)) in linears.into_iter().enumerate() {
            let i = arch.linear_index(k);
            out.insert(format!("{net}.{i}.weight"), vec![outp, inp]);
            out.insert(format!("{net}.{i}.bias"), vec![outp]);
            if k < hidden {
                if let Some(b) = arch.batch_norm_index(k) {
                    for p in ["weight", "bias", "running_mean", "running_var"] {
                        out.insert(format!("{net}.{b}.{p}"), vec![outp]);
                    }
                }
            }
        }
    }
    out
}

/// Checks a tensor set against an architecture: every tensor present with its shape, finite, and
/// nothing unexpected (BatchNorm's `num_batches_tracked` counters are tolerated and ignored).
pub fn check_against(arch: &ArchSpec, tensors: &NamedTensors) -> Result<(), WeightsError> {
    let expected = expected_shapes(arch);
    for (name, shape) in &expected {
        let t = tensors.get(name).ok_or_else(|| WeightsError::Missing { name: name.clone() })?;
        if &t.shape != shape {
            return Err(WeightsError::Shape {
                name: name.clone(),
                expected: shape.clone(),
                found: t.shape.clone(),
            });
        }
        if t.data.iter().any(|v| !v.is_finite()) {
            return Err(WeightsError::NonFinite { name: name.clone() });
        }
    }
    if let Some(extra) =
        tensors.keys().find(|k| !expected.contains_key(*k) && !k.ends_with("num_batches_tracked"))
    {
        return Err(WeightsError::Unexpected { name: extra.clone(), arch: arch.name.clone() });
    }
    Ok(())
}

/// Writes tensors as float32 safetensors.
pub fn save_safetensors(tensors: &NamedTensors, path: &Path) -> Result<(), WeightsError> {
    let file = path.display().to_string();
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(n, t)| {
            (n.clone(), t.data.iter().flat_map(|v| v.to_le_bytes()).collect(), t.shape.clone())
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, b, s)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| WeightsError::File { file: file.clone(), reason: e.to_string() })?;
    safetensors::serialize_to_file(views, None, path)
        .map_err(|e| WeightsError::File { file, reason: e.to_string() })
}

/// Reads every tensor of a safetensors file as float32 (F32, F64, F16 and BF16 are converted).
pub fn load_safetensors(path: &Path) -> Result<NamedTensors, WeightsError> {
    let file = path.display().to_string();
    let err = |reason: String| WeightsError::File { file: file.clone(), reason };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| err(format!("not a safetensors file: {e}")))?;
    let mut out = NamedTensors::new();
    for (name, view) in st.tensors() {
        let data = view_to_f32(&view).map_err(|e| err(format!("tensor {name}: {e}")))?;
        out.insert(name, HostTensor::new(view.shape().to_vec(), data));
    }
    Ok(out)
}

/// A tensor stored with a type that is not floating point.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("dtype {0} is not a floating-point type")]
pub struct NotFloat(pub String);

/// Decodes a safetensors view into float32 values.
fn view_to_f32(view: &TensorView) -> Result<Vec<f32>, NotFloat> {
    let b = view.data();
    Ok(match view.dtype() {
        Dtype::F32 => {
            b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
        }
        Dtype::F64 => {
            b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32).collect()
        }
        Dtype::F16 => {
            b.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect()
        }
        Dtype::BF16 => {
            b.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect()
        }
        other => return Err(NotFloat(format!("{other:?}"))),
    })
}

/// Every tensor an architecture needs, element i of each set to `value(i)` (for tests).
#[cfg(test)]
pub(crate) fn filled_weights(arch: &ArchSpec, value: impl Fn(usize) -> f32) -> NamedTensors {
    expected_shapes(arch)
        .into_iter()
        .map(|(n, s)| {
            let len = s.iter().product();
            (n, HostTensor::new(s, (0..len).map(&value).collect()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights_for(arch: &ArchSpec) -> NamedTensors {
        filled_weights(arch, |i| (i as f32 * 0.001).sin())
    }

    #[test]
    fn a_complete_set_passes_and_a_wrong_shape_is_named() {
        let arch = ArchSpec::named("cvae_02", 64).unwrap();
        let mut w = weights_for(&arch);
        assert!(check_against(&arch, &w).is_ok());
        w.insert("decoder.2.weight".into(), HostTensor::new(vec![3, 2], vec![0.0; 6]));
        let msg = check_against(&arch, &w).unwrap_err().to_string();
        assert!(
            msg.contains("decoder.2.weight")
                && msg.contains("[512, 256]")
                && msg.contains("[3, 2]"),
            "{msg}"
        );
    }

    #[test]
    fn batch_norm_tensors_are_expected_for_cvae_03() {
        let arch = ArchSpec::named("cvae_03", 32).unwrap();
        let names = expected_shapes(&arch);
        assert!(names.contains_key("encoder.1.running_var"));
        assert!(names.contains_key("decoder.8.weight"));
    }

    #[test]
    fn safetensors_round_trip() {
        let arch = ArchSpec::named("cvae_01", 32).unwrap();
        let w = weights_for(&arch);
        let dir = std::env::temp_dir().join(format!("gpg-weights-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.safetensors");
        save_safetensors(&w, &path).unwrap();
        assert_eq!(load_safetensors(&path).unwrap(), w);
        std::fs::remove_dir_all(&dir).ok();
    }
}
