//! The node's memory when a reliable and a best-effort subscriber read the same outputs (a planner
//! beside a monitoring tool). Before output writers were capped (output_max_samples), RustDDS kept
//! every sample for the best-effort reader's sake and the node grew for as long as a run lasted
//! (with `output_max_samples:=8192`, RustDDS's own backstop: 201 MB in 40 s, 99 of them in the
//! second half). With the capped writers it settles 20 to 30 s into a run, 50 to 62 MB above its
//! start, but on a loaded machine it can step up once more later (CI: +25 MB between 20 and 30 s,
//! then flat, 75 MB in all). So the test runs 40 s and its bounds sit between the two: about twice
//! the worst capped figures seen, about half the uncapped ones. The node also logs, once per
//! output topic, that both kinds of reader read it. `bench-node` runs the node in its own process
//! and reads its VmRSS, as a user measures it.

use std::process::Command;

/// The figure `bench-node` prints after `label` (e.g. "growth start->end "), as a number.
fn figure_after(output: &str, label: &str) -> f64 {
    let at = output
        .find(label)
        .unwrap_or_else(|| panic!("no `{label}` in the benchmark's output:\n{output}"));
    let rest = &output[at + label.len()..];
    let number: String =
        rest.chars().take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '+' | '-')).collect();
    number.parse().unwrap_or_else(|_| panic!("`{label}` is not followed by a number in:\n{output}"))
}

#[test]
fn mixed_reliable_and_best_effort_subscribers_do_not_grow_the_node() {
    let output = Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench-node", "--model", "models/default", "--only", "memory", "--outputs", "mixed"])
        .args(["--memory-rate", "200", "--memory-seconds", "40", "--domain", "205"])
        .output()
        .expect("bench-node runs");
    let text = String::from_utf8_lossy(&output.stdout).to_string()
        + &String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "bench-node failed:\n{text}");
    let growth = figure_after(&text, "growth start->end ");
    let last_half = figure_after(&text, "20 s->end ");
    // A reliable writer of RustDDS frees acknowledged samples every 6 s only, so about 6 s of
    // answers (some 15 KB each at K = 16) and markers stay held, plus output_max_samples of each
    // for the best-effort reader; the heap settles over the first few clean-ups. Without the cap
    // it grows for as long as the run lasts (above). Measured with the cap: the second half
    // -0.1 to +1.9 MB on a quiet machine, +11 MB beside a busy loop, +25 MB once in CI.
    assert!(
        growth <= 120.0,
        "the node grew by {growth} MB in 40 s with mixed subscribers:\n{text}"
    );
    assert!(last_half <= 50.0, "the node grew by {last_half} MB over the last 20 s:\n{text}");
    let (sent, answered) = (figure_after(&text, "  sent "), figure_after(&text, " answered "));
    // the reliable reader keeps up at this rate, so it receives every answer the node sends; a
    // pair the node itself never answered (a starved machine) is not the writers' loss
    assert!(
        answered >= 0.99 * sent,
        "the reliable reader got {answered} answers of {sent} pairs:\n{text}"
    );
    // and the node says what the best-effort reader costs, once per output topic it reads
    for topic in ["/grasp/hands", "/grasp/markers"] {
        let line = format!("{topic}: reliable and best-effort subscribers at once");
        assert_eq!(text.matches(&line).count(), 1, "the node did not log `{line}` once:\n{text}");
    }
    let watcher = figure_after(&text, "best-effort watcher received ");
    assert!(watcher > 0.0, "the best-effort reader received nothing:\n{text}");
}
