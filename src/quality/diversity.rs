//! Diversity of a set of grasps as GraspTTA's evaluation measures it (and papers after it report,
//! GrabNet's grasps among them): the grasps' 63 joint coordinates are clustered by k-means into 20
//! clusters; the diversity is the entropy (natural logarithm) of the cluster sizes, at most
//! ln 20 = 3.0, with the mean distance of a grasp to its cluster's centre as the "cluster size".
//! Higher is more diverse on both. GraspTTA whitens the coordinates first (each divided by its
//! standard deviation over the set); we do not, so that the cluster size is in metres and the
//! generated and ground-truth grasps of the same frames are measured on one scale (whitened, a set
//! of nearly equal hands looks as spread as any other). The k-means is seeded (k-means++ starts,
//! then Lloyd iterations), so the same grasps and seed give the same figures.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Clusters of the field's diversity measure.
pub const DIVERSITY_CLUSTERS: usize = 20;
const MAX_ITERATIONS: usize = 100;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Diversity {
    /// Entropy (nats) of the cluster sizes.
    pub entropy: f64,
    /// Mean distance (m) of a grasp's 63 coordinates to its cluster's centre.
    pub cluster_size: f64,
}

/// Diversity of `rows` (each a grasp's coordinates, all of one length), clustered into
/// [`DIVERSITY_CLUSTERS`] (or fewer, with fewer grasps).
pub fn diversity(rows: &[Vec<f64>], seed: u64) -> Diversity {
    if rows.is_empty() {
        return Diversity::default();
    }
    let (assignment, centres) = k_means(rows, DIVERSITY_CLUSTERS.min(rows.len()), seed);
    let mut sizes = vec![0usize; centres.len()];
    assignment.iter().for_each(|&c| sizes[c] += 1);
    let n = rows.len() as f64;
    let entropy =
        sizes.iter().filter(|&&s| s > 0).map(|&s| -(s as f64 / n) * (s as f64 / n).ln()).sum();
    let cluster_size = rows
        .iter()
        .zip(&assignment)
        .map(|(r, &c)| squared_distance(r, &centres[c]).sqrt())
        .sum::<f64>()
        / n;
    Diversity { entropy, cluster_size }
}

fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

fn nearest(row: &[f64], centres: &[Vec<f64>]) -> usize {
    (0..centres.len())
        .min_by(|&a, &b| {
            squared_distance(row, &centres[a]).total_cmp(&squared_distance(row, &centres[b]))
        })
        .expect("at least one centre")
}

/// Lloyd's k-means from k-means++ starts: each row's cluster and the centres.
pub fn k_means(rows: &[Vec<f64>], k: usize, seed: u64) -> (Vec<usize>, Vec<Vec<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres = vec![rows[rng.gen_range(0..rows.len())].clone()];
    let mut d2: Vec<f64> = rows.iter().map(|r| squared_distance(r, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        // all rows on the centres already: the remaining centres would be duplicates
        if total == 0.0 {
            break;
        }
        let mut pick = rng.gen::<f64>() * total;
        let next = d2.iter().position(|&d| {
            pick -= d;
            pick < 0.0
        });
        let next = next.unwrap_or(rows.len() - 1);
        centres.push(rows[next].clone());
        for (d, r) in d2.iter_mut().zip(rows) {
            *d = d.min(squared_distance(r, centres.last().expect("just pushed")));
        }
    }
    let mut assignment: Vec<usize> = rows.iter().map(|r| nearest(r, &centres)).collect();
    for _ in 0..MAX_ITERATIONS {
        let dim = rows[0].len();
        let mut sums = vec![vec![0.0; dim]; centres.len()];
        let mut counts = vec![0usize; centres.len()];
        for (r, &c) in rows.iter().zip(&assignment) {
            counts[c] += 1;
            sums[c].iter_mut().zip(r).for_each(|(s, v)| *s += v);
        }
        for (c, (sum, count)) in sums.into_iter().zip(&counts).enumerate() {
            // an emptied cluster keeps its centre
            if *count > 0 {
                centres[c] = sum.into_iter().map(|s| s / *count as f64).collect();
            }
        }
        let next: Vec<usize> = rows.iter().map(|r| nearest(r, &centres)).collect();
        if next == assignment {
            break;
        }
        assignment = next;
    }
    (assignment, centres)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diversity_grows_with_the_ways_of_holding_and_repeats_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let around = |rng: &mut ChaCha8Rng, centre: f64| {
            vec![centre + rng.gen_range(-0.01..0.01), -centre + rng.gen_range(-0.01..0.01)]
        };
        // one tight way of holding, 400 times; then 20 distinct ways, 20 grasps each
        let one: Vec<Vec<f64>> = (0..400).map(|_| around(&mut rng, 0.0)).collect();
        let many: Vec<Vec<f64>> = (0..400).map(|i| around(&mut rng, (i % 20) as f64)).collect();
        let (d1, d20) = (diversity(&one, 0), diversity(&many, 0));
        assert!(
            (d20.entropy - 20f64.ln()).abs() < 0.05,
            "20 equal clusters: ln 20, got {}",
            d20.entropy
        );
        assert!(d20.cluster_size < 0.01, "clusters 2 cm wide: {}", d20.cluster_size);
        // one way of holding cut into 20 cells: nearly as entropic, but tight cells
        assert!(d1.entropy > 2.5 && d1.cluster_size < d20.cluster_size, "{d1:?} {d20:?}");
        assert_eq!(diversity(&many, 0), d20);
        // fewer grasps than clusters: each its own
        let three = diversity(&many[..3], 0);
        assert!((three.entropy - 3f64.ln()).abs() < 1e-12 && three.cluster_size == 0.0);
    }
}
