//! `grasp_pose_gen train`: trains a CVAE on a prepared file and writes a model directory.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};

use crate::data::prepared::PreparedSet;
use crate::eval::EvalReport;
use crate::train::{
    train_model, Augment, EngineKind, EpochMetrics, Progress, TrainOptions, TrainRequest,
    TrainSettings,
};

/// Train a CVAE on a prepared file (see `prepare`) and write DIR/config.json, DIR/model.safetensors,
/// DIR/latent_bank.safetensors, DIR/quality_calibration.json (the training hands' ranges and
/// grasp figures the score is calibrated on), DIR/metrics.csv and DIR/training_curves.png. The
/// weights of the epoch with the lowest validation generation error (best-of-16 MPJPE) are kept;
/// the held-out test part is scored at the end (as `eval` would).
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Prepared feature file (from `prepare`).
    #[arg(long, value_name = "FILE.safetensors")]
    pub data: PathBuf,
    /// Model directory to write.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[command(flatten)]
    pub settings: TrainSettings,
    /// Training engine (default: native, or candle for cvae_03 which needs BatchNorm and dropout).
    #[arg(long, value_enum)]
    pub engine: Option<EngineKind>,
    /// Training-set augmentation (object frame only): `resized-boxes` shows, in each epoch, most
    /// training grasps on a training object's box (their own or another's, similar sizes more often)
    /// with its pose, the hand moved with the face it holds, slid along it to where the training
    /// grasps hold faces of that length, and its fingers curled to touch the new box as they touched
    /// the old.
    #[arg(long, value_enum, default_value_t = Augment::ResizedBoxes)]
    pub augment: Augment,
    /// Prior candidates per training row of the coverage term: each row's condition is decoded
    /// with this many latents drawn from N(0, I), and the decode nearest the row's hand is pulled
    /// toward it, so that a few prior samples cover every way of holding an object (training takes
    /// longer).
    /// 0: the dissertation's loss alone. Default: 8 in the object frame, 0 in the camera frame
    /// (which reproduces the dissertation). The native engine only (cvae_03 trains without it).
    #[arg(long)]
    pub coverage_candidates: Option<usize>,
    /// Identifier published with every answer (default: the directory name).
    #[arg(long)]
    pub model_id: Option<String>,
    /// Samples per frame of the final test evaluation.
    #[arg(long, default_value_t = 16)]
    pub eval_samples: usize,
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let t = &a.settings;
    anyhow::ensure!(
        t.batch > 0 && t.epochs > 0 && t.latent > 0,
        "--batch, --epochs and --latent must be positive"
    );
    let set = PreparedSet::load(&a.data)?;
    let options = TrainOptions::new(t.clone(), a.engine, a.coverage_candidates)?;
    let (engine, coverage_candidates) = (options.engine, options.coverage_candidates);
    let request = TrainRequest {
        options,
        augment: a.augment,
        model_id: a.model_id.clone().unwrap_or_else(|| dir_name(&a.out)),
        eval_samples: a.eval_samples,
    };
    let progress = progress_bar(t.epochs);
    let trained = train_model(&request, &set, &a.data, |p| match p {
        Progress::Started(s) => {
            if engine == EngineKind::Candle && a.coverage_candidates.is_some_and(|k| k > 0) {
                eprintln!("note: the candle engine ({}) has no coverage term; training with the dissertation's loss alone", t.arch);
            }
            eprintln!(
                "training {} (latent {}) on {}: {} train / {} val / {} test frames, {:?} split, {:?} frame, {:?} engine, coverage {}",
                t.arch, t.latent, a.data.display(), s.train.len(), s.val.len(), s.test.len(), t.split, t.frame, engine,
                if coverage_candidates > 0 { format!("{coverage_candidates} prior candidates x {}", t.coverage_weight) } else { "off".into() }
            );
        }
        Progress::Epoch(m) => report_epoch(&progress, m, t.epochs),
        Progress::Trained { seconds, best_epoch } => {
            progress.finish_and_clear();
            eprintln!("trained {} epochs in {seconds:.1} s; kept epoch {best_epoch} (lowest validation best-of-16 MPJPE)", t.epochs);
        }
    })?;
    let title =
        format!("{} ({:?} split, {:?} frame) on {}", t.arch, t.split, t.frame, dir_name(&a.data));
    trained.save(&a.out, &title)?;
    println!("wrote {}", a.out.display());
    print_summary(&trained.test_report);
    Ok(())
}

fn dir_name(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into())
}

fn progress_bar(epochs: usize) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(epochs as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} epoch {pos}/{len} [{elapsed_precise} < {eta_precise}] {msg}",
        )
        .expect("a valid template"),
    );
    bar
}

/// Progress: the bar on a terminal, a line every tenth of the run otherwise (logs stay short).
fn report_epoch(bar: &ProgressBar, m: &EpochMetrics, epochs: usize) {
    let line = format!(
        "train {:.2}  val {:.2}  val MPJPE {:.1} mm (best of 16 {:.1})",
        m.train_loss, m.val_loss, m.val_mpjpe_mm_k1, m.val_mpjpe_mm_best_of_k
    );
    if bar.is_hidden() {
        if m.epoch == 1 || m.epoch == epochs || m.epoch.is_multiple_of((epochs / 10).max(1)) {
            eprintln!("epoch {}/{}: {line} ({:.2} s)", m.epoch, epochs, m.seconds);
        }
    } else {
        bar.set_message(line);
        bar.inc(1);
    }
}

fn print_summary(r: &EvalReport) {
    println!(
        "test part: {} frames, MPJPE {:.1} mm (1 sample), {:.1} mm (best of {}), mean-pose baseline {:.1} mm, std MSE {:.3}",
        r.all.frames, r.all.mpjpe_mm_k1, r.all.mpjpe_mm_best_of_k, r.k, r.all.mean_pose_mpjpe_mm, r.all.std_mse
    );
}
