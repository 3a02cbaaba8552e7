//! `import-pth` and `decode` on bad input: a clear `error: ...` line naming the file and the problem,
//! a non-zero exit, and never a panic.

mod shared_fixtures;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gpg-import-cli-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap()
}

/// Asserts a clean failure and returns its message.
fn failure(out: &Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "expected a failure; stderr: {stderr}");
    assert!(stderr.starts_with("error: "), "no `error:` line: {stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("stack backtrace"),
        "panicked: {stderr}"
    );
    stderr
}

fn import(pth: &Path, arch: Option<&str>, out: &Path) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "import-pth".as_ref(),
        "--pth".as_ref(),
        pth.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    if let Some(a) = arch {
        args.extend::<[&std::ffi::OsStr; 2]>(["--arch".as_ref(), a.as_ref()]);
    }
    run(&args)
}

#[test]
fn a_wrong_arch_names_the_tensor_and_both_shapes() {
    let Some(fixtures) =
        shared_fixtures::dissertation_checkpoints("a_wrong_arch_names_the_tensor_and_both_shapes")
    else {
        return;
    };
    let dir = scratch_dir("arch");
    let out = import(&fixtures.join("cvae_02_weights_2.pth"), Some("cvae_02_3"), &dir.join("m"));
    let msg = failure(&out);
    // cvae_02_3's first decoder layer has 128 outputs; the checkpoint's (cvae_02) has 256
    assert!(
        msg.contains("cvae_02_3")
            && msg.contains("decoder.0.bias")
            && msg.contains("[128]")
            && msg.contains("[256]"),
        "{msg}"
    );
    assert!(!dir.join("m").exists(), "a refused import wrote a model directory");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_right_arch_is_accepted() {
    let Some(fixtures) = shared_fixtures::dissertation_checkpoints("the_right_arch_is_accepted")
    else {
        return;
    };
    let dir = scratch_dir("right");
    let out = import(&fixtures.join("cvae_01_weights.pth"), Some("cvae_01"), &dir.join("m"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.join("m/config.json").is_file() && dir.join("m/model.safetensors").is_file());
    let config = std::fs::read_to_string(dir.join("m/config.json")).unwrap();
    assert!(!config.contains("\"scalers\""), "an import must record no scalers: {config}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_file_that_is_not_a_zip_is_refused_by_name() {
    let dir = scratch_dir("notzip");
    let bogus = dir.join("weights.pth");
    std::fs::write(&bogus, b"this is not a checkpoint at all").unwrap();
    let msg = failure(&import(&bogus, None, &dir.join("m")));
    assert!(msg.contains("weights.pth") && msg.contains("not a zip"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_truncated_checkpoint_is_refused_by_name() {
    let Some(fixtures) =
        shared_fixtures::dissertation_checkpoints("a_truncated_checkpoint_is_refused_by_name")
    else {
        return;
    };
    let dir = scratch_dir("truncated");
    let whole = std::fs::read(fixtures.join("cvae_02_weights_2.pth")).unwrap();
    for (tag, keep) in [("half", whole.len() / 2), ("tail", whole.len() - 10)] {
        let cut = dir.join(format!("{tag}.pth"));
        std::fs::write(&cut, &whole[..keep]).unwrap();
        let msg = failure(&import(&cut, None, &dir.join("m")));
        assert!(msg.contains(&format!("{tag}.pth")), "{msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Copies a real checkpoint, passing every entry through `edit(name, bytes)` (None drops it).
fn rewrite_checkpoint(fixtures: &Path, to: &Path, edit: impl Fn(&str, Vec<u8>) -> Option<Vec<u8>>) {
    use std::io::{Read, Write};
    let mut from =
        zip::ZipArchive::new(std::fs::File::open(fixtures.join("cvae_01_weights.pth")).unwrap())
            .unwrap();
    let mut zip = zip::ZipWriter::new(std::fs::File::create(to).unwrap());
    for i in 0..from.len() {
        let mut entry = from.by_index(i).unwrap();
        let name = entry.name().to_owned();
        let mut bytes = Vec::new();
        entry.read_to_end(&mut bytes).unwrap();
        if let Some(bytes) = edit(&name, bytes) {
            zip.start_file(name, zip::write::SimpleFileOptions::default()).unwrap();
            zip.write_all(&bytes).unwrap();
        }
    }
    zip.finish().unwrap();
}

fn replace_all(bytes: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i..].starts_with(from) {
            out.extend_from_slice(to);
            i += from.len();
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    out
}

#[test]
fn integer_tensors_are_refused_by_name() {
    let Some(fixtures) =
        shared_fixtures::dissertation_checkpoints("integer_tensors_are_refused_by_name")
    else {
        return;
    };
    let dir = scratch_dir("int");
    let path = dir.join("ints.pth");
    // the pickle names storage classes as newline-terminated globals, so a rename keeps it valid
    rewrite_checkpoint(&fixtures, &path, |name, bytes| {
        Some(if name.ends_with("data.pkl") {
            replace_all(&bytes, b"FloatStorage", b"LongStorage")
        } else {
            bytes
        })
    });
    let msg = failure(&import(&path, None, &dir.join("m")));
    assert!(
        msg.contains("ints.pth")
            && msg.contains("tensor ")
            && msg.contains("not a floating-point type"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_corrupt_pickle_or_storage_is_refused_by_name() {
    let Some(fixtures) =
        shared_fixtures::dissertation_checkpoints("a_corrupt_pickle_or_storage_is_refused_by_name")
    else {
        return;
    };
    let dir = scratch_dir("corrupt");
    type Edit<'a> = &'a dyn Fn(&str, Vec<u8>) -> Option<Vec<u8>>;
    let cases: [(&str, Edit, &str); 3] = [
        (
            "cut_pickle",
            &|n, b| Some(if n.ends_with("data.pkl") { b[..b.len() / 2].to_vec() } else { b }),
            "cannot parse data.pkl",
        ),
        (
            "garbage_pickle",
            &|n, b| Some(if n.ends_with("data.pkl") { b"\x80\x02garbage".to_vec() } else { b }),
            "cannot parse data.pkl",
        ),
        (
            "cut_storage",
            &|n, b| Some(if n.ends_with("data/0") { b[..100].to_vec() } else { b }),
            "holds 100 bytes",
        ),
    ];
    for (tag, edit, expected) in cases {
        let path = dir.join(format!("{tag}.pth"));
        rewrite_checkpoint(&fixtures, &path, edit);
        let msg = failure(&import(&path, None, &dir.join("m")));
        assert!(msg.contains(&format!("{tag}.pth")) && msg.contains(expected), "{tag}: {msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_zip_without_a_pickle_is_refused() {
    let Some(fixtures) =
        shared_fixtures::dissertation_checkpoints("a_zip_without_a_pickle_is_refused")
    else {
        return;
    };
    let dir = scratch_dir("nopkl");
    let path = dir.join("other.pth");
    rewrite_checkpoint(&fixtures, &path, |name, bytes| {
        (!name.ends_with("data.pkl")).then_some(bytes)
    });
    let msg = failure(&import(&path, None, &dir.join("m")));
    assert!(msg.contains("other.pth") && msg.contains("data.pkl"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn decode_inputs_of_the_wrong_shape_name_the_tensor() {
    let Some(fixtures) = shared_fixtures::dissertation_checkpoints(
        "decode_inputs_of_the_wrong_shape_name_the_tensor",
    ) else {
        return;
    };
    use grasp_pose_gen::model::weights::{save_safetensors, HostTensor, NamedTensors};
    let dir = scratch_dir("decode");
    let input = dir.join("in.safetensors");
    let mut t = NamedTensors::new();
    t.insert("z".into(), HostTensor::new(vec![2, 16], vec![0.0; 32]));
    t.insert("c".into(), HostTensor::new(vec![2, 30], vec![0.0; 60]));
    save_safetensors(&t, &input).unwrap();
    let pth = fixtures.join("cvae_01_weights.pth");
    let decode = |input: &Path| {
        let output = dir.join("out.safetensors");
        run(&[
            "decode".as_ref(),
            "--model".as_ref(),
            pth.as_os_str(),
            "--input".as_ref(),
            input.as_os_str(),
            "--output".as_ref(),
            output.as_os_str(),
        ])
    };
    let msg = failure(&decode(&input));
    assert!(
        msg.contains("in.safetensors")
            && msg.contains("tensor z")
            && msg.contains("[N, 32]")
            && msg.contains("[2, 16]"),
        "{msg}"
    );

    t.insert("z".into(), HostTensor::new(vec![2, 32], vec![0.0; 64]));
    t.remove("c");
    save_safetensors(&t, &input).unwrap();
    let msg = failure(&decode(&input));
    assert!(msg.contains("tensor c is missing"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}
