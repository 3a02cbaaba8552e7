//! Which of a request's grasps are published, and in what order: best first by score, a
//! `min_score` floor, and the approach cone.
//!
//! Functions here return indices into the caller's grasps, so each grasp keeps its own
//! `sample_index` (the draw it came from) and a replay is unchanged by ranking.

use nalgebra::{Unit, Vector3};

use crate::layout::NUM_JOINTS;

use super::hand_shape::{joint_vectors, palm_centre};
use super::QualityError;

/// Indices of `scores` best first. Stable: equal scores keep the draw order.
pub fn best_first(scores: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order
}

/// The grasps to publish, as indices into them: with `rank`, best first (else in draw order),
/// without those scoring below `min_score`. `scores` is `None` for a model without calibration:
/// then the draw order is kept and a positive `min_score` is an error, as no grasp has a score
/// to compare with it.
pub fn select(
    scores: Option<&[f64]>,
    rank: bool,
    min_score: f64,
    count: usize,
) -> Result<Vec<usize>, QualityError> {
    if !(0.0..=1.0).contains(&min_score) {
        return Err(QualityError::BadParameter {
            name: "min_score",
            value: min_score.to_string(),
            expected: "a score between 0 and 1",
        });
    }
    match scores {
        None if min_score > 0.0 => Err(QualityError::NoCalibration(min_score)),
        None => Ok((0..count).collect()),
        Some(s) => {
            let order = if rank { best_first(s) } else { (0..s.len()).collect() };
            Ok(order.into_iter().filter(|&i| s[i] >= min_score).collect())
        }
    }
}

/// The approach of a hand: the unit vector from its wrist to its palm centre (the mean of the
/// wrist and the four finger knuckles); `None` for a hand whose palm centre is its wrist.
pub fn approach(joints: &[[f32; 3]; NUM_JOINTS]) -> Option<Unit<Vector3<f64>>> {
    let j = joint_vectors(joints);
    Unit::try_new(palm_centre(&j) - j[0], 1e-9)
}

/// A cone of allowed approaches: a unit direction and a half-angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachCone {
    pub direction: Unit<Vector3<f64>>,
    pub max_angle_deg: f64,
}

impl ApproachCone {
    /// The cone of `direction` (any length, normalised here; zero means no constraint: `None`)
    /// and `max_angle_deg` in (0, 180].
    pub fn new(
        direction: [f64; 3],
        max_angle_deg: f64,
    ) -> Result<Option<ApproachCone>, QualityError> {
        let v = Vector3::from(direction);
        if v.iter().any(|c| !c.is_finite()) {
            return Err(QualityError::BadParameter {
                name: "approach_direction",
                value: format!("{direction:?}"),
                expected: "finite components",
            });
        }
        if v.norm() == 0.0 {
            return Ok(None);
        }
        if !(max_angle_deg > 0.0 && max_angle_deg <= 180.0) {
            return Err(QualityError::BadParameter {
                name: "approach_max_angle",
                value: max_angle_deg.to_string(),
                expected: "an angle in (0, 180] degrees",
            });
        }
        Ok(Some(ApproachCone { direction: Unit::new_normalize(v), max_angle_deg }))
    }

    /// Whether a hand's [`approach`] lies within the cone (a hand without one does not).
    pub fn contains(&self, joints: &[[f32; 3]; NUM_JOINTS]) -> bool {
        approach(joints).is_some_and(|a| {
            a.dot(&self.direction).clamp(-1.0, 1.0).acos().to_degrees() <= self.max_angle_deg
        })
    }
}

/// What the cone kept of a request's draws.
#[derive(Debug, Clone, PartialEq)]
pub struct ConeSelection {
    /// Up to `count` draws inside the cone, best first (in draw order without scores).
    pub chosen: Vec<usize>,
    /// How many of the draws were inside the cone (when fewer than `count`, the answer is short).
    pub inside: usize,
}

/// Of (oversampled) draws, those whose approach lies in `cone`, best first by `scores` (draw order
/// when `None`), at most `count` of them.
pub fn select_in_cone(
    draws: &[[[f32; 3]; NUM_JOINTS]],
    scores: Option<&[f64]>,
    cone: &ApproachCone,
    count: usize,
) -> ConeSelection {
    let order = match scores {
        Some(s) => best_first(s),
        None => (0..draws.len()).collect(),
    };
    let inside: Vec<usize> = order.into_iter().filter(|&i| cone.contains(&draws[i])).collect();
    ConeSelection { inside: inside.len(), chosen: inside.into_iter().take(count).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranking_is_best_first_and_stable_and_the_floor_drops_low_scores() {
        let scores = [0.2, 0.9, 0.5, 0.9, 0.1];
        assert_eq!(best_first(&scores), vec![1, 3, 2, 0, 4], "ties keep the draw order");
        assert_eq!(select(Some(&scores), true, 0.3, 5).unwrap(), vec![1, 3, 2]);
        assert_eq!(
            select(Some(&scores), false, 0.3, 5).unwrap(),
            vec![1, 2, 3],
            "rank off: draw order"
        );
        assert_eq!(select(Some(&scores), true, 0.0, 5).unwrap().len(), 5);
        // without a calibration: draw order, and no floor to apply
        assert_eq!(select(None, true, 0.0, 3).unwrap(), vec![0, 1, 2]);
        assert_eq!(select(None, true, 0.5, 3), Err(QualityError::NoCalibration(0.5)));
        assert!(select(Some(&scores), true, 1.5, 5).is_err());
    }

    /// A hand whose palm centre lies `direction` from its wrist.
    fn hand_approaching(direction: [f32; 3]) -> [[f32; 3]; NUM_JOINTS] {
        let mut j = [[0.0f32; 3]; NUM_JOINTS];
        for k in [1, 4, 7, 10] {
            j[k] = direction.map(|d| 1.25 * d * 0.08);
        }
        j
    }

    #[test]
    fn the_cone_keeps_approaches_within_its_angle_best_first() {
        let cone = ApproachCone::new([0.0, 0.0, -2.0], 45.0).unwrap().unwrap();
        let (c30, s30) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
        let (c60, s60) = (60f32.to_radians().cos(), 60f32.to_radians().sin());
        let draws = [
            hand_approaching([s60, 0.0, -c60]),
            hand_approaching([0.0, s30, -c30]),
            hand_approaching([0.0, 0.0, 1.0]),
            hand_approaching([0.0, 0.0, -1.0]),
        ];
        assert!(
            !cone.contains(&draws[0])
                && cone.contains(&draws[1])
                && !cone.contains(&draws[2])
                && cone.contains(&draws[3])
        );
        let s = select_in_cone(&draws, Some(&[0.9, 0.2, 1.0, 0.7]), &cone, 4);
        assert_eq!(s, ConeSelection { chosen: vec![3, 1], inside: 2 });
        assert_eq!(
            select_in_cone(&draws, None, &cone, 1),
            ConeSelection { chosen: vec![1], inside: 2 }
        );
        // zero direction: no constraint; bad angles refused
        assert_eq!(ApproachCone::new([0.0; 3], 45.0).unwrap(), None);
        assert!(
            ApproachCone::new([0.0, 0.0, 1.0], 0.0).is_err()
                && ApproachCone::new([f64::NAN, 0.0, 1.0], 30.0).is_err()
        );
        // a degenerate hand (palm centre on the wrist) has no approach
        assert!(approach(&[[0.0; 3]; NUM_JOINTS]).is_none());
    }
}
