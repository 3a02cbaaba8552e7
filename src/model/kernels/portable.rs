//! Plain Rust, for CPUs without AVX2 + FMA (and every other architecture).
//!
//! On aarch64 every core fuses multiply and add (NEON's `fmla`), so the sums are fused there, as
//! the x86 kernels fuse them, and agree with them bit for bit. On x86_64 without FMA a fused
//! multiply-add would be a library call per element, so each product is rounded before it is added.

use super::active::ActiveInputs;
use super::packing::{LayerIo, PackedLinear};
use super::PANEL;

/// Whether [`madd`] fuses (one rounding) or rounds the product first.
pub const FUSED: bool = cfg!(target_arch = "aarch64");

/// `acc + x * w`, fused where the architecture always has the instruction.
#[inline(always)]
fn madd(acc: f32, x: f32, w: f32) -> f32 {
    if FUSED {
        x.mul_add(w, acc)
    } else {
        acc + x * w
    }
}

/// Plain Rust over the same panels, a row at a time over its non-zero inputs; the compiler
/// vectorises the 64-wide inner loop with whatever the build target guarantees (SSE2 on x86_64).
///
/// # Safety
/// As `super::run_panels`.
pub unsafe fn panels(
    layer: &PackedLinear,
    io: LayerIo,
    panels: std::ops::Range<usize>,
    active: &ActiveInputs,
) {
    let k = layer.inputs;
    let w_all = layer.weights.as_slice();
    let bias_all = layer.bias.as_slice();
    for p in panels {
        let w = &w_all[p * k * PANEL..(p + 1) * k * PANEL];
        let bias = &bias_all[p * PANEL..(p + 1) * PANEL];
        for r in 0..io.rows {
            // SAFETY: the caller guarantees row r of c holds this panel.
            let c = std::slice::from_raw_parts_mut(io.output(r, p), PANEL);
            let mut acc = [0.0f32; PANEL];
            acc.copy_from_slice(bias);
            for kk in active.row(r).iter() {
                // SAFETY: the caller guarantees row r of a holds `inputs` values.
                let (x, wk) = (*io.input(r, kk), &w[kk * PANEL..(kk + 1) * PANEL]);
                for (s, &wv) in acc.iter_mut().zip(wk) {
                    *s = madd(*s, x, wv);
                }
            }
            for (out, s) in c.iter_mut().zip(acc) {
                *out = if layer.relu { s.max(0.0) } else { s };
            }
        }
    }
}
