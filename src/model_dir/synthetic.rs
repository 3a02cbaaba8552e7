//! A model with random weights and plausible scalers, for tests and benchmarks of the serving path
//! before (or without) a trained model: same architecture, so the same decoding cost, but its
//! hands mean nothing.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::features::FeatureFrame;
use crate::data::scaler::LayoutScaler;
use crate::layout::{condition, hand};
use crate::model::arch::{ArchSpec, DEFAULT_ARCH};
use crate::model_dir::{
    FeatureSpec, ModelBundle, ModelConfig, ModelError, Provenance, Scalers, FORMAT,
};

const LATENT: usize = 64;
const SCALER_ROWS: usize = 64;

/// The bundle of a random cvae_02_3 (latent 64) in the object frame.
pub fn synthetic_bundle(seed: u64) -> ModelBundle {
    let arch = ArchSpec::named(DEFAULT_ARCH, LATENT).expect("the default architecture exists");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let weights = crate::model::cvae::initial_weights(&arch, &mut rng);
    let config = ModelConfig {
        format: FORMAT.to_string(),
        model_id: format!("synthetic-{DEFAULT_ARCH}-seed{seed}"),
        arch,
        features: FeatureSpec::new(FeatureFrame::Object),
        scalers: Some(random_scalers(&mut rng)),
        latent_bank: None,
        provenance: Provenance {
            source: "synthetic".into(),
            created_by: "grasp_pose_gen ros::synthetic".into(),
            ..Default::default()
        },
    };
    ModelBundle::new(config, weights)
}

/// Writes a synthetic model directory (config.json + model.safetensors).
pub fn save_synthetic_model(dir: &Path, seed: u64) -> Result<(), ModelError> {
    synthetic_bundle(seed).save(dir)
}

/// Scalers fitted on random rows spread like HO-3D's: joints within ~10 cm of the object, MANO
/// angles of a few tenths of a radian, boxes of ~10 cm.
fn random_scalers(rng: &mut ChaCha8Rng) -> Scalers {
    let rows: Vec<usize> = (0..SCALER_ROWS).collect();
    let hands: Vec<f32> = (0..SCALER_ROWS * hand::DIM)
        .map(|i| {
            let col = i % hand::DIM;
            let spread = if col < hand::TRANS.start { 0.4 } else { 0.08 };
            rng.gen_range(-spread..spread)
        })
        .collect();
    let conds: Vec<f32> =
        (0..SCALER_ROWS * condition::DIM).map(|_| rng.gen_range(-0.1..0.1)).collect();
    Scalers {
        hand: LayoutScaler::fit(&hand::GROUPS, &hands, hand::DIM, &rows),
        condition: LayoutScaler::fit(&condition::GROUPS, &conds, condition::DIM, &rows),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_models_save_and_load_as_real_ones() {
        let dir = std::env::temp_dir().join(format!("gpg_synthetic_{}", std::process::id()));
        save_synthetic_model(&dir, 4).unwrap();
        let m = ModelBundle::load(&dir).unwrap();
        assert_eq!(m.config.model_id, "synthetic-cvae_02_3-seed4");
        assert_eq!(m.config.arch.latent_dim, LATENT);
        assert!(m.config.scalers.is_some(), "a synthetic model can generate hands in metres");
        std::fs::remove_dir_all(&dir).ok();
    }
}
