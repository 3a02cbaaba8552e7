//! Train/validation/test splits, recorded in the model so `eval` scores the part training never saw.
//!
//! `sequences` (default) holds out whole video sequences, 60/20/20 of them, spread over the objects
//! so that every held-out sequence shows an object the model has seen in other sequences: the error
//! then says how the model does on a new scene, which neighbouring frames of one video cannot.
//! `frames` is the dissertation's random 60/20/20 of frames.

use std::collections::{BTreeMap, BTreeSet};

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SplitKind {
    Sequences,
    Frames,
}

/// Which part of a split to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SplitPart {
    Train,
    Val,
    Test,
    /// Every frame of the data file, whatever the split (for a set the model never saw).
    All,
}

/// Row indices of each part.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Split {
    pub train: Vec<usize>,
    pub val: Vec<usize>,
    pub test: Vec<usize>,
}

impl Split {
    pub fn part(&self, part: SplitPart, total: usize) -> Vec<usize> {
        match part {
            SplitPart::Train => self.train.clone(),
            SplitPart::Val => self.val.clone(),
            SplitPart::Test => self.test.clone(),
            SplitPart::All => (0..total).collect(),
        }
    }
}

/// What config.json records of a split: enough to rebuild it on the same data file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitRecord {
    pub kind: SplitKind,
    pub seed: u64,
    /// Frames in the data file the split was made on (a frames split is only valid on that file).
    pub frames: usize,
    /// Sequences of each part (sequences split only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub train_sequences: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub val_sequences: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub test_sequences: Vec<String>,
}

/// A recorded split that does not fit the data file it is rebuilt on.
#[derive(Debug, thiserror::Error)]
pub enum SplitError {
    #[error("the model's frames split was made on {recorded} frames, this data file has {found}: evaluate with --split all on another file")]
    OtherFile { recorded: usize, found: usize },
}

/// The dissertation's split seed.
pub const DEFAULT_SPLIT_SEED: u64 = 42;

/// Makes a split of frames given the sequence and object of each.
pub fn make_split(
    kind: SplitKind,
    seed: u64,
    sequences: &[&str],
    objects: &[&str],
) -> (Split, SplitRecord) {
    let n = sequences.len();
    let mut record = SplitRecord {
        kind,
        seed,
        frames: n,
        train_sequences: vec![],
        val_sequences: vec![],
        test_sequences: vec![],
    };
    match kind {
        SplitKind::Frames => (frames_split(n, seed), record),
        SplitKind::Sequences => {
            let (train, val, test) = sequence_parts(seed, sequences, objects);
            record.train_sequences = train;
            record.val_sequences = val;
            record.test_sequences = test;
            let split = rebuild(&record, sequences).expect("a fresh record always rebuilds");
            (split, record)
        }
    }
}

/// Rebuilds a recorded split on a data file, checking it is the one the split was made on.
pub fn rebuild(record: &SplitRecord, sequences: &[&str]) -> Result<Split, SplitError> {
    match record.kind {
        SplitKind::Frames => {
            if record.frames != sequences.len() {
                return Err(SplitError::OtherFile {
                    recorded: record.frames,
                    found: sequences.len(),
                });
            }
            Ok(frames_split(record.frames, record.seed))
        }
        SplitKind::Sequences => {
            fn member(list: &[String]) -> BTreeSet<&str> {
                list.iter().map(String::as_str).collect()
            }
            let (tr, va, te) = (
                member(&record.train_sequences),
                member(&record.val_sequences),
                member(&record.test_sequences),
            );
            let mut split = Split::default();
            for (i, s) in sequences.iter().enumerate() {
                if te.contains(s) {
                    split.test.push(i);
                } else if va.contains(s) {
                    split.val.push(i);
                } else if tr.contains(s) {
                    split.train.push(i);
                }
            }
            Ok(split)
        }
    }
}

/// A random 60/20/20 of frames: the first fifth of a seeded permutation is the test part, the
/// second the validation part (as the dissertation's pipeline).
fn frames_split(n: usize, seed: u64) -> Split {
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let fifth = n / 5;
    let mut split = Split {
        test: perm[..fifth].to_vec(),
        val: perm[fifth..2 * fifth].to_vec(),
        train: perm[2 * fifth..].to_vec(),
    };
    for part in [&mut split.train, &mut split.val, &mut split.test] {
        part.sort_unstable();
    }
    split
}

/// Share of all sequences in each held-out part (test, validation): 60/20/20 of sequences.
const HELD_OUT_SHARE: f64 = 0.2;

/// Sequences per part: 60/20/20 of all sequences (a fifth of them, rounded, in each held-out part),
/// spread over the objects in proportion to their sequences, and never an object's last
/// sequence, so that every held-out sequence shows an object that training has seen. With 4
/// sequences of each of 10 objects that is 24/8/8: 8 objects give one sequence to test, 8 one to
/// validation (a split within each object would round to 2/1/1, 20/10/10). If no object can spare
/// a sequence (a tiny set), the split falls back to 60/20/20 over all sequences.
fn sequence_parts(
    seed: u64,
    sequences: &[&str],
    objects: &[&str],
) -> (Vec<String>, Vec<String>, Vec<String>) {
    let mut by_object: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for (s, o) in sequences.iter().zip(objects) {
        by_object.entry(o).or_default().insert(s);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut per_object: Vec<Vec<&str>> =
        by_object.values().map(|seqs| seqs.iter().copied().collect()).collect();
    per_object.iter_mut().for_each(|seqs| seqs.shuffle(&mut rng));
    let sizes: Vec<usize> = per_object.iter().map(Vec::len).collect();
    let wanted = (sizes.iter().sum::<usize>() as f64 * HELD_OUT_SHARE).round() as usize;
    let n_test = held_out_counts(&sizes, &vec![0; sizes.len()], wanted, &mut rng);
    let n_val = held_out_counts(&sizes, &n_test, wanted, &mut rng);
    let (mut train, mut val, mut test) = (vec![], vec![], vec![]);
    for ((seqs, &t), &v) in per_object.iter().zip(&n_test).zip(&n_val) {
        test.extend(seqs[..t].iter().map(|s| s.to_string()));
        val.extend(seqs[t..t + v].iter().map(|s| s.to_string()));
        train.extend(seqs[t + v..].iter().map(|s| s.to_string()));
    }
    if test.is_empty() {
        let mut all: Vec<String> = by_object.values().flatten().map(|s| s.to_string()).collect();
        all.shuffle(&mut rng);
        let fifth = (all.len() / 5).max(usize::from(all.len() >= 2));
        test = all[..fifth].to_vec();
        val = all[fifth..(2 * fifth).min(all.len())].to_vec();
        train = all[(2 * fifth).min(all.len())..].to_vec();
    }
    for part in [&mut train, &mut val, &mut test] {
        part.sort();
    }
    (train, val, test)
}

/// How many sequences each object gives to a held-out part of `wanted` sequences, given the
/// sequences `sizes` of each object and those it has already `held` out: the whole part of each
/// object's share (HELD_OUT_SHARE of its sequences), then one more each in order of the largest
/// remainder, ties in a seeded random order, never taking an object's last training sequence.
fn held_out_counts(
    sizes: &[usize],
    held: &[usize],
    wanted: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let spare = |o: usize| sizes[o].saturating_sub(1 + held[o]);
    let share = |o: usize| sizes[o] as f64 * HELD_OUT_SHARE;
    let mut counts: Vec<usize> =
        (0..sizes.len()).map(|o| (share(o).floor() as usize).min(spare(o))).collect();
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.shuffle(rng);
    order.sort_by(|&a, &b| (share(b) - counts[b] as f64).total_cmp(&(share(a) - counts[a] as f64)));
    let mut left = wanted.saturating_sub(counts.iter().sum());
    while left > 0 {
        let before = left;
        for &o in &order {
            if left > 0 && counts[o] < spare(o) {
                counts[o] += 1;
                left -= 1;
            }
        }
        if left == before {
            break; // no object can spare another sequence
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(objects: usize, seqs_per_object: usize, frames: usize) -> (Vec<String>, Vec<String>) {
        let mut s = vec![];
        let mut o = vec![];
        for obj in 0..objects {
            for seq in 0..seqs_per_object {
                for _ in 0..frames {
                    s.push(format!("S{obj}_{seq}"));
                    o.push(format!("obj{obj}"));
                }
            }
        }
        (s, o)
    }

    fn refs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }

    #[test]
    fn sequence_split_holds_out_whole_sequences_of_every_object() {
        let (s, o) = frames(10, 4, 20);
        let (split, record) = make_split(SplitKind::Sequences, 42, &refs(&s), &refs(&o));
        assert_eq!(split.train.len() + split.val.len() + split.test.len(), s.len());
        let seqs_of = |rows: &[usize]| rows.iter().map(|&i| s[i].clone()).collect::<BTreeSet<_>>();
        assert!(seqs_of(&split.train).is_disjoint(&seqs_of(&split.test)));
        assert!(seqs_of(&split.val).is_disjoint(&seqs_of(&split.test)));
        // 60/20/20 of the 40 sequences, no object giving more than one to a held-out part
        assert_eq!(
            (record.train_sequences.len(), record.val_sequences.len(), record.test_sequences.len()),
            (24, 8, 8)
        );
        let objs_of = |rows: &[usize]| rows.iter().map(|&i| o[i].clone()).collect::<BTreeSet<_>>();
        assert_eq!(objs_of(&split.test).len(), 8);
        assert_eq!(objs_of(&split.val).len(), 8);
        // every held-out object also appears in training
        assert!(objs_of(&split.test).is_subset(&objs_of(&split.train)));
        assert!(objs_of(&split.val).is_subset(&objs_of(&split.train)));
        assert_eq!(rebuild(&record, &refs(&s)).unwrap(), split);
        // seeded: the same seed gives the same split, another seed another
        assert_eq!(make_split(SplitKind::Sequences, 42, &refs(&s), &refs(&o)).1, record);
        assert_ne!(make_split(SplitKind::Sequences, 7, &refs(&s), &refs(&o)).1, record);
    }

    #[test]
    fn held_out_sequences_follow_the_objects_sizes_and_spare_their_last() {
        // HO-3D-like: objects with 11, 5, 3, 2 and 1 sequences (22 in all: 4 held out per part)
        let sizes = [11, 5, 3, 2, 1];
        let mut s = vec![];
        let mut o = vec![];
        for (obj, &n) in sizes.iter().enumerate() {
            for seq in 0..n {
                s.push(format!("S{obj}_{seq}"));
                o.push(format!("obj{obj}"));
            }
        }
        let (_, record) = make_split(SplitKind::Sequences, 42, &refs(&s), &refs(&o));
        assert_eq!(
            (record.train_sequences.len(), record.val_sequences.len(), record.test_sequences.len()),
            (14, 4, 4)
        );
        let count = |list: &[String], obj: usize| {
            list.iter().filter(|n| n.starts_with(&format!("S{obj}_"))).count()
        };
        // the largest object holds out its whole share (2.2 -> 2) in each part
        assert_eq!((count(&record.test_sequences, 0), count(&record.val_sequences, 0)), (2, 2));
        for obj in 0..sizes.len() {
            assert!(
                count(&record.train_sequences, obj) >= 1,
                "object {obj} kept no training sequence: {record:?}"
            );
        }
    }

    #[test]
    fn frame_split_is_60_20_20_and_seeded() {
        let (s, o) = frames(2, 2, 50);
        let (a, _) = make_split(SplitKind::Frames, 42, &refs(&s), &refs(&o));
        assert_eq!((a.train.len(), a.val.len(), a.test.len()), (120, 40, 40));
        let (b, _) = make_split(SplitKind::Frames, 42, &refs(&s), &refs(&o));
        assert_eq!(a, b);
        let (c, _) = make_split(SplitKind::Frames, 1, &refs(&s), &refs(&o));
        assert_ne!(a, c);
    }

    #[test]
    fn tiny_sets_still_get_a_test_part() {
        let (s, o) = frames(5, 1, 10);
        let (split, _) = make_split(SplitKind::Sequences, 42, &refs(&s), &refs(&o));
        assert!(!split.test.is_empty() && !split.train.is_empty());
    }

    #[test]
    fn a_frames_split_refuses_another_file() {
        let (s, o) = frames(2, 2, 10);
        let (_, record) = make_split(SplitKind::Frames, 42, &refs(&s), &refs(&o));
        assert!(rebuild(&record, &refs(&s[..30])).unwrap_err().to_string().contains("40 frames"));
    }
}
