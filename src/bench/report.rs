//! What `grasp_pose_gen bench` measures, in one report: decode latency ([`super::decode`]) and
//! training throughput ([`super::training`]), with the kernel, its FMA peak and the load average
//! before and after (other work on the machine changes every figure).

use std::path::Path;
use std::process::Command;

use serde::Serialize;

use crate::model::kernels::peak::FmaPeak;
use crate::model::kernels::{l2_bytes_per_core, KernelError};
use crate::model_dir::import::ImportError;
use crate::train::{EngineKind, TrainError};

use super::decode::{bench_model, decode_figures, DecodeFigure};
use super::training::{training_figures, TrainingFigure};

#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    #[error(transparent)]
    Import(#[from] ImportError),
    #[error(transparent)]
    Kernel(#[from] KernelError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error("{what}")]
    Io { what: &'static str, source: std::io::Error },
    #[error("the training measurement printed {printed:?}, not a number")]
    NotANumber { printed: String, source: std::num::ParseFloatError },
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub model: String,
    /// The serving kernel (`avx512`, `avx2`, `portable`; GRASP_POSE_GEN_KERNEL picks it).
    pub kernel: String,
    /// One core's FMA peak for that kernel, with the clock measured (see `model::kernels::peak`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fma_peak: Option<FmaPeak>,
    /// Rows a decode runs through the network at once, chosen by the L2 cache of a core.
    pub chunk_rows: usize,
    /// One core's L2 cache as CPUID reports it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub l2_bytes_per_core: Option<usize>,
    pub mflop_per_decode: f64,
    /// `/proc/loadavg` when the measurement started and ended (Linux).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub load_before: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub load_after: Option<String>,
    pub decode: Vec<DecodeFigure>,
    pub training: Vec<TrainingFigure>,
}

/// What to measure: the model (None: random weights of the default architecture), the thread
/// counts and decode batch sizes; `training_child` builds the command that measures one engine's
/// training at a thread count (None: no training figures).
pub struct Measure<'a> {
    pub model: Option<&'a Path>,
    pub threads: &'a [usize],
    pub batches: &'a [usize],
    pub training_child: Option<&'a dyn Fn(EngineKind, usize) -> Command>,
}

/// Decode figures at every thread count and batch size, then the training figures.
pub fn measure(m: Measure<'_>) -> Result<Report, MeasureError> {
    let (arch, decoder) = bench_model(m.model)?;
    let load_before = load_average();
    let fma_peak = FmaPeak::measure(decoder.isa());
    let decode = m
        .threads
        .iter()
        .flat_map(|&t| decode_figures(&decoder, &arch, t, m.batches, fma_peak))
        .collect();
    let training = match m.training_child {
        Some(child) => training_figures(m.threads, child)?,
        None => Vec::new(),
    };
    Ok(Report {
        model: arch.name.clone(),
        kernel: decoder.isa().name().into(),
        fma_peak,
        chunk_rows: decoder.chunk_rows(),
        l2_bytes_per_core: l2_bytes_per_core(),
        mflop_per_decode: 2.0 * decoder.macs_per_row() as f64 / 1e6,
        load_before,
        load_after: load_average(),
        decode,
        training,
    })
}

fn load_average() -> Option<String> {
    std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.trim().to_owned())
}
