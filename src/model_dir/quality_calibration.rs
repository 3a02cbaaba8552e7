//! `quality_calibration.json`: what the training hands of a model say about grasps, beside
//! `config.json`. It holds the ranges of the training hands' bone lengths and flexion angles (the
//! anatomical check) and, per training object, the distributions that a grasp's score compares it
//! with: penetration depth, fingertips in contact, thumb opposition and the combined typicality
//! (how `quality` builds and reads them is documented there). It depends on the training split
//! of the data alone, not on the weights: `train` writes it, and `calibrate` adds it to a model
//! that has none (or refits it) without touching anything else.
//!
//! A model directory without the file (an imported `.pth` checkpoint, a synthetic test model, a
//! model trained before calibration existed) loads as before; its grasps then carry no score.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::layout::NUM_JOINTS;

use super::ModelError;

pub const QUALITY_CALIBRATION_FILE: &str = "quality_calibration.json";
pub const QUALITY_CALIBRATION_FORMAT: &str = "grasp_pose_gen.quality_calibration/1";

/// Bone lengths recorded: one per joint but the wrist.
pub const CALIBRATED_BONES: usize = NUM_JOINTS - 1;
/// Flexion angles recorded: three per finger.
pub const CALIBRATED_FLEXIONS: usize = 15;
/// Fingertips, hence contact counts 0..=5.
pub const CONTACT_COUNTS: usize = 6;

/// A closed interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    pub min: f64,
    pub max: f64,
}

/// The grasps of one training object: its box and the distributions of its grasps' figures.
/// Quantiles are `quantiles + 1` evenly spaced order statistics (the minimum first, the maximum last).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectReference {
    pub object: String,
    pub frames: usize,
    /// The median box of its frames, half extents (m) sorted largest first.
    pub half_extents_m: [f64; 3],
    /// Deepest penetration of each grasp (mm).
    pub penetration_mm_quantiles: Vec<f64>,
    /// Frames with 0, 1, ..., 5 fingertips in contact.
    pub contact_count_frames: [usize; CONTACT_COUNTS],
    /// Frames whose thumb opposes another finger.
    pub thumb_opposed_frames: usize,
    /// The combined typicality of each of its grasps, in [0, 1].
    pub typicality_quantiles: Vec<f64>,
}

/// What a calibration was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedOn {
    /// The data file's path as given, and its SHA-256.
    pub data_file: String,
    pub data_sha256: String,
    /// Frames of the training part it was fitted on, and of the validation part that set the
    /// anatomical margins.
    pub train_frames: usize,
    pub validation_frames: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QualityCalibration {
    pub format: String,
    pub fitted_on: FittedOn,
    /// Range of each bone length over the training hands (m), bones ordered by child joint.
    pub bone_length_m: Vec<Interval>,
    /// Range of each flexion angle over the training hands (degrees), three per finger in the
    /// layout's finger order (index, middle, little, ring, thumb).
    pub flexion_deg: Vec<Interval>,
    /// Margins the anatomical check allows beyond those ranges (m, degrees).
    pub bone_length_margin_m: f64,
    pub flexion_margin_deg: f64,
    /// Object references weigh exp(-d / size_similarity), d the sum over the three sorted axes of
    /// |ln(half extent / reference half extent)|.
    pub size_similarity: f64,
    pub objects: Vec<ObjectReference>,
}

/// A calibration that fails its checks; the message names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationFault {
    #[error("format is {0:?}, this build reads {QUALITY_CALIBRATION_FORMAT:?}")]
    Format(String),
    #[error("{field} has {found} entries, expected {expected}")]
    IntervalCount { field: &'static str, found: usize, expected: usize },
    #[error("{field}[{index}] is {interval:?}, expected finite min <= max")]
    Interval { field: &'static str, index: usize, interval: Interval },
    #[error("{field} is {value}, expected a finite value of at least 0")]
    Margin { field: &'static str, value: f64 },
    #[error("size_similarity is {0}, expected a positive finite value")]
    SizeSimilarity(f64),
    #[error("objects is empty: a calibration needs at least one training object")]
    NoObjects,
    #[error("{field} is 0")]
    NoFrames { field: String },
    #[error("{field} is {values:?}, expected positive values, largest first")]
    HalfExtents { field: String, values: [f64; 3] },
    #[error("{field} has {found} values, expected {expected} (as objects[0]) and at least 2")]
    QuantileCount { field: String, found: usize, expected: usize },
    #[error("{field} has a value outside [{lo}, {hi}]")]
    QuantileRange { field: String, lo: f64, hi: f64 },
    #[error("{field} is not in increasing order")]
    QuantileOrder { field: String },
    #[error("{field} sums to {sum}, not frames ({frames})")]
    ContactCounts { field: String, sum: usize, frames: usize },
    #[error("{field} is {value}, more than frames ({frames})")]
    ThumbOpposed { field: String, value: usize, frames: usize },
}

impl QualityCalibration {
    /// The checks a calibration must pass before it is used.
    pub fn check(&self) -> Result<(), CalibrationFault> {
        if self.format != QUALITY_CALIBRATION_FORMAT {
            return Err(CalibrationFault::Format(self.format.clone()));
        }
        check_intervals("bone_length_m", &self.bone_length_m, CALIBRATED_BONES)?;
        check_intervals("flexion_deg", &self.flexion_deg, CALIBRATED_FLEXIONS)?;
        for (field, value) in [
            ("bone_length_margin_m", self.bone_length_margin_m),
            ("flexion_margin_deg", self.flexion_margin_deg),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(CalibrationFault::Margin { field, value });
            }
        }
        if !(self.size_similarity.is_finite() && self.size_similarity > 0.0) {
            return Err(CalibrationFault::SizeSimilarity(self.size_similarity));
        }
        if self.objects.is_empty() {
            return Err(CalibrationFault::NoObjects);
        }
        let quantiles = self.objects[0].penetration_mm_quantiles.len();
        for (i, o) in self.objects.iter().enumerate() {
            let at = |field: &str| format!("objects[{i}] ({}).{field}", o.object);
            if o.frames == 0 {
                return Err(CalibrationFault::NoFrames { field: at("frames") });
            }
            if o.half_extents_m.iter().any(|h| !(h.is_finite() && *h > 0.0))
                || o.half_extents_m.windows(2).any(|w| w[0] < w[1])
            {
                return Err(CalibrationFault::HalfExtents {
                    field: at("half_extents_m"),
                    values: o.half_extents_m,
                });
            }
            check_quantiles(
                at("penetration_mm_quantiles"),
                &o.penetration_mm_quantiles,
                quantiles,
                (0.0, f64::INFINITY),
            )?;
            check_quantiles(
                at("typicality_quantiles"),
                &o.typicality_quantiles,
                quantiles,
                (0.0, 1.0),
            )?;
            let sum = o.contact_count_frames.iter().sum::<usize>();
            if sum != o.frames {
                return Err(CalibrationFault::ContactCounts {
                    field: at("contact_count_frames"),
                    sum,
                    frames: o.frames,
                });
            }
            if o.thumb_opposed_frames > o.frames {
                return Err(CalibrationFault::ThumbOpposed {
                    field: at("thumb_opposed_frames"),
                    value: o.thumb_opposed_frames,
                    frames: o.frames,
                });
            }
        }
        Ok(())
    }
}

fn check_intervals(
    field: &'static str,
    v: &[Interval],
    expected: usize,
) -> Result<(), CalibrationFault> {
    if v.len() != expected {
        return Err(CalibrationFault::IntervalCount { field, found: v.len(), expected });
    }
    match v.iter().position(|i| !(i.min.is_finite() && i.max.is_finite() && i.min <= i.max)) {
        Some(index) => Err(CalibrationFault::Interval { field, index, interval: v[index] }),
        None => Ok(()),
    }
}

fn check_quantiles(
    field: String,
    q: &[f64],
    expected: usize,
    (lo, hi): (f64, f64),
) -> Result<(), CalibrationFault> {
    if q.len() < 2 || q.len() != expected {
        return Err(CalibrationFault::QuantileCount { field, found: q.len(), expected });
    }
    if q.iter().any(|v| !(v.is_finite() && *v >= lo && *v <= hi)) {
        return Err(CalibrationFault::QuantileRange { field, lo, hi });
    }
    if q.windows(2).any(|w| w[0] > w[1]) {
        return Err(CalibrationFault::QuantileOrder { field });
    }
    Ok(())
}

/// Reads and checks `dir/quality_calibration.json`; `None` when the model has none.
pub fn read_quality_calibration(dir: &Path) -> Result<Option<QualityCalibration>, ModelError> {
    let path = dir.join(QUALITY_CALIBRATION_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let err = |reason: String| ModelError::File { file: path.clone(), reason };
    let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
    let calibration: QualityCalibration =
        serde_json::from_str(&text).map_err(|e| err(format!("not a quality calibration: {e}")))?;
    calibration.check().map_err(|fault| err(fault.to_string()))?;
    Ok(Some(calibration))
}

/// Writes `dir/quality_calibration.json`, or removes a stale one when `calibration` is `None`.
pub fn write_quality_calibration(
    dir: &Path,
    calibration: Option<&QualityCalibration>,
) -> Result<(), ModelError> {
    let path = dir.join(QUALITY_CALIBRATION_FILE);
    let err = |e: std::io::Error| ModelError::File { file: path.clone(), reason: e.to_string() };
    match calibration {
        Some(c) => std::fs::write(
            &path,
            serde_json::to_string_pretty(c).expect("a calibration always serialises") + "\n",
        )
        .map_err(err),
        None if path.exists() => std::fs::remove_file(&path).map_err(err),
        None => Ok(()),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small valid calibration (three quantiles per distribution, one object).
    pub(crate) fn example() -> QualityCalibration {
        QualityCalibration {
            format: QUALITY_CALIBRATION_FORMAT.into(),
            fitted_on: FittedOn {
                data_file: "x.safetensors".into(),
                data_sha256: "00".into(),
                train_frames: 4,
                validation_frames: 2,
            },
            bone_length_m: vec![Interval { min: 0.01, max: 0.05 }; CALIBRATED_BONES],
            flexion_deg: vec![Interval { min: -20.0, max: 100.0 }; CALIBRATED_FLEXIONS],
            bone_length_margin_m: 0.002,
            flexion_margin_deg: 5.0,
            size_similarity: 0.25,
            objects: vec![ObjectReference {
                object: "box".into(),
                frames: 4,
                half_extents_m: [0.1, 0.05, 0.03],
                penetration_mm_quantiles: vec![0.0, 0.0, 2.0],
                contact_count_frames: [0, 0, 1, 1, 2, 0],
                thumb_opposed_frames: 3,
                typicality_quantiles: vec![0.1, 0.4, 0.9],
            }],
        }
    }

    #[test]
    fn a_calibration_round_trips_and_a_damaged_one_names_its_file_and_field() {
        let dir =
            std::env::temp_dir().join(format!("gpg_quality_calibration_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(read_quality_calibration(&dir).unwrap(), None, "no file: no calibration");
        let c = example();
        write_quality_calibration(&dir, Some(&c)).unwrap();
        assert_eq!(read_quality_calibration(&dir).unwrap(), Some(c.clone()));
        let mut bad = c.clone();
        bad.objects[0].contact_count_frames = [0, 0, 1, 1, 1, 0];
        std::fs::write(dir.join(QUALITY_CALIBRATION_FILE), serde_json::to_string(&bad).unwrap())
            .unwrap();
        let e = read_quality_calibration(&dir).unwrap_err().to_string();
        assert!(
            e.contains(QUALITY_CALIBRATION_FILE)
                && e.contains("objects[0] (box).contact_count_frames"),
            "{e}"
        );
        std::fs::write(dir.join(QUALITY_CALIBRATION_FILE), "{\"format\": 3}").unwrap();
        assert!(read_quality_calibration(&dir)
            .unwrap_err()
            .to_string()
            .contains("not a quality calibration"));
        // removing: a model saved without one leaves none behind
        write_quality_calibration(&dir, None).unwrap();
        assert!(!dir.join(QUALITY_CALIBRATION_FILE).exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bundle_saves_its_calibration_and_a_bundle_without_one_leaves_none_behind() {
        let dir =
            std::env::temp_dir().join(format!("gpg_bundle_calibration_{}", std::process::id()));
        let mut with = crate::model_dir::synthetic::synthetic_bundle(1);
        with.quality_calibration = Some(example());
        with.save(&dir).unwrap();
        assert_eq!(
            crate::model_dir::ModelBundle::load(&dir).unwrap().quality_calibration,
            Some(example())
        );
        crate::model_dir::synthetic::synthetic_bundle(1).save(&dir).unwrap();
        assert!(!dir.join(QUALITY_CALIBRATION_FILE).exists());
        assert_eq!(crate::model_dir::ModelBundle::load(&dir).unwrap().quality_calibration, None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_checks_catch_each_kind_of_damage() {
        let broken: [fn(&mut QualityCalibration); 6] = [
            |c| c.format = "other/1".into(),
            |c| c.bone_length_m.pop().map(|_| ()).unwrap_or(()),
            |c| c.flexion_deg[3] = Interval { min: 5.0, max: 1.0 },
            |c| c.objects[0].penetration_mm_quantiles = vec![0.0, 3.0, 2.0],
            |c| c.objects[0].typicality_quantiles = vec![0.0, 0.5, 1.5],
            |c| c.objects[0].half_extents_m = [0.01, 0.05, 0.03],
        ];
        assert_eq!(example().check(), Ok(()));
        for (k, f) in broken.iter().enumerate() {
            let mut c = example();
            f(&mut c);
            assert!(c.check().is_err(), "damage {k} passed the checks");
        }
    }
}
