//! `grasp_pose_gen bench-node`: the node measured end to end over DDS on loopback (`bench::node`),
//! as a separate process of this binary. Prints measured figures; asserts nothing.
//!
//! - latency: one pair at a time, from publishing the pose (then the box) to receiving its
//!   HandGraspArray, p50/p99, at each `--latency-samples` setting;
//! - throughput: pairs/s at stepped rates for `--rate-seconds` each; the highest rate whose every
//!   pair was answered is reported;
//! - memory: the node process's VmRSS over `--memory-seconds` at `--memory-rate` pairs/s.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Result};
use clap::Args;

use crate::bench::node::{
    load_average, model_dir, BenchClient, DetectionBench, MemoryFigures, NodeProcess, OutputReaders,
};
use crate::locks::lock_unpoisoned;
use crate::ros::diagnostics::stats::percentile;

#[derive(Args, Debug)]
pub struct BenchNodeArgs {
    /// Model directory; `--synthetic` uses random weights of the default architecture instead
    /// (the same decoding cost).
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    #[arg(long)]
    pub synthetic: bool,
    /// ROS domain of the benchmark (keep it away from other traffic; the Python harness leases
    /// 1-101 and 215-232, the Rust node tests use 150-198).
    #[arg(long, default_value_t = 199)]
    pub domain: u16,
    /// num_samples settings of the latency measurement.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 16])]
    pub latency_samples: Vec<usize>,
    /// Pairs per latency measurement.
    #[arg(long, default_value_t = 2000)]
    pub latency_pairs: usize,
    /// num_samples of the throughput and memory measurements.
    #[arg(long, default_value_t = 16)]
    pub throughput_samples: usize,
    /// Pair rates tried, ascending; the search stops at the first rate with a loss.
    #[arg(long, value_delimiter = ',', default_values_t = vec![250, 500, 1000, 1250, 1500, 2000, 3000])]
    pub rates: Vec<u32>,
    #[arg(long, default_value_t = 10.0)]
    pub rate_seconds: f64,
    #[arg(long, default_value_t = 60.0)]
    pub memory_seconds: f64,
    #[arg(long, default_value_t = 500)]
    pub memory_rate: u32,
    /// Seconds between the node's own stats lines (0: the node logs warnings only).
    #[arg(long, default_value_t = 0.0)]
    pub node_stats: f64,
    /// Do not subscribe grasp/markers (by default the client takes them, as a visualiser would).
    #[arg(long)]
    pub no_markers: bool,
    /// Who reads grasp/hands and grasp/markers: one reliable reader each (rclpy's default
    /// profile), one best-effort reader each, or a reliable one with a best-effort one beside it.
    #[arg(long, value_enum, default_value_t = OutputReaders::Reliable)]
    pub outputs: OutputReaders,
    /// Extra `-p name:=value` settings for the node, e.g. `--node-param queue_size:=64`.
    #[arg(long)]
    pub node_param: Vec<String>,
    /// Detections per Detection3DArray: the latency measurement sends arrays of this many objects
    /// on object/detections (and reads grasp/detection_grasps) instead of pose + box pairs.
    #[arg(long)]
    pub objects: Option<usize>,
    /// Measurements to run.
    #[arg(long, value_delimiter = ',', default_values_t = vec!["latency".to_string(), "throughput".into(), "memory".into()])]
    pub only: Vec<String>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

pub fn run(a: BenchNodeArgs) -> Result<()> {
    let model = model_dir(&a.model, a.synthetic)?;
    println!(
        "node benchmark: model {}, domain {}, loopback, node in its own process, outputs read {:?}; {} CPUs, load average {}",
        model.display(),
        a.domain,
        a.outputs,
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        load_average()
    );
    let measure = |what: &str| a.only.iter().any(|s| s == what);
    let start = |n: usize| -> Result<(NodeProcess, BenchClient)> {
        let node = NodeProcess::start(&model, a.domain, n, a.node_stats, &a.node_param)?;
        let client = BenchClient::new(a.domain, !a.no_markers, a.outputs)?;
        Ok((node, client))
    };
    if measure("latency") {
        println!(
            "\nlatency, publish pair -> HandGraspArray received ({} pairs one at a time):",
            a.latency_pairs
        );
        for &n in &a.latency_samples {
            if let Some(objects) = a.objects {
                let node = NodeProcess::start(&model, a.domain, n, a.node_stats, &a.node_param)?;
                let lat = DetectionBench::new(a.domain, objects)?.latencies(a.latency_pairs)?;
                let (p50, p99, max) =
                    (percentile(&lat, 50.0), percentile(&lat, 99.0), lat[lat.len() - 1]);
                println!("  {objects} objects x num_samples {n:>3} (Detection3DArray -> DetectionGrasps): p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms", ms(p50), ms(p99), ms(max));
                node.stop()?;
                continue;
            }
            let (node, client) = start(n)?;
            let lat = client.latencies(a.latency_pairs)?;
            let (p50, p99, max) =
                (percentile(&lat, 50.0), percentile(&lat, 99.0), lat[lat.len() - 1]);
            println!(
                "  num_samples {n:>3}: p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms",
                ms(p50),
                ms(p99),
                ms(max)
            );
            drop(client);
            node.stop()?;
        }
    }
    if measure("throughput") {
        println!(
            "\nthroughput, num_samples {}, {} s per rate (zero drops = every pair answered):",
            a.throughput_samples, a.rate_seconds
        );
        let (node, client) = start(a.throughput_samples)?;
        let mut best = None;
        for &rate in &a.rates {
            let r = client.paced(rate, Duration::from_secs_f64(a.rate_seconds), None)?;
            let lost = r.sent - r.answered;
            println!(
                "  {rate:>5} pairs/s: sent {} answered {} lost {} (achieved send rate {:.0}/s, latency p50 {:.3} ms p99 {:.3} ms)",
                r.sent, r.answered, lost, r.send_rate, ms(r.p50), ms(r.p99)
            );
            if lost > 0 {
                break;
            }
            best = Some(rate);
            std::thread::sleep(Duration::from_millis(500));
        }
        match best {
            Some(b) => println!("  highest rate with zero drops: {b} pairs/s"),
            None => println!("  every rate tried lost pairs"),
        }
        drop(client);
        node.stop()?;
    }
    if measure("memory") {
        println!(
            "\nmemory, node VmRSS at {} pairs/s for {} s, num_samples {}:",
            a.memory_rate, a.memory_seconds, a.throughput_samples
        );
        let (node, client) = start(a.throughput_samples)?;
        let samples = Arc::new(Mutex::new(Vec::new()));
        let r = client.paced(
            a.memory_rate,
            Duration::from_secs_f64(a.memory_seconds),
            Some((node.pid(), Arc::clone(&samples))),
        )?;
        let rss = lock_unpoisoned(&samples).clone();
        let Some(m) = MemoryFigures::of(&rss, a.memory_seconds) else {
            bail!("too few memory samples")
        };
        println!(
            "  VmRSS start {:.1} MB, end {:.1} MB, peak {:.1} MB; growth start->end {:+.2} MB, {:.0} s->end {:+.2} MB",
            m.start_mb, m.end_mb, m.peak_mb, m.growth_mb(), a.memory_seconds / 2.0, m.last_half_growth_mb
        );
        let series: Vec<String> =
            m.series.iter().map(|(t, mb)| format!("{t:.0}s {mb:.1}")).collect();
        println!("  VmRSS MB every 10 s: {}", series.join(", "));
        println!(
            "  sent {} answered {} (latency p50 {:.3} ms p99 {:.3} ms); MarkerArrays received {}",
            r.sent,
            r.answered,
            ms(r.p50),
            ms(r.p99),
            client.markers_seen()
        );
        if let Some((hands, markers)) = client.watcher_seen() {
            println!(
                "  best-effort watcher received {hands} HandGraspArrays and {markers} MarkerArrays"
            );
        }
        drop(client);
        node.stop()?;
    }
    println!("\nload average at the end: {}", load_average());
    if a.synthetic {
        // the synthetic model was this run's own
        let _ = std::fs::remove_dir_all(&model);
    }
    Ok(())
}
