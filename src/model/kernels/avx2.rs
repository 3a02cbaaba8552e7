//! The AVX2 + FMA kernel (16 registers of 8 floats).
//!
//! Two ways through a layer, both summing every output as one FMA chain over its inputs in
//! increasing order, seeded with the bias, so that they agree bit for bit with each other and with
//! the AVX-512 tiles:
//! - dense inputs (no input zero in most rows: the first layer, whose input is latent | condition):
//!   tiles of 3 rows x 32 columns, 12 accumulators, each weight loaded once for 3 rows;
//! - inputs after a ReLU (about half of them zero): one row at a time over its non-zero inputs
//!   only (the bits of its mask for the block), a whole 64-column panel in 8 accumulators, the
//!   inputs taken [`BLOCK`] at a time so that the block's 16 KB of weights stays in the L1 cache
//!   while every row of the batch passes over it.
//!   At half the inputs zero this does half the FMAs of the dense tile; a row's weight loads are its
//!   FMAs' memory operands, which the two load ports of a Zen or Intel core sustain.

use super::active::{ActiveInputs, MaskBits, BLOCK};
use super::packing::{LayerIo, PackedLinear};
use super::PANEL;
use std::arch::x86_64::*;

/// Rows of a dense tile: 3 rows x 4 vectors = 12 accumulators of the 16 registers.
pub(super) const MR: usize = 3;
/// A dense tile covers half a panel: 4 vectors of 8.
const HALF: usize = PANEL / 2;
/// Vectors of 8 in a panel.
const PANEL_VECTORS: usize = PANEL / 8;

/// Computes panels `panels` of a layer; `active` holds each row's non-zero inputs.
///
/// # Safety
/// As `super::run_panels`; `active` was filled for `io`.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn panels(
    layer: &PackedLinear,
    io: LayerIo,
    panels: std::ops::Range<usize>,
    active: &ActiveInputs,
) {
    if active.all_dense() {
        dense_panels(layer, io, panels)
    } else {
        sparse_panels(layer, io, panels, active)
    }
}

/// Bit `i` set where `x[i]` is not zero (NaN included), for `i < width <= 64`, reading nothing past
/// `width`.
#[target_feature(enable = "avx2")]
pub unsafe fn nonzero_mask(x: *const f32, width: usize) -> u64 {
    let full_vectors = width / 8;
    let mut mask = 0u64;
    for v in 0..full_vectors {
        let nonzero =
            _mm256_cmp_ps::<_CMP_NEQ_UQ>(_mm256_loadu_ps(x.add(8 * v)), _mm256_setzero_ps());
        mask |= u64::from(_mm256_movemask_ps(nonzero) as u8) << (8 * v);
    }
    for i in 8 * full_vectors..width {
        mask |= u64::from(*x.add(i) != 0.0) << i;
    }
    mask
}

#[target_feature(enable = "avx2,fma")]
unsafe fn dense_panels(layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>) {
    let k = layer.inputs;
    let full_tiles = io.rows / MR;
    for p in panels {
        for half in 0..2 {
            let w = layer.weights.as_slice().as_ptr().add(p * k * PANEL + half * HALF);
            let bias = layer.bias.as_slice().as_ptr().add(p * PANEL + half * HALF);
            let columns = (p, half * HALF);
            for t in 0..full_tiles {
                tile::<MR>(&io, t * MR, columns, k, w, bias, layer.relu);
            }
            let r = full_tiles * MR;
            match io.rows - r {
                0 => {}
                1 => tile::<1>(&io, r, columns, k, w, bias, layer.relu),
                _ => tile::<2>(&io, r, columns, k, w, bias, layer.relu),
            }
        }
    }
}

#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn load_half_row(w: *const f32) -> [__m256; 4] {
    [
        _mm256_load_ps(w),
        _mm256_load_ps(w.add(8)),
        _mm256_load_ps(w.add(16)),
        _mm256_load_ps(w.add(24)),
    ]
}

/// Rows `r0 .. r0 + R` x half a panel (panel `columns.0`, from its column `columns.1`) over inputs
/// `0..k`, accumulators seeded with the bias.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile<const R: usize>(
    io: &LayerIo,
    r0: usize,
    columns: (usize, usize),
    k: usize,
    w: *const f32,
    bias: *const f32,
    relu: bool,
) {
    let rows: [*const f32; R] = std::array::from_fn(|r| io.input(r0 + r, 0));
    let mut acc = [load_half_row(bias); R];
    for kk in 0..k {
        let wk = load_half_row(w.add(kk * PANEL));
        let column = io.a_strides.offset(0, kk);
        for (row, acc_r) in rows.iter().zip(acc.iter_mut()) {
            let x = _mm256_set1_ps(*row.add(column));
            for v in 0..4 {
                acc_r[v] = _mm256_fmadd_ps(x, wk[v], acc_r[v]);
            }
        }
    }
    for (r, acc_r) in acc.into_iter().enumerate() {
        let c = io.output(r0 + r, columns.0).add(columns.1);
        for (v, &x) in acc_r.iter().enumerate() {
            let y = if relu { _mm256_max_ps(x, _mm256_setzero_ps()) } else { x };
            _mm256_store_ps(c.add(8 * v), y);
        }
    }
}

/// Panel by panel, block of inputs by block, row by row: each row's partial sums of a panel go
/// to its output between blocks and come back for the next (16 stores and loads per 64 inputs, a
/// few percent of the block's FMAs), and the ReLU is applied after the last block.
#[target_feature(enable = "avx2,fma")]
unsafe fn sparse_panels(
    layer: &PackedLinear,
    io: LayerIo,
    panels: std::ops::Range<usize>,
    active: &ActiveInputs,
) {
    let k = layer.inputs;
    let blocks = k.div_ceil(BLOCK);
    for p in panels {
        let w = layer.weights.as_slice().as_ptr().add(p * k * PANEL);
        let bias = layer.bias.as_slice().as_ptr().add(p * PANEL);
        for b in 0..blocks {
            let (first, last) = (b == 0, b + 1 == blocks);
            let (start, len) = (b * BLOCK, BLOCK.min(k - b * BLOCK));
            let w_block = w.add(start * PANEL);
            for r in 0..io.rows {
                // the block's inputs are contiguous: one panel of the layer before
                let (a, c) = (io.input(r, start), io.output(r, p));
                let mut acc = load_panel_row(if first { bias } else { c });
                match active.block_mask(r, b) {
                    None => row_over(a, 0..len, w_block, &mut acc),
                    Some(mask) => row_over(a, MaskBits(mask), w_block, &mut acc),
                }
                store_panel_row(acc, layer.relu && last, c);
            }
        }
    }
}

#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn load_panel_row(x: *const f32) -> [__m256; PANEL_VECTORS] {
    std::array::from_fn(|v| _mm256_load_ps(x.add(8 * v)))
}

#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn store_panel_row(acc: [__m256; PANEL_VECTORS], relu: bool, c: *mut f32) {
    for (v, &x) in acc.iter().enumerate() {
        let y = if relu { _mm256_max_ps(x, _mm256_setzero_ps()) } else { x };
        _mm256_store_ps(c.add(8 * v), y);
    }
}

/// One row's panel over the inputs `ks`: 8 independent FMA chains, enough to hide the FMA latency.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_over(
    a: *const f32,
    ks: impl Iterator<Item = usize>,
    w: *const f32,
    acc: &mut [__m256; PANEL_VECTORS],
) {
    for kk in ks {
        let (x, wk) = (_mm256_set1_ps(*a.add(kk)), w.add(kk * PANEL));
        for (v, acc_v) in acc.iter_mut().enumerate() {
            *acc_v = _mm256_fmadd_ps(x, _mm256_load_ps(wk.add(8 * v)), *acc_v);
        }
    }
}
