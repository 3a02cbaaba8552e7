//! Decode latency of the serving kernel: p50/p99 per batch size and thread count, and the
//! floating-point rate they make against the cores' FMA peak.

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::model::arch::{ArchSpec, DEFAULT_ARCH};
use crate::model::kernels::peak::FmaPeak;
use crate::model::kernels::{PackedMlp, Scratch};
use crate::model_dir::import::load_any;

use super::report::MeasureError;

/// The batch sizes measured by default.
pub const DECODE_BATCHES: [usize; 4] = [1, 16, 64, 1024];

#[derive(Debug, Serialize)]
pub struct DecodeFigure {
    pub threads: usize,
    pub batch: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    /// The dense decode's floating-point operations over p50. The kernel skips inputs that are zero
    /// after a ReLU, so this can exceed what the cores compute.
    pub gflops_at_p50: f64,
    /// `gflops_at_p50` over the FMA peak of `threads` cores.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub percent_of_peak: Option<f64>,
}

/// The architecture and serving kernel of the model at `model` (a model directory or .pth), or of
/// random weights (seed 0) of the default architecture, latent 64.
pub fn bench_model(model: Option<&Path>) -> Result<(ArchSpec, PackedMlp), MeasureError> {
    let (arch, weights) = match model {
        Some(path) => load_any(path)?,
        None => {
            let arch = ArchSpec::named(DEFAULT_ARCH, 64).expect("the default architecture exists");
            let weights =
                crate::model::cvae::initial_weights(&arch, &mut ChaCha8Rng::seed_from_u64(0));
            (arch, weights)
        }
    };
    let decoder = crate::model::decoder_kernel(&arch, &weights)?;
    Ok((arch, decoder))
}

/// Timed repetitions per batch size, as the PyTorch anchor (`pytorch_cvae_bench.py`) uses.
fn repetitions(batch: usize) -> usize {
    match batch {
        0..=16 => 2000,
        17..=64 => 300,
        _ => 30,
    }
}

/// How many different inputs a decode measurement cycles through: 64, or fewer so that they take
/// at most 8 MB (batch 1024 of cvae_02_3 is 0.4 MB an input).
fn distinct_inputs(floats: usize) -> usize {
    ((8 << 20) / (4 * floats.max(1))).clamp(2, 64)
}

/// p50/p99 of `decoder` at each batch size on `threads` threads (after 50 warm-up decodes).
pub fn decode_figures(
    decoder: &PackedMlp,
    arch: &ArchSpec,
    threads: usize,
    batches: &[usize],
    peak: Option<FmaPeak>,
) -> Vec<DecodeFigure> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    batches
        .iter()
        .map(|&batch| {
            // Distinct inputs in turn: the kernel skips inputs that are zero after a ReLU, so one
            // input repeated would keep its few active weights in cache, unlike a stream of requests.
            let width = batch * arch.decoder_input_dim();
            let inputs: Vec<Vec<f32>> = (0..distinct_inputs(width))
                .map(|_| (0..width).map(|_| StandardNormal.sample(&mut rng)).collect())
                .collect();
            let mut scratch = Scratch::with_threads(threads);
            let mut out = Vec::new();
            for input in inputs.iter().cycle().take(50) {
                decoder.forward(input, batch, &mut scratch, &mut out);
            }
            let mut times: Vec<f64> = inputs
                .iter()
                .cycle()
                .take(repetitions(batch))
                .map(|input| {
                    let t0 = Instant::now();
                    decoder.forward(input, batch, &mut scratch, &mut out);
                    t0.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            std::hint::black_box(&out);
            times.sort_by(f64::total_cmp);
            let p50 = times[times.len() / 2];
            let p99 = times[(times.len() as f64 * 0.99) as usize];
            let flop = 2.0 * (decoder.macs_per_row() * batch) as f64;
            let gflops = flop / (p50 * 1e3);
            let percent_of_peak = peak.map(|p| 100.0 * gflops / (p.gflops * threads as f64));
            DecodeFigure {
                threads,
                batch,
                p50_us: p50,
                p99_us: p99,
                gflops_at_p50: gflops,
                percent_of_peak,
            }
        })
        .collect()
}
