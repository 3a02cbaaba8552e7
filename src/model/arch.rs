//! Architecture descriptions: every CVAE of the dissertation is one configurable MLP pair.
//!
//! Tensor names follow PyTorch's `nn.Sequential` indexing (`encoder.N.weight`), so the author's
//! checkpoints load without renaming and our own files read like theirs.

use serde::{Deserialize, Serialize};

use crate::layout::{condition, hand};

/// One MLP pair: the encoder maps the hand (and, for most variants, the condition) to mean and
/// log-variance; the decoder maps latent | condition back to the hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArchSpec {
    /// Name of the variant (`cvae_02_3`, ...), or `custom`.
    pub name: String,
    pub hand_dim: usize,
    pub condition_dim: usize,
    pub latent_dim: usize,
    pub encoder_hidden: Vec<usize>,
    pub decoder_hidden: Vec<usize>,
    /// Whether the encoder input is hand | condition (true) or the hand alone (cvae_02_3).
    pub encoder_sees_condition: bool,
    /// cvae_03: each hidden Linear is followed by BatchNorm1d, ReLU and Dropout.
    pub batch_norm: bool,
    pub dropout: f32,
}

/// The names accepted by `--arch`, default first.
pub const ARCH_NAMES: [&str; 6] =
    ["cvae_02_3", "cvae_01", "cvae_02", "cvae_03", "cvae_02_1", "cvae_02_2"];
pub const DEFAULT_ARCH: &str = "cvae_02_3";

impl ArchSpec {
    /// The dissertation's variant of this name with the given latent size.
    pub fn named(name: &str, latent_dim: usize) -> Option<ArchSpec> {
        let (enc, dec, sees, bn): (&[usize], &[usize], bool, bool) = match name {
            "cvae_01" => (&[256], &[256], true, false),
            "cvae_02" => (&[512, 256], &[256, 512], true, false),
            "cvae_03" => (&[512, 256], &[256, 512], true, true),
            "cvae_02_1" => (&[1024, 512, 256], &[256, 512, 1024], true, false),
            "cvae_02_2" => (&[1024, 512, 256, 128], &[128, 256, 512, 1024], true, false),
            "cvae_02_3" => (&[1024, 512, 256, 128], &[128, 256, 512, 1024], false, false),
            _ => return None,
        };
        Some(ArchSpec {
            name: name.to_string(),
            hand_dim: hand::DIM,
            condition_dim: condition::DIM,
            latent_dim,
            encoder_hidden: enc.to_vec(),
            decoder_hidden: dec.to_vec(),
            encoder_sees_condition: sees,
            batch_norm: bn,
            dropout: if bn { 0.5 } else { 0.0 },
        })
    }

    pub fn encoder_input_dim(&self) -> usize {
        self.hand_dim + if self.encoder_sees_condition { self.condition_dim } else { 0 }
    }

    pub fn decoder_input_dim(&self) -> usize {
        self.latent_dim + self.condition_dim
    }

    /// (in, out) of each Linear layer of the encoder, input to output.
    pub fn encoder_linears(&self) -> Vec<(usize, usize)> {
        chain(self.encoder_input_dim(), &self.encoder_hidden, 2 * self.latent_dim)
    }

    /// (in, out) of each Linear layer of the decoder, input to output.
    pub fn decoder_linears(&self) -> Vec<(usize, usize)> {
        chain(self.decoder_input_dim(), &self.decoder_hidden, self.hand_dim)
    }

    /// Number of `nn.Sequential` slots one hidden layer takes: Linear, ReLU (+ BatchNorm, Dropout).
    pub fn slots_per_hidden_layer(&self) -> usize {
        if self.batch_norm {
            4
        } else {
            2
        }
    }

    /// `nn.Sequential` index of the k-th Linear layer of either network.
    pub fn linear_index(&self, k: usize) -> usize {
        k * self.slots_per_hidden_layer()
    }

    /// `nn.Sequential` index of the BatchNorm after the k-th hidden Linear (cvae_03 only).
    pub fn batch_norm_index(&self, k: usize) -> Option<usize> {
        self.batch_norm.then(|| k * self.slots_per_hidden_layer() + 1)
    }
}

fn chain(input: usize, hidden: &[usize], output: usize) -> Vec<(usize, usize)> {
    let mut dims = vec![input];
    dims.extend_from_slice(hidden);
    dims.push(output);
    dims.windows(2).map(|w| (w[0], w[1])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_named_arch_has_the_dissertation_shapes() {
        for name in ARCH_NAMES {
            let a = ArchSpec::named(name, 64).unwrap();
            let enc = a.encoder_linears();
            let dec = a.decoder_linears();
            assert_eq!(enc.first().unwrap().0, if name == "cvae_02_3" { 114 } else { 144 });
            assert_eq!(enc.last().unwrap().1, 128);
            assert_eq!(dec.first().unwrap().0, 94);
            assert_eq!(dec.last().unwrap().1, 114);
            for w in enc.windows(2).chain(dec.windows(2)) {
                assert_eq!(w[0].1, w[1].0, "{name}: layers do not chain");
            }
        }
        assert!(ArchSpec::named("cvae_99", 64).is_none());
    }

    #[test]
    fn sequential_indices_match_pytorch() {
        let plain = ArchSpec::named("cvae_02", 64).unwrap();
        assert_eq!((0..3).map(|k| plain.linear_index(k)).collect::<Vec<_>>(), vec![0, 2, 4]);
        let bn = ArchSpec::named("cvae_03", 64).unwrap();
        assert_eq!((0..3).map(|k| bn.linear_index(k)).collect::<Vec<_>>(), vec![0, 4, 8]);
        assert_eq!(bn.batch_norm_index(1), Some(5));
    }
}
