//! `grasp_pose_gen prepare`: reads an HO-3D_v3 copy as distributed and writes the prepared feature file.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};

use crate::data::ho3d::{self, Ho3dFrame, ReadReport};
use crate::data::prepared::file_sha256;

/// Progress is drawn for lists longer than this (and only when stderr is a terminal).
const PROGRESS_MIN_FRAMES: usize = 500;
/// Skipped bad frames listed one by one in the summary; the rest are only counted.
const BAD_FRAMES_LISTED: usize = 20;

/// Read HO-3D_v3 annotations (DIR/train/SEQ/meta/FRAME.pkl, for each SEQ/FRAME of DIR/train.txt) and
/// write their hand and object fields to one safetensors file for training and evaluation.
#[derive(clap::Args, Debug)]
#[command(after_long_help = "\
Frames whose needed fields (handPose, handTrans, handJoints3D, objTrans, objRot, objCorners3D,
objName) are None are HO-3D's unannotated frames: they are always skipped and counted.

A bad frame (no pickle file, an unreadable or truncated pickle, a missing key, an array of the wrong
shape or a non-float dtype, a non-finite value, an object name that is not text) stops the run with
its error, naming the file and the reason; with --skip-bad it is skipped, counted with its reason,
and the run goes on. A missing directory or list, a malformed or repeated list line, or an empty
list always stop the run. Nothing is written unless at least one frame was read.")]
pub struct PrepareArgs {
    /// HO-3D_v3 directory, holding train.txt and train/SEQ/meta/FRAME.pkl.
    #[arg(long, value_name = "DIR")]
    pub ho3d: PathBuf,
    /// Prepared file to write (safetensors).
    #[arg(long, value_name = "FILE.safetensors")]
    pub out: PathBuf,
    /// List of frames to read, one SEQ/FRAME per line, instead of DIR/train.txt.
    #[arg(long, value_name = "FILE")]
    pub list: Option<PathBuf>,
    /// Skip bad frames (counted with their reasons) instead of stopping at the first one.
    #[arg(long)]
    pub skip_bad: bool,
}

pub fn run(args: PrepareArgs) -> anyhow::Result<()> {
    ho3d::check_dir(&args.ho3d)?;
    let list = args.list.clone().unwrap_or_else(|| ho3d::default_list(&args.ho3d));
    let entries = ho3d::read_list(&list)?;

    let started = Instant::now();
    let progress = progress_bar(entries.len());
    let read = ho3d::read_frames(&args.ho3d, &entries, args.skip_bad, || progress.inc(1));
    progress.finish_and_clear();
    let (frames, report) = read?;
    let seconds = started.elapsed().as_secs_f64();

    if frames.is_empty() {
        bail!(
            "{}: none of the {} listed frames has annotations ({} unannotated, {} bad); nothing written",
            list.display(),
            report.listed,
            report.unannotated.len(),
            report.skipped_bad.len()
        );
    }
    let summary = summary(&args, &list, &frames, &report, seconds);
    let set = ho3d::into_prepared(frames);
    set.save(&args.out)?;
    let sha =
        file_sha256(&args.out).with_context(|| format!("cannot hash {}", args.out.display()))?;
    // The summary is for people; a closed stdout (`| head`) must not turn a written file into a failure.
    let mut out = std::io::stdout().lock();
    let _ = write!(out, "{summary}");
    let _ = writeln!(out, "wrote {} ({} frames, sha256 {sha})", args.out.display(), set.len());
    Ok(())
}

fn progress_bar(len: usize) -> ProgressBar {
    if len < PROGRESS_MIN_FRAMES || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    let style =
        ProgressStyle::with_template("reading {bar:40} {pos}/{len} frames, {per_sec}, {eta} left")
            .expect("a valid progress template");
    bar.set_style(style);
    bar
}

/// The run's summary: counts, reasons for skipping, frames per object and per sequence, speed.
fn summary(
    args: &PrepareArgs,
    list: &Path,
    frames: &[Ho3dFrame],
    report: &ReadReport,
    seconds: f64,
) -> String {
    let mut s = String::new();
    let skipped = report.unannotated.len() + report.skipped_bad.len();
    let _ = writeln!(s, "HO-3D directory: {}", args.ho3d.display());
    let _ = writeln!(s, "list:            {}", list.display());
    let _ = writeln!(s, "frames listed:   {}", report.listed);
    let _ = writeln!(s, "frames read:     {}", frames.len());
    let _ = writeln!(s, "frames skipped:  {skipped}");
    if !report.unannotated.is_empty() {
        let _ =
            writeln!(s, "  {:>6}  unannotated (needed fields are None)", report.unannotated.len());
    }
    let reasons = count(report.skipped_bad.iter().map(|(_, e)| e.category()));
    for (reason, n) in &reasons {
        let _ = writeln!(s, "  {n:>6}  bad: {reason}");
    }
    for (_, e) in report.skipped_bad.iter().take(BAD_FRAMES_LISTED) {
        let _ = writeln!(s, "          {e}");
    }
    if report.skipped_bad.len() > BAD_FRAMES_LISTED {
        let _ = writeln!(
            s,
            "          ... and {} more bad frames",
            report.skipped_bad.len() - BAD_FRAMES_LISTED
        );
    }
    for (title, names) in [
        ("frames per object:", count(frames.iter().map(|f| f.object.as_str()))),
        ("frames per sequence:", count(frames.iter().map(|f| f.sequence.as_str()))),
    ] {
        let _ = writeln!(s, "{title}");
        for (name, n) in names {
            let _ = writeln!(s, "  {n:>6}  {name}");
        }
    }
    let rate = report.listed as f64 / seconds.max(1e-9);
    let _ =
        writeln!(s, "read {} listed frames in {seconds:.2} s ({rate:.0} frames/s)", report.listed);
    s
}

fn count<'a>(names: impl Iterator<Item = &'a str>) -> BTreeMap<&'a str, usize> {
    let mut counts = BTreeMap::new();
    for n in names {
        *counts.entry(n).or_default() += 1;
    }
    counts
}
