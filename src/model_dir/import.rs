//! Importing the dissertation author's PyTorch checkpoints: architecture inference from tensor
//! shapes, the check against a named architecture, and the model directory an import writes.

use std::collections::BTreeMap;
use std::path::Path;

use sha2::{Digest, Sha256};

use super::{FeatureSpec, ModelBundle, ModelConfig, Provenance, FORMAT};
use crate::data::features::FeatureFrame;
use crate::model::arch::{ArchSpec, ARCH_NAMES};
use crate::model::pth::read_pth;
use crate::model::weights::{check_against, NamedTensors, WeightsError};

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("cannot infer the architecture: {0}")]
    Infer(String),
    #[error("unknown architecture {name:?}; known: {known}")]
    UnknownArch { name: String, known: String },
    #[error("the checkpoint does not match --arch {arch} (latent {latent}): {mismatch}")]
    ArchMismatch { arch: String, latent: usize, mismatch: WeightsError },
    #[error(transparent)]
    Model(#[from] super::ModelError),
}

/// The Linear layers of one `nn.Sequential`, by index: (index, out, in).
fn linears_of(
    tensors: &NamedTensors,
    net: &str,
) -> Result<Vec<(usize, usize, usize)>, ImportError> {
    let mut found = BTreeMap::new();
    let prefix = format!("{net}.");
    for (name, t) in tensors {
        let Some(rest) = name.strip_prefix(&prefix) else { continue };
        let Some(index) = rest.strip_suffix(".weight").and_then(|i| i.parse::<usize>().ok()) else {
            continue;
        };
        // Linear weights are [out, in]; BatchNorm weights (1-D) share the name pattern.
        if let [out, inp] = t.shape[..] {
            found.insert(index, (out, inp));
        }
    }
    if found.is_empty() {
        return Err(ImportError::Infer(format!("no {net}.N.weight Linear tensors")));
    }
    Ok(found.into_iter().map(|(i, (o, n))| (i, o, n)).collect())
}

/// Checks consecutive Linear layers chain and sit at the `nn.Sequential` indices the layout implies.
fn check_chain(
    net: &str,
    linears: &[(usize, usize, usize)],
    slots: usize,
) -> Result<(), ImportError> {
    for (k, &(index, _, _)) in linears.iter().enumerate() {
        if index != k * slots {
            return Err(ImportError::Infer(format!(
                "{net}.{index}.weight is Linear number {k}; expected it at index {} ({slots} slots per hidden layer)",
                k * slots
            )));
        }
    }
    for pair in linears.windows(2) {
        let ((i0, out0, _), (i1, _, in1)) = (pair[0], pair[1]);
        if out0 != in1 {
            return Err(ImportError::Infer(format!(
                "{net}.{i0}.weight has {out0} outputs but {net}.{i1}.weight takes {in1} inputs"
            )));
        }
    }
    Ok(())
}

/// Infers the architecture from tensor names and shapes, and names it after the dissertation's
/// variant with the same hidden sizes and flags (else `custom`). The tensors are then checked
/// against the inferred architecture in full (every tensor present, shaped, finite; none extra).
pub fn infer_arch(tensors: &NamedTensors) -> Result<ArchSpec, ImportError> {
    let batch_norm = tensors.keys().any(|k| k.ends_with(".running_mean"));
    let slots = if batch_norm { 4 } else { 2 };
    let encoder = linears_of(tensors, "encoder")?;
    let decoder = linears_of(tensors, "decoder")?;
    check_chain("encoder", &encoder, slots)?;
    check_chain("decoder", &decoder, slots)?;

    let encoder_out = encoder.last().unwrap().1;
    if encoder_out % 2 != 0 {
        return Err(ImportError::Infer(format!("the encoder's last Linear has {encoder_out} outputs; mean | log-variance needs an even number")));
    }
    let latent_dim = encoder_out / 2;
    let hand_dim = decoder.last().unwrap().1;
    let decoder_in = decoder[0].2;
    if decoder_in <= latent_dim {
        return Err(ImportError::Infer(format!("the decoder takes {decoder_in} inputs, not more than the latent size {latent_dim}: no condition")));
    }
    let condition_dim = decoder_in - latent_dim;
    let encoder_in = encoder[0].2;
    let encoder_sees_condition = if encoder_in == hand_dim + condition_dim {
        true
    } else if encoder_in == hand_dim {
        false
    } else {
        return Err(ImportError::Infer(format!(
            "the encoder takes {encoder_in} inputs; expected the hand ({hand_dim}) or hand + condition ({})",
            hand_dim + condition_dim
        )));
    };
    let hidden = |l: &[(usize, usize, usize)]| {
        l[..l.len() - 1].iter().map(|&(_, out, _)| out).collect::<Vec<_>>()
    };
    let mut arch = ArchSpec {
        name: "custom".into(),
        hand_dim,
        condition_dim,
        latent_dim,
        encoder_hidden: hidden(&encoder),
        decoder_hidden: hidden(&decoder),
        encoder_sees_condition,
        batch_norm,
        // not recorded in a state dict; the dissertation's only BatchNorm variant used 0.5
        dropout: if batch_norm { 0.5 } else { 0.0 },
    };
    if let Some(name) = ARCH_NAMES
        .iter()
        .find(|n| ArchSpec::named(n, latent_dim).is_some_and(|named| same_network(&named, &arch)))
    {
        arch.name = name.to_string();
    }
    check_against(&arch, tensors)?;
    Ok(arch)
}

/// Equal up to the name (and dropout, which weights do not record).
fn same_network(a: &ArchSpec, b: &ArchSpec) -> bool {
    let strip = |x: &ArchSpec| ArchSpec { name: String::new(), dropout: 0.0, ..x.clone() };
    strip(a) == strip(b)
}

/// The architecture for `--arch NAME`: the named variant at the checkpoint's latent size, with the
/// tensors checked against it (a mismatch names the tensor and both shapes).
pub fn arch_as_named(tensors: &NamedTensors, name: &str) -> Result<ArchSpec, ImportError> {
    let unknown = || ImportError::UnknownArch { name: name.into(), known: ARCH_NAMES.join(", ") };
    ArchSpec::named(name, 1).ok_or_else(unknown)?;
    let encoder = linears_of(tensors, "encoder")?;
    let (index, out, _) = *encoder.last().unwrap();
    if out % 2 != 0 {
        return Err(ImportError::Infer(format!(
            "encoder.{index}.weight has {out} outputs; mean | log-variance needs an even number"
        )));
    }
    let arch = ArchSpec::named(name, out / 2).ok_or_else(unknown)?;
    check_against(&arch, tensors).map_err(|mismatch| ImportError::ArchMismatch {
        arch: name.into(),
        latent: out / 2,
        mismatch,
    })?;
    Ok(arch)
}

/// A checkpoint read and understood: its architecture and weights.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub arch: ArchSpec,
    pub weights: NamedTensors,
    pub sha256: String,
}

/// Reads a `.pth` and infers (or, with `arch`, checks) its architecture.
pub fn read_checkpoint(path: &Path, arch: Option<&str>) -> Result<Checkpoint, ImportError> {
    let weights = read_pth(path)?;
    let arch = match arch {
        Some(name) => arch_as_named(&weights, name)?,
        None => infer_arch(&weights).map_err(|e| match e {
            ImportError::Infer(reason) => {
                ImportError::Infer(format!("{}: {reason}", path.display()))
            }
            other => other,
        })?,
    };
    let bytes = std::fs::read(path).map_err(|e| WeightsError::File {
        file: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(Checkpoint { arch, weights, sha256: hex(&Sha256::digest(&bytes)) })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl Checkpoint {
    /// The model directory of an import: the author's weights under PyTorch names, camera-frame
    /// features (as the dissertation trained), and no scalers (the author never published them),
    /// so decoding in standardised units works and generating in metres is refused.
    pub fn into_bundle(self, source_file: &Path) -> ModelBundle {
        let file_name =
            source_file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let training = serde_json::json!({
            "checkpoint": file_name,
            "checkpoint_sha256": self.sha256,
            "note": "trained by the dissertation's author on HO-3D_v3; its feature scalers were never published, \
                     so inputs and outputs are in the author's standardised units",
        });
        let config = ModelConfig {
            format: FORMAT.into(),
            model_id: format!("{}-import-{}", self.arch.name, &self.sha256[..8]),
            arch: self.arch,
            features: FeatureSpec::new(FeatureFrame::Camera),
            scalers: None,
            latent_bank: None,
            provenance: Provenance {
                source: "import-pth".into(),
                training: Some(training),
                created_by: format!("grasp_pose_gen {}", env!("CARGO_PKG_VERSION")),
                ..Provenance::default()
            },
        };
        ModelBundle::new(config, self.weights)
    }
}

/// The architecture and weights of a model given either as a model directory or as a `.pth`
/// checkpoint (whose architecture is then inferred).
pub fn load_any(path: &Path) -> Result<(ArchSpec, NamedTensors), ImportError> {
    if path.is_dir() {
        let bundle = ModelBundle::load(path)?;
        return Ok((bundle.config.arch, bundle.weights));
    }
    if !path.exists() {
        return Err(WeightsError::File {
            file: path.display().to_string(),
            reason: "no such model directory or .pth file".into(),
        }
        .into());
    }
    let checkpoint = read_checkpoint(path, None)?;
    Ok((checkpoint.arch, checkpoint.weights))
}

/// One line per network, e.g. `decoder 94 -> 256 -> 512 -> 114`.
pub fn describe(arch: &ArchSpec) -> String {
    let dims = |l: Vec<(usize, usize)>| {
        let mut d = vec![l[0].0];
        d.extend(l.iter().map(|x| x.1));
        d.iter().map(usize::to_string).collect::<Vec<_>>().join(" -> ")
    };
    format!(
        "{}: latent {}, condition {}, hand {}\n  encoder {} ({}; output mean | log-variance)\n  decoder {} (input latent | condition)\n  {}",
        arch.name,
        arch.latent_dim,
        arch.condition_dim,
        arch.hand_dim,
        dims(arch.encoder_linears()),
        if arch.encoder_sees_condition { "input hand | condition" } else { "input hand alone" },
        dims(arch.decoder_linears()),
        if arch.batch_norm { "BatchNorm1d + Dropout after each hidden Linear" } else { "no BatchNorm" },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::{filled_weights, HostTensor};

    fn weights_for(arch: &ArchSpec) -> NamedTensors {
        filled_weights(arch, |_| 0.01)
    }

    #[test]
    fn every_named_arch_is_recognised_from_its_tensors() {
        for name in ARCH_NAMES {
            for latent in [32, 64] {
                let arch = ArchSpec::named(name, latent).unwrap();
                assert_eq!(
                    infer_arch(&weights_for(&arch)).unwrap(),
                    arch,
                    "{name} latent {latent}"
                );
            }
        }
    }

    #[test]
    fn other_hidden_sizes_are_custom() {
        let mut arch = ArchSpec::named("cvae_02", 16).unwrap();
        arch.decoder_hidden = vec![300, 512];
        let inferred = infer_arch(&weights_for(&arch)).unwrap();
        assert_eq!(inferred.name, "custom");
        assert_eq!(inferred.decoder_hidden, vec![300, 512]);
    }

    #[test]
    fn a_named_arch_that_does_not_fit_names_tensor_and_shapes() {
        let w = weights_for(&ArchSpec::named("cvae_02", 64).unwrap());
        let msg = arch_as_named(&w, "cvae_02_3").unwrap_err().to_string();
        assert!(
            msg.contains("decoder.0.bias") && msg.contains("[128]") && msg.contains("[256]"),
            "{msg}"
        );
        assert!(arch_as_named(&w, "cvae_99").unwrap_err().to_string().contains("cvae_02_3"));
    }

    #[test]
    fn broken_chains_are_explained() {
        let mut w = weights_for(&ArchSpec::named("cvae_01", 32).unwrap());
        w.insert("decoder.2.weight".into(), HostTensor::new(vec![114, 200], vec![0.0; 114 * 200]));
        let msg = infer_arch(&w).unwrap_err().to_string();
        assert!(msg.contains("decoder.0.weight has 256 outputs") && msg.contains("200"), "{msg}");
    }
}
