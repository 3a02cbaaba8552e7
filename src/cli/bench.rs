//! `grasp_pose_gen bench`: decode latency of the serving kernel and training throughput, at 1 and 2
//! threads, printed as a table or JSON (measured figures, nothing asserted; `bench::report`).
//!
//! Training (both engines: the native one and candle's) runs in child processes of this same
//! binary, one per engine and thread count (`bench::training`).

use std::path::PathBuf;
use std::process::Command;

use anyhow::{bail, Context};

use crate::bench::decode::{bench_model, DECODE_BATCHES};
use crate::bench::report::{measure, Measure, Report};
use crate::bench::training::{training_throughput, TRAIN_BATCH, TRAIN_STEPS};
use crate::model::kernels::KERNEL_ENV;
use crate::train::EngineKind;

/// Measure decode latency (batch 1, 16, 64, 1024) and training samples/s, at 1 and 2 threads.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// A model directory or .pth to take weights and architecture from (default: random weights
    /// of cvae_02_3, latent 64).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Thread counts to measure.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 2])]
    pub threads: Vec<usize>,
    /// Decode batch sizes to measure.
    #[arg(long, value_delimiter = ',', default_values_t = DECODE_BATCHES.to_vec())]
    pub batches: Vec<usize>,
    /// Skip the training measurement.
    #[arg(long)]
    pub no_training: bool,
    /// Internal: measure one engine's training throughput in this process and print it (the parent
    /// runs one child per engine and thread count).
    #[arg(long, hide = true)]
    pub training_child: Option<EngineKind>,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.threads.is_empty() || args.threads.contains(&0) {
        bail!("--threads takes thread counts of at least 1");
    }
    if args.batches.is_empty() || args.batches.contains(&0) {
        bail!("--batches takes batch sizes of at least 1");
    }
    if let Some(engine) = args.training_child {
        let (arch, _) = bench_model(args.model.as_deref())?;
        println!(
            "{}",
            training_throughput(engine, &arch, TRAIN_BATCH, TRAIN_STEPS, args.threads[0])?
        );
        return Ok(());
    }
    let exe = match args.no_training {
        true => PathBuf::new(),
        false => std::env::current_exe()
            .context("cannot find this executable to measure training in a child process")?,
    };
    let child = |engine: EngineKind, threads: usize| {
        let mut cmd = Command::new(&exe);
        cmd.args(["bench", "--training-child", engine.name(), "--threads", &threads.to_string()]);
        if let Some(model) = &args.model {
            cmd.arg("--model").arg(model);
        }
        cmd
    };
    let report = measure(Measure {
        model: args.model.as_deref(),
        threads: &args.threads,
        batches: &args.batches,
        training_child: (!args.no_training)
            .then_some(&child as &dyn Fn(EngineKind, usize) -> Command),
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

fn print_table(r: &Report) {
    println!(
        "model {} (decode {:.2} MFLOP), kernel {} ({KERNEL_ENV} to choose)",
        r.model, r.mflop_per_decode, r.kernel
    );
    let l2 = r.l2_bytes_per_core.map_or("not reported".into(), |b| format!("{} KB", b >> 10));
    println!("chunks of {} rows (a core's L2: {l2})", r.chunk_rows);
    match &r.fma_peak {
        Some(p) => println!("one core's FMA peak: {} (clock measured by timing dependent integer additions)", p.derivation()),
        None => println!("one core's FMA peak: not derived (a kernel without FMA, or no clock measurement on this architecture)"),
    }
    if let (Some(before), Some(after)) = (&r.load_before, &r.load_after) {
        println!("load average before: {before}; after: {after}");
    }
    println!(
        "{:>7} {:>6} {:>12} {:>12} {:>9} {:>8}",
        "threads", "batch", "p50", "p99", "GFLOP/s", "of peak"
    );
    for d in &r.decode {
        let of_peak = d.percent_of_peak.map_or("-".into(), |p| format!("{p:.0} %"));
        println!(
            "{:>7} {:>6} {:>12} {:>12} {:>9.1} {:>8}",
            d.threads,
            d.batch,
            duration(d.p50_us),
            duration(d.p99_us),
            d.gflops_at_p50,
            of_peak
        );
    }
    println!("(GFLOP/s: the dense decode's operations over p50, against the peak of that many cores; inputs that are zero after a ReLU are skipped, so this can pass 100 %)");
    for t in &r.training {
        let what = format!(
            "training ({} engine), {} threads, batch {}, Adam",
            t.engine.name(),
            t.threads,
            t.batch
        );
        match (t.samples_per_s, &t.note) {
            (Some(rate), _) => println!("{what}: {rate:.0} samples/s"),
            (None, note) => {
                println!("{what}: not measured ({})", note.as_deref().unwrap_or("failed"))
            }
        }
    }
}

fn duration(us: f64) -> String {
    if us >= 1000.0 {
        format!("{:.2} ms", us / 1000.0)
    } else {
        format!("{us:.1} us")
    }
}
