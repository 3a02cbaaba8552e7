//! Per-group standard scalers, as the dissertation used them (one scikit-learn StandardScaler per
//! feature group), but fitted on the training split alone, so no statistic of the test set leaks
//! into training.

use serde::{Deserialize, Serialize};

use crate::layout::FeatureGroup;

/// Mean and standard deviation of each component of one feature group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupScaler {
    pub group: String,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// A scaler that does not fit the layout it is used with.
#[derive(Debug, thiserror::Error)]
pub enum ScalerError {
    #[error("{found} scaler groups, expected {expected}")]
    GroupCount { found: usize, expected: usize },
    #[error("scaler group {group} has {means} means and {stds} stds, expected {expected} with {len} each")]
    GroupLayout { group: String, means: usize, stds: usize, expected: String, len: usize },
    #[error("scaler group {group} holds a non-finite value {value}")]
    NonFinite { group: String, value: f32 },
    #[error("scaler group {group} has a non-positive std {value}")]
    NonPositiveStd { group: String, value: f32 },
}

/// Standard deviations below this are treated as 1 (a constant component), as scikit-learn does.
const MIN_STD: f64 = 1e-8;

impl GroupScaler {
    /// Fits a group on the rows of a row-major `[rows, width]` matrix whose indices are given.
    pub fn fit(group: &FeatureGroup, data: &[f32], width: usize, rows: &[usize]) -> GroupScaler {
        assert!(!rows.is_empty(), "cannot fit a scaler on no rows");
        let n = rows.len() as f64;
        let mut mean = vec![0f64; group.len];
        let mut sq = vec![0f64; group.len];
        for &r in rows {
            let row = &data[r * width + group.start..r * width + group.end()];
            for (k, &v) in row.iter().enumerate() {
                mean[k] += v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        for &r in rows {
            let row = &data[r * width + group.start..r * width + group.end()];
            for (k, &v) in row.iter().enumerate() {
                let d = v as f64 - mean[k];
                sq[k] += d * d;
            }
        }
        // population variance (ddof 0), as StandardScaler
        let std = sq
            .iter()
            .map(|s| (s / n).sqrt())
            .map(|s| if s < MIN_STD { 1.0 } else { s })
            .collect::<Vec<f64>>();
        GroupScaler {
            group: group.name.to_string(),
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std: std.into_iter().map(|s| s as f32).collect(),
        }
    }
}

/// The scalers of one vector layout (the hand's three groups, or the condition's three).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayoutScaler {
    pub groups: Vec<GroupScaler>,
}

impl LayoutScaler {
    /// Fits one scaler per group on the given rows of a row-major `[rows, width]` matrix.
    pub fn fit(
        groups: &[FeatureGroup],
        data: &[f32],
        width: usize,
        rows: &[usize],
    ) -> LayoutScaler {
        LayoutScaler {
            groups: groups.iter().map(|g| GroupScaler::fit(g, data, width, rows)).collect(),
        }
    }

    pub fn width(&self) -> usize {
        self.groups.iter().map(|g| g.mean.len()).sum()
    }

    fn mean_std(&self) -> impl Iterator<Item = (f32, f32)> + '_ {
        self.groups.iter().flat_map(|g| g.mean.iter().copied().zip(g.std.iter().copied()))
    }

    /// Standardises every row of a row-major matrix in place.
    pub fn standardise(&self, data: &mut [f32]) {
        let width = self.width();
        for row in data.chunks_exact_mut(width) {
            for (v, (m, s)) in row.iter_mut().zip(self.mean_std()) {
                *v = (*v - m) / s;
            }
        }
    }

    /// Maps standardised rows back to raw units in place.
    pub fn unstandardise(&self, data: &mut [f32]) {
        let width = self.width();
        for row in data.chunks_exact_mut(width) {
            for (v, (m, s)) in row.iter_mut().zip(self.mean_std()) {
                *v = *v * s + m;
            }
        }
    }

    /// Checks that the scaler matches a layout: same groups, in order, of the same widths.
    pub fn check_layout(&self, groups: &[FeatureGroup]) -> Result<(), ScalerError> {
        if self.groups.len() != groups.len() {
            return Err(ScalerError::GroupCount {
                found: self.groups.len(),
                expected: groups.len(),
            });
        }
        for (s, g) in self.groups.iter().zip(groups) {
            if s.group != g.name || s.mean.len() != g.len || s.std.len() != g.len {
                return Err(ScalerError::GroupLayout {
                    group: s.group.clone(),
                    means: s.mean.len(),
                    stds: s.std.len(),
                    expected: g.name.to_string(),
                    len: g.len,
                });
            }
            if let Some(&value) = s.std.iter().chain(&s.mean).find(|v| !v.is_finite()) {
                return Err(ScalerError::NonFinite { group: s.group.clone(), value });
            }
            if let Some(&value) = s.std.iter().find(|v| **v <= 0.0) {
                return Err(ScalerError::NonPositiveStd { group: s.group.clone(), value });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{condition, hand};

    fn matrix(rows: usize, width: usize) -> Vec<f32> {
        (0..rows * width)
            .map(|i| ((i * 7919 % 1000) as f32) * 0.01 - 3.0 + (i % width) as f32)
            .collect()
    }

    #[test]
    fn round_trip_restores_the_data() {
        let (rows, width) = (50, hand::DIM);
        let data = matrix(rows, width);
        let s = LayoutScaler::fit(&hand::GROUPS, &data, width, &(0..rows).collect::<Vec<_>>());
        let mut x = data.clone();
        s.standardise(&mut x);
        s.unstandardise(&mut x);
        let worst = data.iter().zip(&x).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-4, "round trip error {worst}");
    }

    #[test]
    fn fitted_rows_have_zero_mean_and_unit_variance() {
        let (rows, width) = (40, condition::DIM);
        let data = matrix(rows, width);
        let fit_rows: Vec<usize> = (0..30).collect();
        let s = LayoutScaler::fit(&condition::GROUPS, &data, width, &fit_rows);
        let mut x = data[..30 * width].to_vec();
        s.standardise(&mut x);
        for col in 0..width {
            let vals: Vec<f64> = x.iter().skip(col).step_by(width).map(|v| *v as f64).collect();
            let m = vals.iter().sum::<f64>() / vals.len() as f64;
            let v = vals.iter().map(|a| (a - m).powi(2)).sum::<f64>() / vals.len() as f64;
            assert!(m.abs() < 1e-4 && (v - 1.0).abs() < 1e-3, "column {col}: mean {m}, var {v}");
        }
        // the held-out rows did not take part in the fit
        let all =
            LayoutScaler::fit(&condition::GROUPS, &data, width, &(0..rows).collect::<Vec<_>>());
        assert_ne!(s, all);
    }

    #[test]
    fn constant_columns_get_unit_std() {
        let data = vec![2.5f32; 10 * condition::DIM];
        let s = LayoutScaler::fit(
            &condition::GROUPS,
            &data,
            condition::DIM,
            &(0..10).collect::<Vec<_>>(),
        );
        assert!(s.groups.iter().all(|g| g.std.iter().all(|&v| v == 1.0)));
        assert!(s.check_layout(&condition::GROUPS).is_ok());
        assert!(s.check_layout(&hand::GROUPS).is_err());
    }
}
