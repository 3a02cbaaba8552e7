//! The training entry point: a prepared file in, a model directory's contents out (weights, latent
//! bank, quality calibration, provenance, the test part's figures, the training history).

use std::path::Path;

use crate::data::prepared::{file_sha256, PreparedSet};
use crate::data::split::{Split, SplitPart};
use crate::eval::{evaluate_part, EvalOptions, EvalReport};
use crate::model::latent_bank::MAX_BANK_ENTRIES;
use crate::model_dir::quality_calibration::FittedOn;
use crate::model_dir::{FeatureSpec, ModelBundle, ModelConfig, Provenance, FORMAT};
use crate::quality::calibration::fit_on_rows;
use crate::sampler::{GraspModel, DEFAULT_OVERSAMPLE};

use super::{
    prepare_features, train, training_bank, Augment, EpochMetrics, PreparedFeatures, TrainError,
    TrainOptions, TrainingData,
};

/// A training run: the options, and what the model directory records beside the weights.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub options: TrainOptions,
    pub augment: Augment,
    /// Identifier published with every answer.
    pub model_id: String,
    /// Samples per frame of the final test evaluation.
    pub eval_samples: usize,
}

/// What [`train_model`] reports as it goes.
pub enum Progress<'a> {
    /// The features are prepared and split; training starts.
    Started(&'a Split),
    Epoch(&'a EpochMetrics),
    /// The weights are trained; the bank, calibration and test evaluation follow.
    Trained {
        seconds: f64,
        best_epoch: usize,
    },
}

/// A trained model with everything its directory holds, and the figures of its training.
pub struct TrainedModel {
    pub bundle: ModelBundle,
    pub history: Vec<EpochMetrics>,
    pub best_epoch: usize,
    /// The held-out test part scored as `eval` would.
    pub test_report: EvalReport,
}

/// Trains on `set` (read from `data_file`, which the provenance names and hashes), keeps the weights
/// of the epoch with the lowest validation best-of-16 MPJPE, adds a latent bank of training frames
/// and the quality calibration fitted on the training hands, and scores the test part.
pub fn train_model(
    request: &TrainRequest,
    set: &PreparedSet,
    data_file: &Path,
    mut on_progress: impl FnMut(Progress),
) -> Result<TrainedModel, TrainError> {
    let opts = &request.options;
    let file = data_file.display().to_string();
    let data = TrainingData {
        hands_cam: set.hand_matrix(),
        conds_cam: set.condition_matrix(),
        sequences: set.frames.iter().map(|f| f.sequence.as_str()).collect(),
        objects: set.frames.iter().map(|f| f.object.as_str()).collect(),
    };
    let features = prepare_features(
        &data,
        opts.settings.frame,
        opts.settings.split,
        opts.settings.split_seed,
        request.augment,
    )
    .map_err(|reason| TrainError::InData { file: file.clone(), reason: Box::new(reason) })?;
    let s = &features.split;
    on_progress(Progress::Started(s));
    let trained = train(&features, opts, |m| on_progress(Progress::Epoch(m)))?;
    on_progress(Progress::Trained { seconds: trained.seconds, best_epoch: trained.best_epoch });

    let data_sha256 =
        file_sha256(data_file).map_err(|source| TrainError::Hash { file: file.clone(), source })?;
    let config = ModelConfig {
        format: FORMAT.into(),
        model_id: request.model_id.clone(),
        arch: trained.arch.clone(),
        features: FeatureSpec::new(opts.settings.frame),
        scalers: Some(features.scalers.clone()),
        latent_bank: None,
        provenance: Provenance {
            source: "train".into(),
            data_file: Some(file.clone()),
            data_sha256: Some(data_sha256.clone()),
            split: Some(features.split_record.clone()),
            training: Some(serde_json::json!({
                "options": opts, "augment": request.augment, "best_epoch": trained.best_epoch, "seconds": trained.seconds,
                "frames": { "train": s.train.len(), "val": s.val.len(), "test": s.test.len() },
            })),
            final_metrics: None,
            created_by: format!("grasp_pose_gen {}", env!("CARGO_PKG_VERSION")),
        },
    };
    let mut bundle = with_latent_bank(ModelBundle::new(config, trained.best), &features)?;
    let fitted_on = FittedOn {
        data_file: file.clone(),
        data_sha256,
        train_frames: s.train.len(),
        validation_frames: s.val.len(),
    };
    let calibration = fit_on_rows(&data.hands_cam, &data.conds_cam, &data.objects, s, fitted_on)
        .map_err(|reason| TrainError::Calibration { file: file.clone(), reason })?;
    bundle.quality_calibration = Some(calibration);
    let model = GraspModel::from_bundle(bundle.clone())?;
    let eval_opts = EvalOptions::new(request.eval_samples, DEFAULT_OVERSAMPLE, 0);
    let test_report = evaluate_part(
        &model,
        bundle.quality_calibration.as_ref(),
        set,
        SplitPart::Test,
        &eval_opts,
    )
    .map_err(|reason| TrainError::Evaluation { file, reason })?;
    bundle.config.provenance.final_metrics = Some(serde_json::to_value(&test_report)?);
    Ok(TrainedModel {
        bundle,
        history: trained.history,
        best_epoch: trained.best_epoch,
        test_report,
    })
}

/// The kept weights' bank of up to MAX_BANK_ENTRIES training frames, added to the bundle.
fn with_latent_bank(
    bundle: ModelBundle,
    features: &PreparedFeatures,
) -> Result<ModelBundle, TrainError> {
    let (bank, train_frames) =
        training_bank(&bundle.config.arch, &bundle.weights, features, MAX_BANK_ENTRIES)?;
    let frames = format!("{} of the {train_frames} training frames, evenly spaced", bank.entries());
    Ok(bundle.with_latent_bank(bank, frames))
}

impl TrainedModel {
    /// Writes the model directory `dir`, its metrics.csv (one row per epoch) and
    /// training_curves.png (titled `title`).
    pub fn save(&self, dir: &Path, title: &str) -> Result<(), TrainError> {
        self.bundle.save(dir)?;
        let csv = dir.join("metrics.csv");
        std::fs::write(&csv, metrics_csv(&self.history))
            .map_err(|source| TrainError::Write { file: csv.display().to_string(), source })?;
        crate::plot::training_curves(
            &self.history,
            self.best_epoch,
            title,
            &dir.join("training_curves.png"),
        )
        .map_err(|reason| TrainError::Plot { file: "training_curves.png".into(), reason })
    }
}

fn metrics_csv(history: &[EpochMetrics]) -> String {
    let mut out = String::from(
        "epoch,train_loss,val_loss,val_recon,val_pose,val_trans,val_joints,val_kl,val_mpjpe_mm_k1,val_mpjpe_mm_best_of_16,seconds\n",
    );
    for m in history {
        out += &format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.3},{:.3},{:.4}\n",
            m.epoch,
            m.train_loss,
            m.val_loss,
            m.val_recon,
            m.val_pose,
            m.val_trans,
            m.val_joints,
            m.val_kl,
            m.val_mpjpe_mm_k1,
            m.val_mpjpe_mm_best_of_k,
            m.seconds
        );
    }
    out
}
