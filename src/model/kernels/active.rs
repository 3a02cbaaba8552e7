//! Which inputs of a layer a kernel sums over for each row: those that are not zero in it.

use super::packing::LayerIo;
use super::Isa;

/// Inputs per non-zero mask, and per block of the kernels that sum over a block at a time: one
/// panel of the layer before, so a block's inputs are contiguous in every [`Strides`] layout.
///
/// [`Strides`]: super::packing::Strides
pub(super) const BLOCK: usize = super::PANEL;

/// For each row of a layer's input, the inputs that are not zero in it, in increasing order.
///
/// An input that is zero in a row adds nothing to any of its sums, so the kernels skip it and never
/// load its weights: at small batch, loading weights is most of a decode's time. A row sums the
/// remaining inputs in the same order, so its results are the dense loop's bit for bit (weights
/// are finite, checked at load, so 0 x w is 0).
#[derive(Default)]
pub(super) struct ActiveInputs {
    inputs: usize,
    /// Blocks of [`BLOCK`] inputs in a row.
    blocks: usize,
    /// Row `r`'s inputs are `indices[ends[r - 1]..ends[r]]`, or all of them where `dense[r]`
    /// (written only when `fill` is asked for lists).
    indices: Vec<u32>,
    ends: Vec<usize>,
    dense: Vec<bool>,
    /// Row `r`'s non-zero inputs among `64 b .. 64 (b + 1)`: bits of `masks[r * blocks + b]`.
    masks: Vec<u64>,
}

/// The inputs a micro-kernel sums over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Inputs<'a> {
    /// `0..n`.
    All(usize),
    /// These, in increasing order.
    Listed(&'a [u32]),
}

impl<'a> Inputs<'a> {
    /// The inputs in turn. The kernels' hot loops match on the variant instead, so that the loop
    /// over all inputs is the plain counted loop.
    pub(super) fn iter(self) -> impl Iterator<Item = usize> + 'a {
        let (all, listed) = match self {
            Inputs::All(n) => (n, &[][..]),
            Inputs::Listed(list) => (0, list),
        };
        (0..all).chain(listed.iter().map(|&k| k as usize))
    }
}

impl ActiveInputs {
    /// Finds each row's non-zero inputs (masks, and lists where `lists`).
    ///
    /// # Safety
    /// `io.a` must be readable for `io.rows` rows of `inputs` values; `isa` must be
    /// supported by this CPU.
    pub(super) unsafe fn fill(&mut self, isa: Isa, io: &LayerIo, inputs: usize, lists: bool) {
        let needed = io.rows * inputs;
        if lists && self.indices.len() < needed {
            self.indices.resize(needed, 0);
        }
        self.inputs = inputs;
        self.blocks = inputs.div_ceil(BLOCK);
        self.ends.clear();
        self.dense.clear();
        self.masks.clear();
        let mut n = 0;
        for r in 0..io.rows {
            let row_masks = self.masks.len();
            for base in (0..inputs).step_by(BLOCK) {
                self.masks.push(nonzero_mask(isa, io.input(r, base), BLOCK.min(inputs - base)));
            }
            let active: usize =
                self.masks[row_masks..].iter().map(|m| m.count_ones() as usize).sum();
            // Most inputs active: the plain loop over all of them costs less than the indirection
            // saves; no list is written.
            let dense = 4 * active >= 3 * inputs;
            if lists && !dense {
                for (chunk, &mask) in self.masks[row_masks..].iter().enumerate() {
                    for bit in MaskBits(mask) {
                        self.indices[n] = (BLOCK * chunk + bit) as u32;
                        n += 1;
                    }
                }
            }
            self.ends.push(n);
            self.dense.push(dense);
        }
    }

    /// What row `r` sums over: its active inputs, or all of them where at least three quarters are
    /// active.
    pub(super) fn row(&self, r: usize) -> Inputs<'_> {
        if self.dense[r] {
            return Inputs::All(self.inputs);
        }
        let start = if r == 0 { 0 } else { self.ends[r - 1] };
        Inputs::Listed(&self.indices[start..self.ends[r]])
    }

    /// Row `r`'s non-zero inputs among `64 b .. 64 (b + 1)` as the bits of a mask, or None where
    /// it sums over all of them.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))] // read by the x86 kernels
    pub(super) fn block_mask(&self, r: usize, b: usize) -> Option<u64> {
        (!self.dense[r]).then(|| self.masks[r * self.blocks + b])
    }

    /// Whether every row sums over all inputs (no row has enough zeros).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))] // read by the x86 kernels
    pub(super) fn all_dense(&self) -> bool {
        self.dense.iter().all(|&d| d)
    }
}

/// The set bits of a mask, lowest first: two ALU operations per input, no list in memory.
pub(super) struct MaskBits(pub(super) u64);

impl Iterator for MaskBits {
    type Item = usize;

    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let bit = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(bit)
    }
}

/// Bit `i` set where `x[i]` is not zero (NaN included), for `i < width <= 64`.
///
/// # Safety
/// `x` must be readable for `width` floats; `isa` must be supported by this CPU.
pub(super) unsafe fn nonzero_mask(isa: Isa, x: *const f32, width: usize) -> u64 {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => super::avx512::nonzero_mask(x, width),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => super::avx2::nonzero_mask(x, width),
        _ => {
            let values = std::slice::from_raw_parts(x, width);
            values.iter().enumerate().fold(0, |mask, (i, &v)| mask | (u64::from(v != 0.0) << i))
        }
    }
}
