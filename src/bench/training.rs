//! Training throughput of both engines (the native one and candle's) on random data, each engine
//! and thread count in a child process: candle sizes its rayon pool from `RAYON_NUM_THREADS` once
//! per process, so each thread setting needs a fresh process.

use std::process::Command;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::model::arch::ArchSpec;
use crate::model::cvae::initial_weights;
use crate::train::{Engine, EngineKind, TrainError};

use super::report::MeasureError;

/// Batch 64, as the dissertation trained; 200 steps, as the PyTorch anchor's timed epoch.
pub const TRAIN_BATCH: usize = 64;
pub const TRAIN_STEPS: usize = 200;

#[derive(Debug, Serialize)]
pub struct TrainingFigure {
    pub engine: EngineKind,
    pub threads: usize,
    pub batch: usize,
    /// None when the engine cannot train this architecture (see `note`).
    pub samples_per_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// Training throughput on random data: samples per second over `steps` steps of `batch` after one
/// warm-up step. The candle engine uses this process's RAYON_NUM_THREADS.
pub fn training_throughput(
    kind: EngineKind,
    arch: &ArchSpec,
    batch: usize,
    steps: usize,
    threads: usize,
) -> Result<f64, TrainError> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let w = initial_weights(arch, &mut rng);
    let mut engine = Engine::new(kind, arch, &w, 5e-4, 1.0, threads, None)?;
    let random = |n: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..n).map(|_| StandardNormal.sample(rng)).collect()
    };
    let x = random(batch * (steps + 1) * arch.hand_dim, &mut rng);
    let c = random(batch * (steps + 1) * arch.condition_dim, &mut rng);
    let part =
        |v: &[f32], width: usize, i: usize| v[i * batch * width..(i + 1) * batch * width].to_vec();
    engine.step(
        &part(&x, arch.hand_dim, 0),
        &part(&c, arch.condition_dim, 0),
        batch,
        1.0,
        &mut rng,
    )?;
    let t0 = Instant::now();
    for i in 1..=steps {
        engine.step(
            &part(&x, arch.hand_dim, i),
            &part(&c, arch.condition_dim, i),
            batch,
            1.0,
            &mut rng,
        )?;
    }
    Ok((batch * steps) as f64 / t0.elapsed().as_secs_f64())
}

/// One child process per engine and thread count; `child(engine, threads)` is the command that
/// prints that [`training_throughput`] at TRAIN_BATCH and TRAIN_STEPS (the caller's own binary).
/// RAYON_NUM_THREADS is set for it here. A child that fails gives a figure with its stderr as the
/// note (`error: ` taken off).
pub fn training_figures(
    threads: &[usize],
    child: impl Fn(EngineKind, usize) -> Command,
) -> Result<Vec<TrainingFigure>, MeasureError> {
    let mut figures = Vec::new();
    for engine in [EngineKind::Native, EngineKind::Candle] {
        for &threads in threads {
            let mut cmd = child(engine, threads);
            cmd.env("RAYON_NUM_THREADS", threads.to_string());
            let output = cmd.output().map_err(|source| MeasureError::Io {
                what: "cannot run the training measurement",
                source,
            })?;
            let text = String::from_utf8_lossy(&output.stdout);
            let (samples_per_s, note) = if output.status.success() {
                let rate: f64 = text.trim().parse().map_err(|source| MeasureError::NotANumber {
                    printed: text.trim().to_owned(),
                    source,
                })?;
                (Some(rate), None)
            } else {
                (
                    None,
                    Some(
                        String::from_utf8_lossy(&output.stderr)
                            .trim()
                            .trim_start_matches("error: ")
                            .to_owned(),
                    ),
                )
            };
            figures.push(TrainingFigure {
                engine,
                threads,
                batch: TRAIN_BATCH,
                samples_per_s,
                note,
            });
        }
    }
    Ok(figures)
}
