//! The `grasp_pose_gen node` binary: start-up failures name the file and exit non-zero without a
//! panic; SIGINT and SIGTERM stop it cleanly with exit status 0.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use grasp_pose_gen::model::arch::ArchSpec;
use grasp_pose_gen::model::latent_bank::LatentBank;
use grasp_pose_gen::model::weights::{expected_shapes, save_safetensors, HostTensor};
use grasp_pose_gen::model_dir::synthetic::{save_synthetic_model, synthetic_bundle};

fn node_command(domain: u16, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"));
    c.arg("node")
        .arg("--ros-args")
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RUST_LOG");
    c
}

/// Runs the node expecting it to fail at start-up; returns its stderr.
fn failing_start(domain: u16, args: &[&str]) -> String {
    let out = node_command(domain, args).stdin(Stdio::null()).output().expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "the node started: {stderr}");
    assert!(!stderr.contains("panicked"), "a panic instead of an error: {stderr}");
    assert!(stderr.contains("error:"), "{stderr}");
    stderr
}

/// A directory of this test's own, removed when the test ends.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let d = std::env::temp_dir().join(format!("gpg_node_cli_{}_{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        TempDir(d)
    }
}

impl std::ops::Deref for TempDir {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_missing_model_is_named() {
    let missing = TempDir::new("missing").join("no_such_model");
    let err = failing_start(170, &["-p", &format!("model_path:={}", missing.display())]);
    assert!(err.contains(&missing.display().to_string()), "{err}");
}

#[test]
fn a_corrupt_model_config_is_named() {
    let dir = TempDir::new("corrupt");
    save_synthetic_model(&dir, 1).unwrap();
    std::fs::write(dir.join("config.json"), "{ not json").unwrap();
    let err = failing_start(170, &["-p", &format!("model_path:={}", dir.display())]);
    assert!(err.contains(&dir.join("config.json").display().to_string()), "{err}");
}

#[test]
fn weights_of_another_architecture_are_named() {
    let dir = TempDir::new("mismatch");
    save_synthetic_model(&dir, 1).unwrap();
    let other = ArchSpec::named("cvae_01", 32).unwrap();
    let tensors = expected_shapes(&other)
        .into_iter()
        .map(|(n, shape)| {
            let len = shape.iter().product();
            (n, HostTensor::new(shape, vec![0.0; len]))
        })
        .collect();
    save_safetensors(&tensors, &dir.join("model.safetensors")).unwrap();
    let err = failing_start(170, &["-p", &format!("model_path:={}", dir.display())]);
    assert!(err.contains("model.safetensors"), "{err}");
}

#[test]
fn a_damaged_latent_bank_is_named() {
    let dir = TempDir::new("bank");
    let bank = LatentBank::from_encoder_output(&vec![0.1; 2 * 64 * 4], 64);
    synthetic_bundle(1).with_latent_bank(bank, "four frames".into()).save(&dir).unwrap();
    let file = dir.join("latent_bank.safetensors");
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() - 8]).unwrap();
    let err = failing_start(170, &["-p", &format!("model_path:={}", dir.display())]);
    assert!(err.contains(&file.display().to_string()), "{err}");
}

#[test]
fn bad_parameters_are_named() {
    let dir = TempDir::new("params");
    let f = dir.join("p.yaml");
    std::fs::write(&f, "grasp_pose_gen:\n  ros__parameters:\n    num_samples: lots\n").unwrap();
    let err = failing_start(170, &["--params-file", f.to_str().unwrap()]);
    assert!(err.contains("p.yaml") && err.contains("num_samples"), "{err}");
    let err = failing_start(170, &["-p", "input_convention:=sideways"]);
    assert!(err.contains("input_convention"), "{err}");
    let err = failing_start(170, &["--params-file", "/nonexistent/params.yaml"]);
    assert!(err.contains("/nonexistent/params.yaml"), "{err}");
}

/// Starts the node and waits until it is serving (its start-up log line).
fn start_serving(domain: u16, model: &Path) -> (Child, std::thread::JoinHandle<String>) {
    let mut child = node_command(domain, &["-p", &format!("model_path:={}", model.display())])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let start = Instant::now();
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        if stderr.read_line(&mut line).unwrap_or(0) == 0
            || start.elapsed() > Duration::from_secs(20)
        {
            let _ = child.kill();
            panic!("the node did not start: {seen}");
        }
        seen.push_str(&line);
        if line.contains("pairing") {
            break;
        }
    }
    let rest = std::thread::spawn(move || {
        let mut s = seen;
        let _ = stderr.read_to_string(&mut s);
        s
    });
    (child, rest)
}

fn stops_cleanly_on(signal: &str, domain: u16) {
    let dir = TempDir::new(&format!("signal_{signal}"));
    save_synthetic_model(&dir, 1).unwrap();
    let (mut child, log) = start_serving(domain, &dir);
    std::thread::sleep(Duration::from_millis(300));
    let sent = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(sent.success());
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("the node did not stop on SIG{signal}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let log = log.join().unwrap();
    assert!(status.success(), "exit status {status} after SIG{signal}: {log}");
    assert!(log.contains(&format!("SIG{signal} received")) && log.contains("stats:"), "{log}");
}

#[test]
fn sigterm_stops_the_node_with_status_zero() {
    stops_cleanly_on("TERM", 171);
}

#[test]
fn sigint_stops_the_node_with_status_zero() {
    stops_cleanly_on("INT", 172);
}
