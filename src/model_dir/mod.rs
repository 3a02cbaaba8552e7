//! A model directory, the artifact that ties the layers below together: `config.json`
//! (architecture, feature frame, fitted scalers, split, latent bank record, provenance) beside
//! `model.safetensors` (weights in PyTorch state-dict naming), `latent_bank.safetensors` and
//! `quality_calibration.json` ([`quality_calibration`]).

pub mod import;
pub mod quality_calibration;
pub mod synthetic;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::data::features::FeatureFrame;
use crate::data::scaler::{LayoutScaler, ScalerError};
use crate::layout::{condition, hand, FeatureGroup};
use crate::model::arch::ArchSpec;
use crate::model::latent_bank::{LatentBank, LATENT_BANK_FILE};
use crate::model::weights::{self, NamedTensors};
use quality_calibration::{
    read_quality_calibration, write_quality_calibration, QualityCalibration,
};

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const FORMAT: &str = "grasp_pose_gen.model/1";

/// One feature group as recorded in config.json, so a reader can check the layout it was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupRecord {
    pub name: String,
    pub start: usize,
    pub len: usize,
}

fn records(groups: &[FeatureGroup]) -> Vec<GroupRecord> {
    groups.iter().map(|g| GroupRecord { name: g.name.into(), start: g.start, len: g.len }).collect()
}

/// The feature layout and frame a model works in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSpec {
    pub frame: FeatureFrame,
    pub hand_layout: Vec<GroupRecord>,
    pub condition_layout: Vec<GroupRecord>,
}

impl FeatureSpec {
    pub fn new(frame: FeatureFrame) -> Self {
        Self {
            frame,
            hand_layout: records(&hand::GROUPS),
            condition_layout: records(&condition::GROUPS),
        }
    }
}

/// The standard scalers fitted on the training split, one per feature group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scalers {
    pub hand: LayoutScaler,
    pub condition: LayoutScaler,
}

/// Where a model came from and how well it did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// `train` or `import-pth`.
    pub source: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_file: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_sha256: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<crate::data::split::SplitRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_metrics: Option<serde_json::Value>,
    pub created_by: String,
}

/// config.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub format: String,
    /// A short identifier published with every answer (`HandGraspArray.model_id`).
    pub model_id: String,
    pub arch: ArchSpec,
    pub features: FeatureSpec,
    /// Absent for imported checkpoints: the dissertation's author never published the scalers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scalers: Option<Scalers>,
    /// Present when the model samples its latents from a bank of training posteriors
    /// (`latent_bank.safetensors`); absent, it samples N(0, I).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent_bank: Option<LatentBankRecord>,
    pub provenance: Provenance,
}

/// What config.json says of the latent bank.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentBankRecord {
    pub file: String,
    pub entries: usize,
    /// Which frames it holds, in words.
    pub frames: String,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model directory {0} does not exist")]
    NoDirectory(PathBuf),
    #[error("{file}: {reason}")]
    File { file: PathBuf, reason: String },
    // `problem`, not `source`: thiserror would make a field named source the error's cause, and
    // `{:#}` would then print it twice
    #[error("{file}: {problem}")]
    Weights { file: PathBuf, problem: weights::WeightsError },
}

/// A loaded model directory: its config and its weights, checked against each other.
#[derive(Debug, Clone)]
pub struct ModelBundle {
    pub config: ModelConfig,
    pub weights: NamedTensors,
    /// Always as `config.latent_bank` says ([`ModelBundle::with_latent_bank`]).
    pub latent_bank: Option<LatentBank>,
    /// `quality_calibration.json`, when the directory has one.
    pub quality_calibration: Option<QualityCalibration>,
}

impl ModelBundle {
    pub fn load(dir: &Path) -> Result<ModelBundle, ModelError> {
        if !dir.is_dir() {
            return Err(ModelError::NoDirectory(dir.to_path_buf()));
        }
        let config_path = dir.join(CONFIG_FILE);
        let config = read_config(&config_path)?;
        let weights_path = dir.join(WEIGHTS_FILE);
        if !weights_path.is_file() {
            return Err(ModelError::File { file: weights_path, reason: "missing".into() });
        }
        let weights = weights::load_safetensors(&weights_path)
            .and_then(|w| weights::check_against(&config.arch, &w).map(|_| w))
            .map_err(|problem| ModelError::Weights { file: weights_path, problem })?;
        let latent_bank = match &config.latent_bank {
            Some(record) => Some(load_latent_bank(dir, record, config.arch.latent_dim)?),
            None => None,
        };
        let quality_calibration = read_quality_calibration(dir)?;
        Ok(ModelBundle { config, weights, latent_bank, quality_calibration })
    }

    /// A bundle of weights without a latent bank (it samples N(0, I)) or a quality calibration.
    pub fn new(config: ModelConfig, weights: NamedTensors) -> ModelBundle {
        ModelBundle {
            config: ModelConfig { latent_bank: None, ..config },
            weights,
            latent_bank: None,
            quality_calibration: None,
        }
    }

    /// Adds (or replaces) the latent bank, and says so in the config.
    pub fn with_latent_bank(mut self, bank: LatentBank, frames: String) -> ModelBundle {
        self.config.latent_bank = Some(LatentBankRecord {
            file: LATENT_BANK_FILE.into(),
            entries: bank.entries(),
            frames,
        });
        self.latent_bank = Some(bank);
        self
    }

    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| ModelError::File { file: dir.to_path_buf(), reason: e.to_string() })?;
        let config_path = dir.join(CONFIG_FILE);
        let text = serde_json::to_string_pretty(&self.config).expect("a config always serialises");
        std::fs::write(&config_path, text + "\n")
            .map_err(|e| ModelError::File { file: config_path, reason: e.to_string() })?;
        let weights_path = dir.join(WEIGHTS_FILE);
        weights::save_safetensors(&self.weights, &weights_path)
            .map_err(|problem| ModelError::Weights { file: weights_path, problem })?;
        let bank_path = dir.join(LATENT_BANK_FILE);
        match &self.latent_bank {
            Some(bank) => weights::save_safetensors(&bank.to_tensors(), &bank_path)
                .map_err(|problem| ModelError::Weights { file: bank_path, problem })?,
            // a bank left from an earlier model in this directory would not be read, but would mislead
            None if bank_path.exists() => std::fs::remove_file(&bank_path)
                .map_err(|e| ModelError::File { file: bank_path, reason: e.to_string() })?,
            None => {}
        }
        // a stale calibration would be read, and score this model's grasps by another's training hands
        write_quality_calibration(dir, self.quality_calibration.as_ref())
    }
}

fn load_latent_bank(
    dir: &Path,
    record: &LatentBankRecord,
    latent_dim: usize,
) -> Result<LatentBank, ModelError> {
    // the file name is ours, not the config's: a config cannot point outside its directory
    let path = dir.join(LATENT_BANK_FILE);
    if record.file != LATENT_BANK_FILE {
        return Err(ModelError::File {
            file: dir.join(CONFIG_FILE),
            reason: format!(
                "latent_bank.file is {:?}, this build reads {LATENT_BANK_FILE:?}",
                record.file
            ),
        });
    }
    if !path.is_file() {
        return Err(ModelError::File {
            file: path,
            reason: "missing (config.json's latent_bank names it)".into(),
        });
    }
    let tensors = weights::load_safetensors(&path)
        .map_err(|problem| ModelError::Weights { file: path.clone(), problem })?;
    LatentBank::from_tensors(&tensors, latent_dim, record.entries)
        .map_err(|e| ModelError::File { file: path, reason: e.to_string() })
}

/// Reads and checks a `config.json` (the errors name the file).
pub fn read_config(path: &Path) -> Result<ModelConfig, ModelError> {
    let err = |reason: String| ModelError::File { file: path.to_path_buf(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let config: ModelConfig =
        serde_json::from_str(&text).map_err(|e| err(format!("not a model config: {e}")))?;
    if config.format != FORMAT {
        return Err(err(format!("format is {:?}, this build reads {FORMAT:?}", config.format)));
    }
    check_config(&config).map_err(|fault| err(fault.to_string()))?;
    Ok(config)
}

/// A config that disagrees with this build's feature layout.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFault {
    #[error("the feature layout differs from this build's 114/30 layout")]
    FeatureLayout,
    #[error("arch.{field} is {found}, expected {expected}")]
    Dim { field: &'static str, found: usize, expected: usize },
    #[error("scalers.{which}: {reason}")]
    Scaler { which: &'static str, reason: ScalerError },
}

/// The consistency checks a config must pass before any weight is read.
fn check_config(c: &ModelConfig) -> Result<(), ConfigFault> {
    if c.features != FeatureSpec::new(c.features.frame) {
        return Err(ConfigFault::FeatureLayout);
    }
    if c.arch.hand_dim != hand::DIM {
        return Err(ConfigFault::Dim {
            field: "hand_dim",
            found: c.arch.hand_dim,
            expected: hand::DIM,
        });
    }
    if let Some(s) = &c.scalers {
        if c.arch.condition_dim != condition::DIM {
            return Err(ConfigFault::Dim {
                field: "condition_dim",
                found: c.arch.condition_dim,
                expected: condition::DIM,
            });
        }
        s.hand
            .check_layout(&hand::GROUPS)
            .map_err(|reason| ConfigFault::Scaler { which: "hand", reason })?;
        s.condition
            .check_layout(&condition::GROUPS)
            .map_err(|reason| ConfigFault::Scaler { which: "condition", reason })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bank_is_saved_beside_the_weights_and_read_back_and_a_stale_one_removed() {
        let dir = std::env::temp_dir().join(format!("gpg_bundle_bank_{}", std::process::id()));
        let bank = LatentBank::from_encoder_output(&vec![0.25; 2 * 64 * 5], 64);
        let with = crate::model_dir::synthetic::synthetic_bundle(1)
            .with_latent_bank(bank.clone(), "five frames".into());
        with.save(&dir).unwrap();
        let loaded = ModelBundle::load(&dir).unwrap();
        assert_eq!(loaded.latent_bank.as_ref(), Some(&bank));
        assert_eq!(
            loaded.config.latent_bank.as_ref().map(|r| (r.entries, r.frames.as_str())),
            Some((5, "five frames"))
        );
        // the same directory rewritten with a bank-less model: no bank file is left to mislead
        crate::model_dir::synthetic::synthetic_bundle(1).save(&dir).unwrap();
        assert!(!dir.join(LATENT_BANK_FILE).exists());
        let loaded = ModelBundle::load(&dir).unwrap();
        assert!(loaded.latent_bank.is_none() && loaded.config.latent_bank.is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
