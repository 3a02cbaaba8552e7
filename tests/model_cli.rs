//! train, eval, generate and bench run as a user runs them: the built binary on the committed
//! synthetic HO-3D-format fixture, prepared by `prepare`, and on the shipped model.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value as Json;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{args:?} failed: {stderr}");
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn scratch() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("gpg-model-cli-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        dir
    })
}

/// The fixture, prepared once per test binary.
fn data() -> String {
    static DATA: OnceLock<String> = OnceLock::new();
    DATA.get_or_init(|| {
        let out = scratch().join("mini.safetensors").display().to_string();
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ho3d_mini");
        ok(&["prepare", "--ho3d", &fixture.display().to_string(), "--out", &out]);
        out
    })
    .clone()
}

/// Trains a small model (a short run: the fixture has 270 frames) into scratch/NAME.
fn train(name: &str, epochs: &str, extra: &[&str]) -> String {
    let dir = scratch().join(name).display().to_string();
    let data = data();
    let mut args =
        vec!["train", "--data", &data, "--out", &dir, "--epochs", epochs, "--eval-samples", "8"];
    args.extend_from_slice(extra);
    ok(&args);
    dir
}

fn eval_json(model: &str, extra: &[&str]) -> Json {
    let data = data();
    let mut args = vec!["eval", "--model", model, "--data", &data, "--json"];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(&args)).expect("eval --json prints JSON")
}

fn num(j: &Json, key: &str) -> f64 {
    j[key].as_f64().unwrap_or_else(|| panic!("no number {key} in {j}"))
}

#[test]
fn a_short_training_run_generates_far_better_than_the_mean_pose() {
    // frames split: the test frames come from sequences seen in training, as the dissertation tested
    let model = train("frames_object", "25", &["--split", "frames"]);
    let r = eval_json(&model, &[]);
    for key in [
        "std_mse",
        "std_mae",
        "mpjpe_mm_k1",
        "mpjpe_mm_best_of_k",
        "root_rel_mpjpe_mm_k1",
        "pose_error_deg_k1",
        "mean_pose_mpjpe_mm",
    ] {
        assert!(num(&r, key).is_finite(), "{key}");
    }
    assert_eq!(r["k"], 16);
    assert_eq!(
        r["oversample"],
        grasp_pose_gen::sampler::DEFAULT_OVERSAMPLE,
        "the node's default draws are scored"
    );
    assert_eq!(r["frames"], 54, "a fifth of the 270 frames is the test part");
    assert!(r["per_object"].as_object().unwrap().len() >= 5);
    let (best, mean_pose) = (num(&r, "mpjpe_mm_best_of_k"), num(&r, "mean_pose_mpjpe_mm"));
    assert!(
        best < 0.4 * mean_pose,
        "best-of-16 {best:.1} mm is not far below the mean pose {mean_pose:.1} mm"
    );
    assert!(num(&r, "mpjpe_mm_best_of_k") <= num(&r, "mpjpe_mm_k1"));
    // the model directory has everything a user looks at
    for file in [
        "config.json",
        "model.safetensors",
        "latent_bank.safetensors",
        "metrics.csv",
        "training_curves.png",
    ] {
        assert!(Path::new(&model).join(file).is_file(), "{file} missing");
    }
    let csv = std::fs::read_to_string(Path::new(&model).join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 26, "a header and one line per epoch");
    // samples come from the bank of training posteriors; the dissertation's metric stays N(0, I)
    let config: Json = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&model).join("config.json")).unwrap(),
    )
    .unwrap();
    let entries = config["latent_bank"]["entries"].as_u64().expect("config.json records the bank");
    assert_eq!(
        entries, 162,
        "every training frame (60 % of 270) while there are fewer than the cap"
    );
    assert_eq!(r["latents"], format!("a bank of {entries} training posteriors"));
    let standard = eval_json(&model, &["--latents", "standard"]);
    assert_eq!(standard["latents"], "N(0, I)");
    assert_eq!(
        num(&standard, "std_mse"),
        num(&r, "std_mse"),
        "std_mse is one z ~ N(0, I) per frame either way"
    );
    assert_ne!(
        num(&standard, "mpjpe_mm_best_of_k"),
        num(&r, "mpjpe_mm_best_of_k"),
        "the bank's samples are other samples"
    );
}

#[test]
fn a_missing_or_damaged_latent_bank_stops_loading_with_its_name() {
    let model = train("bank_damage", "2", &[]);
    let bank = Path::new(&model).join("latent_bank.safetensors");
    let fail = |what: &str| {
        let out = run(&["eval", "--model", &model, "--data", &data()]);
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "{what}: eval succeeded");
        assert!(
            stderr.starts_with("error: ")
                && stderr.contains("latent_bank.safetensors")
                && !stderr.contains("panicked"),
            "{what}: {stderr}"
        );
        stderr
    };
    let good = std::fs::read(&bank).unwrap();
    std::fs::write(&bank, &good[..good.len() / 2]).unwrap();
    fail("truncated");
    std::fs::remove_file(&bank).unwrap();
    assert!(fail("missing").contains("missing"));
    // a bank of another model's latent size
    let config_path = Path::new(&model).join("config.json");
    let config = std::fs::read_to_string(&config_path).unwrap();
    std::fs::write(&bank, &good).unwrap();
    let entries =
        serde_json::from_str::<Json>(&config).unwrap()["latent_bank"]["entries"].as_u64().unwrap();
    std::fs::write(
        &config_path,
        config
            .replace(&format!("\"entries\": {entries}"), &format!("\"entries\": {}", entries + 1)),
    )
    .unwrap();
    assert!(fail("wrong entries").contains("tensor mean: expected shape"));
}

#[test]
fn the_same_seed_gives_the_same_weights_and_another_seed_does_not() {
    let a = train("seed_a", "3", &["--seed", "5"]);
    let b = train("seed_b", "3", &["--seed", "5"]);
    let c = train("seed_c", "3", &["--seed", "6"]);
    let weights = |d: &str| std::fs::read(Path::new(d).join("model.safetensors")).unwrap();
    assert!(weights(&a) == weights(&b), "same seed and data, different weights");
    assert!(weights(&a) != weights(&c));
}

fn box_args() -> Vec<String> {
    // a 10 x 20 x 6 cm box half a metre in front of an OpenGL camera, turned a little
    let (t, r) = ([0.05f32, -0.02, -0.5], [0.2f32, -0.4, 0.3]);
    let pose = grasp_pose_gen::geometry::RigidTransform::from_axis_angle(r, t);
    let mut corners = vec![];
    for k in 0..8 {
        let c = [
            if k & 1 == 0 { -0.05 } else { 0.05 },
            if k & 2 == 0 { -0.1 } else { 0.1 },
            if k & 4 == 0 { -0.03 } else { 0.03 },
        ];
        corners.extend(pose.apply(c));
    }
    let join = |v: &[f32]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    vec![
        "--obj-trans".into(),
        join(&t),
        "--obj-rot".into(),
        join(&r),
        "--corners".into(),
        join(&corners),
    ]
}

fn generate(model: &str, seed: &str) -> Json {
    let mut args: Vec<String> = vec![
        "generate".into(),
        "--model".into(),
        model.into(),
        "-n".into(),
        "4".into(),
        "--seed".into(),
        seed.into(),
        "--json".into(),
    ];
    args.extend(box_args());
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    serde_json::from_str(&ok(&refs)).expect("generate --json prints JSON")
}

#[test]
fn generate_gives_k_grasps_near_the_object_and_repeats_exactly() {
    let model = train("generate", "10", &[]);
    let g = generate(&model, "3");
    let grasps = g["grasps"].as_array().unwrap();
    assert_eq!(grasps.len(), 4);
    for (i, h) in grasps.iter().enumerate() {
        assert_eq!(h["sample_index"], i);
        assert_eq!(h["joints"].as_array().unwrap().len(), 21);
        assert_eq!(h["mano_pose"].as_array().unwrap().len(), 48);
        // the wrist is within reach of the object: a hand length or so from its centre
        let w: Vec<f64> =
            h["joints"][0].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let d = ((w[0] - 0.05).powi(2) + (w[1] + 0.02).powi(2) + (w[2] + 0.5).powi(2)).sqrt();
        assert!(d < 0.4, "wrist {d:.2} m from the object");
    }
    assert_eq!(g, generate(&model, "3"), "same seed, different grasps");
    assert_ne!(g, generate(&model, "4"));
}

#[test]
fn the_dissertation_frame_trains_too() {
    let model = train("camera", "5", &["--frame", "camera", "--split", "frames"]);
    let config: Json = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&model).join("config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(config["features"]["frame"], "camera");
    assert_eq!(config["provenance"]["split"]["kind"], "frames");
    assert!(num(&eval_json(&model, &["--split", "all"]), "mpjpe_mm_best_of_k").is_finite());
}

#[test]
fn bad_arguments_and_files_are_clear_errors() {
    let data = data();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", "--model", "/nonexistent/model", "--data", &data], "/nonexistent/model"),
        (
            vec!["train", "--data", "/nonexistent.safetensors", "--out", "/tmp/x"],
            "/nonexistent.safetensors",
        ),
        (vec!["train", "--data", &data, "--out", "/tmp/x", "--arch", "cvae_99"], "cvae_99"),
        (
            vec![
                "generate",
                "--model",
                "/nonexistent/model",
                "--obj-trans",
                "0,0",
                "--obj-rot",
                "0,0,0",
                "--corners",
                "0",
            ],
            "obj-trans",
        ),
        (vec!["bench", "--threads", "0"], "--threads"),
        (vec!["bench", "--batches", "16,0"], "--batches"),
        (vec!["bench", "--model", "/nonexistent/model"], "/nonexistent/model"),
    ];
    for (args, named) in cases {
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr.starts_with("error: ") && stderr.contains(named), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}

fn bench_json(args: &[&str]) -> Json {
    let mut all = vec!["bench", "--json", "--threads", "1"];
    all.extend_from_slice(args);
    serde_json::from_str(&ok(&all)).expect("bench --json prints JSON")
}

/// (threads, batch) of each decode figure, and checks that each is a latency (a measurement, so
/// only its shape is asserted: positive, finite, p50 at most p99).
fn decode_cases(j: &Json) -> Vec<(u64, u64)> {
    let figures = j["decode"].as_array().unwrap_or_else(|| panic!("no decode figures in {j}"));
    for f in figures {
        let (p50, p99) = (num(f, "p50_us"), num(f, "p99_us"));
        assert!(p50 > 0.0 && p50 <= p99 && p99.is_finite(), "{f}");
    }
    figures.iter().map(|f| (f["threads"].as_u64().unwrap(), f["batch"].as_u64().unwrap())).collect()
}

#[test]
fn bench_measures_the_batches_and_threads_asked_for_and_trains_with_both_engines() {
    let j = bench_json(&["--batches", "1,16"]);
    assert_eq!(j["model"], "cvae_02_3", "random weights of the default architecture");
    assert_eq!(decode_cases(&j), [(1, 1), (1, 16)]);
    let training = j["training"].as_array().unwrap_or_else(|| panic!("no training figures in {j}"));
    let engines: Vec<&str> = training.iter().map(|t| t["engine"].as_str().unwrap()).collect();
    assert_eq!(engines, ["native", "candle"]);
    for t in training {
        assert!(num(t, "samples_per_s") > 0.0 && t["threads"] == 1 && t["batch"] == 64, "{t}");
    }
}

#[test]
fn bench_decodes_with_the_shipped_model() {
    let shipped =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default").display().to_string();
    let j = bench_json(&["--no-training", "--batches", "1", "--model", &shipped]);
    assert_eq!(j["model"], "cvae_02_3");
    assert_eq!(decode_cases(&j), [(1, 1)]);
    assert_eq!(
        j["training"].as_array().map(Vec::len),
        Some(0),
        "--no-training measures no training"
    );
}
