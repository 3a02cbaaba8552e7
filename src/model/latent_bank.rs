//! The latent prior a trained model samples from: its own encoder's posteriors of training hands.
//!
//! A CVAE is trained so that the average posterior q(z | hand) over the training hands is close to
//! N(0, I), but never equal to it: prior draws that fall where no training hand's posterior lies
//! decode to blends of ways of holding, away from every grasp the augmented training data holds
//! for that box. Drawing z
//! from a mixture of those posteriors instead, one Gaussian per training frame, decodes to hands
//! like the training grasps, moved by the decoder onto the box it is given (the encoder of the
//! default architecture does not see the box). See `sampler::GraspModel::latents` for what it
//! gains.
//!
//! Pure data and arithmetic; the file it is stored in is read and written by `bundle`.

use super::weights::{HostTensor, NamedTensors};

/// The file beside `model.safetensors` that holds the bank.
pub const LATENT_BANK_FILE: &str = "latent_bank.safetensors";
/// Training frames kept in a bank, evenly spaced over the training part. Frames of one sequence
/// are nearly alike, so a few hundred already hold every grasp (a bank of every 24th training
/// frame scored as well as one of all of them).
pub const MAX_BANK_ENTRIES: usize = 1024;

const MEAN: &str = "mean";
const STD: &str = "std";

/// One diagonal Gaussian per kept training frame: means and standard deviations, `[entries, dim]`.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentBank {
    dim: usize,
    means: Vec<f32>,
    stds: Vec<f32>,
}

impl LatentBank {
    /// From encoder outputs, one `mean | log-variance` row of `2 * dim` values per frame.
    pub fn from_encoder_output(mean_log_var: &[f32], dim: usize) -> LatentBank {
        assert!(
            dim > 0 && mean_log_var.len().is_multiple_of(2 * dim),
            "encoder rows are mean | log-variance"
        );
        let (mut means, mut stds) = (
            Vec::with_capacity(mean_log_var.len() / 2),
            Vec::with_capacity(mean_log_var.len() / 2),
        );
        for row in mean_log_var.chunks_exact(2 * dim) {
            means.extend_from_slice(&row[..dim]);
            stds.extend(row[dim..].iter().map(|log_var| (0.5 * log_var).exp()));
        }
        LatentBank { dim, means, stds }
    }

    pub fn entries(&self) -> usize {
        self.means.len() / self.dim
    }

    /// Turns a standard normal draw `eps` into a draw of entry `entry`'s Gaussian, in place.
    pub fn draw_in_place(&self, entry: usize, eps: &mut [f32]) {
        assert_eq!(eps.len(), self.dim);
        let (mean, std) = (
            &self.means[entry * self.dim..][..self.dim],
            &self.stds[entry * self.dim..][..self.dim],
        );
        for ((z, m), s) in eps.iter_mut().zip(mean).zip(std) {
            *z = m + s * *z;
        }
    }

    /// The entry of draw `draw` of `count` stratified draws: the bank cut into `count` equal
    /// strata, turned by `offset`, and the entry at `place` within stratum `draw` (both in [0, 1)).
    pub fn stratified_entry(&self, draw: usize, count: usize, offset: f64, place: f64) -> usize {
        let at = ((draw as f64 + place) / count as f64 + offset).fract();
        ((at * self.entries() as f64) as usize).min(self.entries() - 1)
    }

    pub fn to_tensors(&self) -> NamedTensors {
        let shape = vec![self.entries(), self.dim];
        NamedTensors::from([
            (MEAN.to_string(), HostTensor::new(shape.clone(), self.means.clone())),
            (STD.to_string(), HostTensor::new(shape, self.stds.clone())),
        ])
    }

    /// Reads the tensors of [`LatentBank::to_tensors`] back, for a model with latent size `dim`;
    /// the error names the tensor and what is wrong with it.
    pub fn from_tensors(
        tensors: &NamedTensors,
        dim: usize,
        entries: usize,
    ) -> Result<LatentBank, LatentBankError> {
        let get = |name: &'static str| -> Result<&HostTensor, LatentBankError> {
            let t = tensors.get(name).ok_or(LatentBankError::Missing { name })?;
            if t.shape != [entries, dim] {
                return Err(LatentBankError::Shape { name, entries, dim, found: t.shape.clone() });
            }
            if t.data.iter().any(|v| !v.is_finite()) {
                return Err(LatentBankError::NonFinite { name });
            }
            Ok(t)
        };
        let (means, stds) = (get(MEAN)?, get(STD)?);
        if stds.data.iter().any(|s| *s <= 0.0) {
            return Err(LatentBankError::NotPositive);
        }
        if let Some(extra) = tensors.keys().find(|k| *k != MEAN && *k != STD) {
            return Err(LatentBankError::Unexpected { name: extra.clone() });
        }
        if entries == 0 {
            return Err(LatentBankError::Empty);
        }
        Ok(LatentBank { dim, means: means.data.clone(), stds: stds.data.clone() })
    }
}

/// What is wrong with the tensors of a stored latent bank.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LatentBankError {
    #[error("tensor {name} is missing")]
    Missing { name: &'static str },
    #[error("tensor {name}: expected shape [{entries}, {dim}] (config.json's latent_bank.entries, the latent size), found {found:?}")]
    Shape { name: &'static str, entries: usize, dim: usize, found: Vec<usize> },
    #[error("tensor {name} holds a non-finite value")]
    NonFinite { name: &'static str },
    #[error("tensor {STD} holds a standard deviation that is not positive")]
    NotPositive,
    #[error("tensor {name} is not part of a latent bank")]
    Unexpected { name: String },
    #[error("the bank has no entries")]
    Empty,
}

/// The training rows a bank keeps: at most `max` of `train`, evenly spaced, in order.
pub fn bank_rows(train: &[usize], max: usize) -> Vec<usize> {
    if train.len() <= max {
        return train.to_vec();
    }
    (0..max).map(|i| train[i * train.len() / max]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_rows_become_means_and_deviations() {
        // two frames, latent size 2: mean | log-variance
        let bank = LatentBank::from_encoder_output(
            &[1.0, -1.0, 0.0, 2.0f32.ln() * 2.0, 3.0, 4.0, -2.0, 0.0],
            2,
        );
        assert_eq!(bank.entries(), 2);
        let mut eps = [1.0, 1.0];
        bank.draw_in_place(0, &mut eps);
        assert!((eps[0] - 2.0).abs() < 1e-6 && (eps[1] - 1.0).abs() < 1e-6, "{eps:?}");
        let mut eps = [0.5, -1.0];
        bank.draw_in_place(1, &mut eps);
        assert!(
            (eps[0] - (3.0 + 0.5 * (-1.0f32).exp())).abs() < 1e-6 && (eps[1] - 3.0).abs() < 1e-6,
            "{eps:?}"
        );
    }

    #[test]
    fn tensors_round_trip_and_bad_ones_are_named() {
        let bank = LatentBank::from_encoder_output(&[0.1, 0.2, -1.0, -2.0, 0.3, 0.4, 0.0, 1.0], 2);
        let t = bank.to_tensors();
        assert_eq!(LatentBank::from_tensors(&t, 2, 2).unwrap(), bank);
        let e = LatentBank::from_tensors(&t, 3, 2).unwrap_err().to_string();
        assert!(e.contains("tensor mean") && e.contains("[2, 3]") && e.contains("[2, 2]"), "{e}");
        let mut bad = t.clone();
        bad.get_mut("std").unwrap().data[1] = 0.0;
        assert!(LatentBank::from_tensors(&bad, 2, 2)
            .unwrap_err()
            .to_string()
            .contains("not positive"));
        let mut bad = t.clone();
        bad.get_mut("mean").unwrap().data[0] = f32::NAN;
        assert!(LatentBank::from_tensors(&bad, 2, 2)
            .unwrap_err()
            .to_string()
            .contains("tensor mean holds a non-finite"));
        let mut bad = t.clone();
        bad.remove("std");
        assert!(LatentBank::from_tensors(&bad, 2, 2)
            .unwrap_err()
            .to_string()
            .contains("tensor std is missing"));
        let mut bad = t;
        bad.insert("extra".into(), HostTensor::new(vec![1], vec![0.0]));
        assert!(LatentBank::from_tensors(&bad, 2, 2)
            .unwrap_err()
            .to_string()
            .contains("tensor extra"));
    }

    #[test]
    fn stratified_entries_take_one_stratum_each() {
        let bank = LatentBank::from_encoder_output(&[0.0; 2 * 2 * 10], 2);
        let entries = |offset: f64, place: f64| -> Vec<usize> {
            (0..5).map(|d| bank.stratified_entry(d, 5, offset, place)).collect()
        };
        assert_eq!(entries(0.0, 0.0), vec![0, 2, 4, 6, 8]);
        assert_eq!(entries(0.0, 0.99), vec![1, 3, 5, 7, 9]);
        // the offset turns the strata round the bank
        assert_eq!(entries(0.5, 0.0), vec![5, 7, 9, 1, 3]);
        assert_eq!(bank.stratified_entry(0, 1, 0.0, 0.999_999), 9, "never past the last entry");
    }

    #[test]
    fn bank_rows_are_evenly_spaced_and_capped() {
        let train: Vec<usize> = (100..110).collect();
        assert_eq!(bank_rows(&train, 20), train);
        assert_eq!(bank_rows(&train, 5), vec![100, 102, 104, 106, 108]);
        assert_eq!(bank_rows(&train, 3), vec![100, 103, 106]);
        assert!(bank_rows(&[], 3).is_empty());
    }
}
