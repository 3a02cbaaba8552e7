//! The AVX-512F kernel (32 registers of 16 floats).
//!
//! The AVX2 kernel's two ways through a layer, on vectors twice as wide, and so summing every
//! output as the same FMA chain over its inputs in increasing order, seeded with the bias: the two
//! kernels agree bit for bit at every batch size.
//! - dense inputs (the first layer): tiles of up to 6 rows x one 64-column panel, 24
//!   accumulators, each weight loaded once for 6 rows;
//! - inputs after a ReLU: one row at a time over its own non-zero inputs, two panels (128 columns)
//!   in 8 accumulators, enough independent chains to hide the FMA latency of two FMA units, the
//!   inputs taken [`BLOCK`] at a time so that the block's 32 KB of weights stays in the L1 cache
//!   while every row of the batch passes over it. A tile of rows would sum over the inputs that
//!   are non-zero in any of its rows: at half of each row's inputs zero, nearly all of them.

use super::active::{ActiveInputs, MaskBits, BLOCK};
use super::packing::{LayerIo, PackedLinear};
use super::PANEL;
use std::arch::x86_64::*;

/// Rows of a dense tile: 6 rows x 4 vectors = 24 accumulators, leaving registers for 4 weights and
/// 1 broadcast.
pub(super) const MR: usize = 6;
/// Vectors of 16 in a panel.
const PANEL_VECTORS: usize = PANEL / 16;

/// Computes panels `panels` of a layer; `active` holds each row's non-zero inputs.
///
/// # Safety
/// As `super::run_panels`; `active` was filled for `io`.
#[target_feature(enable = "avx512f")]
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

/// See [`super::active::nonzero_mask`]: four masked compares, reading nothing past `width`.
#[target_feature(enable = "avx512f")]
pub unsafe fn nonzero_mask(x: *const f32, width: usize) -> u64 {
    let mut mask = 0u64;
    for v in 0..width.div_ceil(16) {
        let lanes = (width - 16 * v).min(16);
        let valid: __mmask16 = if lanes == 16 { 0xffff } else { (1u16 << lanes) - 1 };
        let values = _mm512_maskz_loadu_ps(valid, x.add(16 * v));
        let nonzero = _mm512_mask_cmp_ps_mask::<_CMP_NEQ_UQ>(valid, values, _mm512_setzero_ps());
        mask |= u64::from(nonzero) << (16 * v);
    }
    mask
}

#[target_feature(enable = "avx512f")]
unsafe fn dense_panels(layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>) {
    let full_tiles = io.rows / MR;
    for p in panels {
        let w = layer.weights.as_slice().as_ptr().add(p * layer.inputs * PANEL);
        let bias = layer.bias.as_slice().as_ptr().add(p * PANEL);
        for t in 0..full_tiles {
            tile::<MR>(&io, t * MR, p, layer.inputs, w, bias, layer.relu);
        }
        let r = full_tiles * MR;
        match io.rows - r {
            0 => {}
            1 => tile::<1>(&io, r, p, layer.inputs, w, bias, layer.relu),
            2 => tile::<2>(&io, r, p, layer.inputs, w, bias, layer.relu),
            3 => tile::<3>(&io, r, p, layer.inputs, w, bias, layer.relu),
            4 => tile::<4>(&io, r, p, layer.inputs, w, bias, layer.relu),
            _ => tile::<5>(&io, r, p, layer.inputs, w, bias, layer.relu),
        }
    }
}

#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn load_panel_row(x: *const f32) -> [__m512; PANEL_VECTORS] {
    std::array::from_fn(|v| _mm512_load_ps(x.add(16 * v)))
}

#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn store_panel_row(acc: [__m512; PANEL_VECTORS], relu: bool, c: *mut f32) {
    for (v, &x) in acc.iter().enumerate() {
        let y = if relu { _mm512_max_ps(x, _mm512_setzero_ps()) } else { x };
        _mm512_store_ps(c.add(16 * v), y);
    }
}

/// Rows `r0 .. r0 + R` x panel `p` (weights `w`, bias `bias`) over inputs `0..k`, accumulators
/// seeded with the bias.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const R: usize>(
    io: &LayerIo,
    r0: usize,
    p: usize,
    k: usize,
    w: *const f32,
    bias: *const f32,
    relu: bool,
) {
    let rows: [*const f32; R] = std::array::from_fn(|r| io.input(r0 + r, 0));
    let mut acc = [load_panel_row(bias); R];
    for kk in 0..k {
        let wk = load_panel_row(w.add(kk * PANEL));
        let column = io.a_strides.offset(0, kk);
        for (row, acc_r) in rows.iter().zip(acc.iter_mut()) {
            let x = _mm512_set1_ps(*row.add(column));
            for v in 0..PANEL_VECTORS {
                acc_r[v] = _mm512_fmadd_ps(x, wk[v], acc_r[v]);
            }
        }
    }
    for (r, acc_r) in acc.into_iter().enumerate() {
        store_panel_row(acc_r, relu, io.output(r0 + r, p));
    }
}

/// Two panels at a time (one where a range has an odd count), block of inputs by block, row by
/// row: each row's partial sums go to its output between blocks and come back for the next, and
/// the ReLU is applied after the last block.
#[target_feature(enable = "avx512f")]
unsafe fn sparse_panels(
    layer: &PackedLinear,
    io: LayerIo,
    panels: std::ops::Range<usize>,
    active: &ActiveInputs,
) {
    let k = layer.inputs;
    let blocks = k.div_ceil(BLOCK);
    let mut p = panels.start;
    while p < panels.end {
        let pair = p + 1 < panels.end;
        let w = layer.weights.as_slice().as_ptr().add(p * k * PANEL);
        let bias = layer.bias.as_slice().as_ptr().add(p * PANEL);
        for b in 0..blocks {
            let (first, last) = (b == 0, b + 1 == blocks);
            let (start, len) = (b * BLOCK, BLOCK.min(k - b * BLOCK));
            let w_block = w.add(start * PANEL);
            let relu = layer.relu && last;
            for r in 0..io.rows {
                // the block's inputs are contiguous: one panel of the layer before
                let a = io.input(r, start);
                let mask = active.block_mask(r, b);
                let c = io.output(r, p);
                if pair {
                    let c_next = io.output(r, p + 1);
                    let mut acc = [
                        load_panel_row(if first { bias } else { c }),
                        load_panel_row(if first { bias.add(PANEL) } else { c_next }),
                    ];
                    match mask {
                        None => two_panels_over(a, 0..len, w_block, k * PANEL, &mut acc),
                        Some(mask) => {
                            two_panels_over(a, MaskBits(mask), w_block, k * PANEL, &mut acc)
                        }
                    }
                    store_panel_row(acc[0], relu, c);
                    store_panel_row(acc[1], relu, c_next);
                } else {
                    let mut acc = load_panel_row(if first { bias } else { c });
                    match mask {
                        None => one_panel_over(a, 0..len, w_block, &mut acc),
                        Some(mask) => one_panel_over(a, MaskBits(mask), w_block, &mut acc),
                    }
                    store_panel_row(acc, relu, c);
                }
            }
        }
        p += if pair { 2 } else { 1 };
    }
}

/// One row's two panels (the second `next_panel` floats after the first) over the inputs `ks`:
/// 8 independent FMA chains, in the order the intrinsics would give them (so the sums are the same
/// bit for bit). Written out because LLVM addresses the weights as base + index, and an Intel core
/// splits an FMA with such a memory operand into two micro-operations: with one pointer register
/// per panel an input costs about 17 of them instead of 25 (measured: docs/benchmarks/2026-12-20.md).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn two_panels_over(
    a: *const f32,
    ks: impl Iterator<Item = usize>,
    w: *const f32,
    next_panel: usize,
    acc: &mut [[__m512; PANEL_VECTORS]; 2],
) {
    let [[a0, a1, a2, a3], [b0, b1, b2, b3]] = acc;
    for kk in ks {
        let w0 = w.add(kk * PANEL);
        let w1 = w0.add(next_panel);
        std::arch::asm!(
            "vbroadcastss {x}, dword ptr [{xp}]",
            "vfmadd231ps {a0}, {x}, zmmword ptr [{w0}]",
            "vfmadd231ps {b0}, {x}, zmmword ptr [{w1}]",
            "vfmadd231ps {a1}, {x}, zmmword ptr [{w0} + 64]",
            "vfmadd231ps {b1}, {x}, zmmword ptr [{w1} + 64]",
            "vfmadd231ps {a2}, {x}, zmmword ptr [{w0} + 128]",
            "vfmadd231ps {b2}, {x}, zmmword ptr [{w1} + 128]",
            "vfmadd231ps {a3}, {x}, zmmword ptr [{w0} + 192]",
            "vfmadd231ps {b3}, {x}, zmmword ptr [{w1} + 192]",
            x = out(zmm_reg) _,
            xp = in(reg) a.add(kk),
            w0 = in(reg) w0,
            w1 = in(reg) w1,
            a0 = inout(zmm_reg) *a0, a1 = inout(zmm_reg) *a1, a2 = inout(zmm_reg) *a2, a3 = inout(zmm_reg) *a3,
            b0 = inout(zmm_reg) *b0, b1 = inout(zmm_reg) *b1, b2 = inout(zmm_reg) *b2, b3 = inout(zmm_reg) *b3,
            options(nostack, readonly, preserves_flags),
        );
    }
}

/// One row's panel over the inputs `ks`: 4 chains, for a lone last panel of a range.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn one_panel_over(
    a: *const f32,
    ks: impl Iterator<Item = usize>,
    w: *const f32,
    acc: &mut [__m512; PANEL_VECTORS],
) {
    for kk in ks {
        let (x, wk) = (_mm512_set1_ps(*a.add(kk)), w.add(kk * PANEL));
        for (v, acc_v) in acc.iter_mut().enumerate() {
            *acc_v = _mm512_fmadd_ps(x, _mm512_load_ps(wk.add(16 * v)), *acc_v);
        }
    }
}
