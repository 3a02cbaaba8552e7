//! `calibrate` and the quality figures of `eval`, run as a user runs them: the built binary on the
//! committed synthetic HO-3D-format fixture.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value as Json;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen")).args(args).output().expect("the binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gpg-calibrate-cli-{}-{tag}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const CALIBRATION: &str = "quality_calibration.json";

#[test]
fn train_calibrates_calibrate_refits_the_same_and_eval_ranks_with_it() {
    let dir = scratch("refit");
    let data = dir.join("mini.safetensors").display().to_string();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ho3d_mini");
    ok(&["prepare", "--ho3d", &fixture.display().to_string(), "--out", &data]);
    let model = dir.join("model");
    let model_arg = model.display().to_string();
    ok(&["train", "--data", &data, "--out", &model_arg, "--epochs", "2", "--eval-samples", "4"]);
    let written = std::fs::read(model.join(CALIBRATION)).expect("train writes the calibration");
    let weights = std::fs::read(model.join("model.safetensors")).unwrap();
    let config = std::fs::read(model.join("config.json")).unwrap();

    // removed and refitted: the same file, and nothing else touched
    std::fs::remove_file(model.join(CALIBRATION)).unwrap();
    let without: Json = serde_json::from_str(&ok(&[
        "eval",
        "--model",
        &model_arg,
        "--data",
        &data,
        "--json",
        "--samples",
        "4",
    ]))
    .unwrap();
    assert_eq!(without["calibrated"], false);
    assert!(without.get("ranking").is_none() && without["generated"]["anatomical_share"].is_null());
    let printed = ok(&["calibrate", "--model", &model_arg, "--data", &data]);
    assert!(printed.contains(CALIBRATION), "{printed}");
    assert_eq!(std::fs::read(model.join(CALIBRATION)).unwrap(), written);
    assert_eq!(std::fs::read(model.join("model.safetensors")).unwrap(), weights);
    assert_eq!(std::fs::read(model.join("config.json")).unwrap(), config);

    let with: Json = serde_json::from_str(&ok(&[
        "eval",
        "--model",
        &model_arg,
        "--data",
        &data,
        "--json",
        "--samples",
        "4",
    ]))
    .unwrap();
    assert_eq!(with["calibrated"], true);
    for who in ["generated", "ground_truth"] {
        for key in [
            "penetration_mm_mean",
            "penetration_share_over_5mm",
            "contact_fingertips_mean",
            "contact_share_two_with_thumb",
            "anatomical_share",
            "diversity_entropy",
            "diversity_cluster_size_mm",
        ] {
            assert!(
                with[who][key].as_f64().is_some_and(f64::is_finite),
                "{who}.{key} in {}",
                with[who]
            );
        }
    }
    for key in ["top_mpjpe_mm", "random_mpjpe_mm", "top4_share_two_with_thumb"] {
        assert!(with["ranking"][key].as_f64().is_some(), "ranking.{key}");
    }
    // the geometry is the same with or without the calibration
    assert_eq!(
        with["generated"]["penetration_mm_mean"],
        without["generated"]["penetration_mm_mean"]
    );

    // a damaged calibration stops the model loading, naming the file
    std::fs::write(model.join(CALIBRATION), "{}").unwrap();
    let out = run(&["eval", "--model", &model_arg, "--data", &data]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains(CALIBRATION) && !stderr.contains("panicked"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrate_refuses_a_model_without_a_split_and_a_file_it_was_not_trained_on() {
    let dir = scratch("refuse");
    let data = dir.join("mini.safetensors").display().to_string();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ho3d_mini");
    ok(&["prepare", "--ho3d", &fixture.display().to_string(), "--out", &data]);
    // the shipped model's split was made on another file
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let copy = dir.join("default");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["config.json", "model.safetensors", "latent_bank.safetensors"] {
        std::fs::copy(shipped.join(f), copy.join(f)).unwrap();
    }
    let out = run(&["calibrate", "--model", &copy.display().to_string(), "--data", &data]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("frames") && stderr.contains("mini.safetensors"),
        "{stderr}"
    );
    assert!(!copy.join(CALIBRATION).exists());
    // no split recorded (as an imported checkpoint)
    let config_path = copy.join("config.json");
    let mut config: Json =
        serde_json::from_str(&std::fs::read_to_string(&config_path).unwrap()).unwrap();
    config["provenance"].as_object_mut().unwrap().remove("split");
    std::fs::write(&config_path, serde_json::to_string(&config).unwrap()).unwrap();
    let out = run(&["calibrate", "--model", &copy.display().to_string(), "--data", &data]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("records no split")
            && stderr.contains("config.json"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
