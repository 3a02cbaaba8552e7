//! `grasp_pose_gen calibrate`: fits a model's quality calibration on its own training part and
//! writes DIR/quality_calibration.json, touching nothing else in the directory.

use std::path::PathBuf;

use anyhow::{anyhow, Context};

use crate::data::prepared::{file_sha256, PreparedSet};
use crate::data::split::rebuild;
use crate::model_dir::quality_calibration::{
    write_quality_calibration, FittedOn, QUALITY_CALIBRATION_FILE,
};
use crate::model_dir::{read_config, CONFIG_FILE};
use crate::quality::calibration::fit_on_rows;

/// Fit the quality calibration of a model (the ranges of its training hands' bone lengths and
/// flexions, and their grasps' penetration, contact and opposition per object, which grasp scores
/// are calibrated on) and write DIR/quality_calibration.json. The weights and config are not
/// touched. The data file must be the one the model was trained on: its training part is rebuilt
/// from the split recorded in DIR/config.json.
#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// Model directory.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// The prepared feature file the model was trained on.
    #[arg(long, value_name = "FILE.safetensors")]
    pub data: PathBuf,
}

pub fn run(a: CalibrateArgs) -> anyhow::Result<()> {
    let config_path = a.model.join(CONFIG_FILE);
    let config = read_config(&config_path)?;
    let record = config
        .provenance
        .split
        .as_ref()
        .ok_or_else(|| anyhow!("{}: the model records no split (an imported checkpoint?), so its training hands are unknown", config_path.display()))?;
    let set = PreparedSet::load(&a.data)?;
    let data_sha256 =
        file_sha256(&a.data).with_context(|| format!("{}: cannot hash", a.data.display()))?;
    if let Some(recorded) = &config.provenance.data_sha256 {
        if *recorded != data_sha256 {
            // the split is rebuilt by sequence names, so a re-prepared copy of the same data works
            eprintln!("note: {} has SHA-256 {data_sha256}, the model was trained on a file with {recorded}; fitting on the recorded split's sequences in it", a.data.display());
        }
    }
    anyhow::ensure!(
        set.len() == record.frames,
        "{}: {} frames, but the model's split was made on {} (is this the data file it was trained on?)",
        a.data.display(),
        set.len(),
        record.frames
    );
    let sequences: Vec<&str> = set.frames.iter().map(|f| f.sequence.as_str()).collect();
    let split = rebuild(record, &sequences).map_err(|e| anyhow!("{}: {e}", a.data.display()))?;
    anyhow::ensure!(
        !split.train.is_empty(),
        "{}: the model's training part has no frames in this file",
        a.data.display()
    );
    let objects: Vec<&str> = set.frames.iter().map(|f| f.object.as_str()).collect();
    let fitted_on = FittedOn {
        data_file: a.data.display().to_string(),
        data_sha256,
        train_frames: split.train.len(),
        validation_frames: split.val.len(),
    };
    let calibration =
        fit_on_rows(&set.hand_matrix(), &set.condition_matrix(), &objects, &split, fitted_on)
            .map_err(|e| anyhow!("{}: {e}", a.data.display()))?;
    write_quality_calibration(&a.model, Some(&calibration))?;
    println!(
        "wrote {} ({} training frames of {} objects)",
        a.model.join(QUALITY_CALIBRATION_FILE).display(),
        split.train.len(),
        calibration.objects.len()
    );
    Ok(())
}
