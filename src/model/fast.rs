//! A small-batch inference kernel for ReLU MLPs on the host, without a tensor library.
//!
//! At batch 1 a decode is a chain of matrix-vector products over 3.3 MB of weights; per-op overhead
//! of a general tensor library dominates there, so serving uses this kernel.
//!
//! How it is fast:
//! - Weights are packed once, at load, into panels of [`PANEL`] output columns: panel `p` holds, for
//!   each input `k`, the weights of outputs `64p .. 64p+64` contiguously and 64-byte aligned. The inner
//!   loop is one broadcast activation times four 16-wide vectors of contiguous weights, and a layer is
//!   one sequential stream of memory, which is what the hardware prefetcher serves best at batch 1.
//! - A micro-kernel keeps a tile of up to 6 rows x 64 outputs (24 AVX-512 registers) in registers for
//!   the whole dot product, so at large batch every weight loaded serves 6 rows.
//! - Large batches run the whole network on chunks of [`CHUNK_ROWS`] rows, so a chunk's activations
//!   stay in the core's L2 cache while the weights stream past.
//! - Inputs that are exactly zero in every row of a tile are skipped, with their weights
//!   ([`ActiveInputs`]). After a ReLU most activations of a trained decoder are zero (in the shipped
//!   model 48 % of the first hidden layer's and 89 % of the last's, for one sample), so at batch 1
//!   a decode reads about a quarter of the weights.
//! - With a [`WorkerPool`] of several threads, a large batch is split by rows (no synchronisation);
//!   a small one has each layer's panels split between threads, with a spin barrier between layers.
//!   Each core then reads only its share of the weights, and that share stays in its own L2 between
//!   calls (3.3 MB does not fit one core's 2 MB L2; half of it does).
//!
//! The instruction set is chosen at run time ([`Isa::best`]): AVX-512F, AVX2 + FMA, or portable code,
//! so one binary runs on any x86_64 (and elsewhere) and uses what the CPU has.

use std::cell::RefCell;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::pool::WorkerPool;
use super::weights::HostTensor;

/// Output columns per packed weight panel: four AVX-512 vectors.
pub const PANEL: usize = 64;
/// Rows of a batch that go through the whole network together (a multiple of every tile height).
pub const CHUNK_ROWS: usize = 96;
/// Batches up to this many rows split each layer's columns between threads; larger ones split rows.
pub const COLUMN_SPLIT_MAX_ROWS: usize = 48;

/// The instruction set a kernel runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2Fma,
    Portable,
}

impl Isa {
    /// The fastest instruction set this CPU supports.
    pub fn best() -> Isa {
        [Isa::Avx512, Isa::Avx2Fma].into_iter().find(|isa| isa.is_supported()).unwrap_or(Isa::Portable)
    }

    pub fn is_supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            Isa::Portable => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// Rows of a batch one micro-kernel call computes together.
    fn tile_rows(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => avx512::MR,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => avx2::MR,
            _ => 1,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512f",
            Isa::Avx2Fma => "avx2+fma",
            Isa::Portable => "portable",
        }
    }
}

/// A float buffer whose first element is 64-byte aligned (one cache line, one AVX-512 vector), so
/// no vector load or store straddles two cache lines.
#[derive(Default)]
struct AlignedBuf {
    raw: Vec<f32>,
    start: usize,
    len: usize,
}

const ALIGN_FLOATS: usize = 16;

impl AlignedBuf {
    fn zeroed(len: usize) -> Self {
        let mut buf = Self::default();
        buf.ensure(len);
        buf
    }

    /// Makes room for `len` floats; the contents are unspecified afterwards (callers write first).
    fn ensure(&mut self, len: usize) {
        if self.raw.len() < self.start + len || self.raw.is_empty() {
            self.raw = vec![0.0; len + ALIGN_FLOATS];
            let misalignment = (self.raw.as_ptr() as usize / std::mem::size_of::<f32>()) % ALIGN_FLOATS;
            self.start = (ALIGN_FLOATS - misalignment) % ALIGN_FLOATS;
        }
        self.len = len;
    }

    fn as_slice(&self) -> &[f32] {
        &self.raw[self.start..self.start + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.raw[self.start..self.start + self.len]
    }
}

impl Clone for AlignedBuf {
    // a plain copy of `raw` could land at another alignment
    fn clone(&self) -> Self {
        let mut copy = AlignedBuf::zeroed(self.len);
        copy.as_mut_slice().copy_from_slice(self.as_slice());
        copy
    }
}

impl std::fmt::Debug for AlignedBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBuf({} floats)", self.len)
    }
}

/// One dense layer `y = W x + b` (ReLU optional), its weights packed into panels.
#[derive(Debug, Clone)]
struct PackedLinear {
    inputs: usize,
    outputs: usize,
    panels: usize,
    relu: bool,
    /// `panels x inputs x PANEL`; columns past `outputs` are zero.
    weights: AlignedBuf,
    /// `panels x PANEL`, zero-padded.
    bias: AlignedBuf,
}

impl PackedLinear {
    /// Packs a PyTorch Linear (weight `[out, in]`, bias `[out]`).
    fn pack(weight: &HostTensor, bias: &HostTensor, relu: bool) -> Self {
        assert_eq!(weight.shape.len(), 2, "a Linear weight is 2-D");
        let (outputs, inputs) = (weight.shape[0], weight.shape[1]);
        assert_eq!(bias.shape, vec![outputs], "bias does not match weight");
        assert!(inputs > 0 && outputs > 0, "a Linear layer has inputs and outputs");
        let panels = outputs.div_ceil(PANEL);
        let mut packed = AlignedBuf::zeroed(panels * inputs * PANEL);
        let w = packed.as_mut_slice();
        for (o, row) in weight.data.chunks_exact(inputs).enumerate() {
            let (p, col) = (o / PANEL, o % PANEL);
            for (k, &v) in row.iter().enumerate() {
                w[(p * inputs + k) * PANEL + col] = v;
            }
        }
        let mut padded_bias = AlignedBuf::zeroed(panels * PANEL);
        padded_bias.as_mut_slice()[..outputs].copy_from_slice(&bias.data);
        Self { inputs, outputs, panels, relu, weights: packed, bias: padded_bias }
    }

    /// Row stride of this layer's output buffer.
    fn padded_outputs(&self) -> usize {
        self.panels * PANEL
    }
}

/// Where one layer reads and writes: `rows` rows of `a` (stride `lda`, the first `inputs` values of
/// each used) into `rows` rows of `c` (stride `ldc`, full panels written).
#[derive(Clone, Copy)]
struct LayerIo {
    a: *const f32,
    lda: usize,
    rows: usize,
    c: *mut f32,
    ldc: usize,
}

/// For each tile of a layer's rows (consecutive groups of [`Isa::tile_rows`], the last one possibly
/// shorter), the inputs that are non-zero in at least one row of the tile, in increasing order.
///
/// An input that is zero in every row of a tile adds nothing to any of its sums, so the kernels skip
/// it and never load its weights: at small batch, loading weights is most of a decode's time. A
/// tile sums the remaining inputs in the same order, so its results are the dense loop's bit for bit
/// (weights are finite, checked at load, so 0 x w is 0); a lone row's two interleaved partial sums
/// (see `row`) may split the terms differently and round differently.
#[derive(Default)]
struct ActiveInputs {
    inputs: usize,
    /// Tile `t`'s inputs are `indices[ends[t - 1]..ends[t]]`, or all of them where `dense[t]`.
    indices: Vec<u32>,
    ends: Vec<usize>,
    dense: Vec<bool>,
    /// One tile's non-zero masks, 64 inputs each.
    masks: Vec<u64>,
}

/// The inputs a micro-kernel sums over.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Inputs<'a> {
    /// `0..n`.
    All(usize),
    /// These, in increasing order.
    Listed(&'a [u32]),
}

impl<'a> Inputs<'a> {
    /// The inputs in turn. The kernels' hot loops match on the variant instead, so that the loop
    /// over all inputs is the plain counted loop.
    fn iter(self) -> impl Iterator<Item = usize> + 'a {
        let (all, listed) = match self {
            Inputs::All(n) => (n, &[][..]),
            Inputs::Listed(list) => (0, list),
        };
        (0..all).chain(listed.iter().map(|&k| k as usize))
    }
}

impl ActiveInputs {
    /// # Safety
    /// `io.a` must be readable for `io.rows` rows of `io.lda >= inputs` floats; `isa` must be
    /// supported by this CPU.
    unsafe fn fill(&mut self, isa: Isa, io: &LayerIo, inputs: usize, tile_rows: usize) {
        let needed = io.rows.div_ceil(tile_rows) * inputs;
        if self.indices.len() < needed {
            self.indices.resize(needed, 0);
        }
        self.inputs = inputs;
        self.ends.clear();
        self.dense.clear();
        let mut n = 0;
        for first in (0..io.rows).step_by(tile_rows) {
            let tile = first..io.rows.min(first + tile_rows);
            self.masks.clear();
            for base in (0..inputs).step_by(64) {
                let width = 64.min(inputs - base);
                let rows = tile.clone().map(|r| nonzero_mask(isa, io.a.add(r * io.lda + base), width));
                self.masks.push(rows.fold(0, |all, row| all | row));
            }
            let active: usize = self.masks.iter().map(|m| m.count_ones() as usize).sum();
            // Most inputs active: the plain loop over all of them costs less than the indirection
            // saves (a large tile of a network with random weights); no list is written.
            let dense = 4 * active >= 3 * inputs;
            if !dense {
                for (chunk, &mask) in self.masks.iter().enumerate() {
                    let mut rest = mask;
                    while rest != 0 {
                        self.indices[n] = (64 * chunk + rest.trailing_zeros() as usize) as u32;
                        n += 1;
                        rest &= rest - 1;
                    }
                }
            }
            self.ends.push(n);
            self.dense.push(dense);
        }
    }

    /// What tile `t` sums over: its active inputs, or all of them where at least three quarters are
    /// active.
    fn tile(&self, t: usize) -> Inputs<'_> {
        if self.dense[t] {
            return Inputs::All(self.inputs);
        }
        let start = if t == 0 { 0 } else { self.ends[t - 1] };
        Inputs::Listed(&self.indices[start..self.ends[t]])
    }
}

/// Bit `i` set where `x[i]` is not zero (NaN included), for `i < width <= 64`.
///
/// # Safety
/// `x` must be readable for `width` floats; `isa` must be supported by this CPU.
unsafe fn nonzero_mask(isa: Isa, x: *const f32, width: usize) -> u64 {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => avx512::nonzero_mask(x, width),
        _ => {
            let values = std::slice::from_raw_parts(x, width);
            values.iter().enumerate().fold(0, |mask, (i, &v)| mask | (u64::from(v != 0.0) << i))
        }
    }
}

thread_local! {
    // per thread, so that the threads splitting a layer's panels each read their own lists (each
    // builds the same lists: cheaper than one thread building them while the others wait)
    static ACTIVE_INPUTS: RefCell<ActiveInputs> = RefCell::new(ActiveInputs::default());
}

/// Computes panels `panels` of a layer.
///
/// # Safety
/// `io.a` must be readable for `rows` rows of `lda` floats with `lda >= layer.inputs`; `io.c` must be
/// writable for `rows` rows of `ldc >= layer.padded_outputs()` floats, 64-byte aligned with `ldc` a
/// multiple of 16; no one else may access the columns of these panels meanwhile; the ISA must be
/// supported by this CPU.
unsafe fn run_panels(isa: Isa, layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>) {
    ACTIVE_INPUTS.with_borrow_mut(|active| {
        active.fill(isa, &io, layer.inputs, isa.tile_rows());
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => avx512::panels(layer, io, panels, active),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => avx2::panels(layer, io, panels, active),
            _ => portable::panels(layer, io, panels, active),
        }
    })
}

/// Runs a whole layer on slices, checking every bound the kernels rely on.
fn run_layer(isa: Isa, layer: &PackedLinear, a: &[f32], lda: usize, rows: usize, c: &mut [f32]) {
    let ldc = layer.padded_outputs();
    assert!(lda >= layer.inputs && a.len() >= (rows - 1) * lda + layer.inputs, "layer input too short");
    assert!(c.len() >= rows * ldc && (c.as_ptr() as usize).is_multiple_of(64), "layer output too short or unaligned");
    let io = LayerIo { a: a.as_ptr(), lda, rows, c: c.as_mut_ptr(), ldc };
    // SAFETY: bounds and alignment checked above; `c` is borrowed mutably, so no one else writes it.
    unsafe { run_panels(isa, layer, io, 0..layer.panels) }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{ActiveInputs, Inputs, LayerIo, PackedLinear, PANEL};
    use std::arch::x86_64::*;

    /// Tile height: 6 rows x 4 vectors = 24 accumulators, leaving registers for 4 weights and 1 broadcast.
    pub const MR: usize = 6;

    #[target_feature(enable = "avx512f")]
    pub unsafe fn panels(layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>, active: &ActiveInputs) {
        let k = layer.inputs;
        let full_tiles = io.rows / MR;
        for p in panels {
            let w = layer.weights.as_slice().as_ptr().add(p * k * PANEL);
            let bias = layer.bias.as_slice().as_ptr().add(p * PANEL);
            let (a, c) = (io.a, io.c.add(p * PANEL));
            for t in 0..full_tiles {
                let r = t * MR;
                tile::<MR>(a.add(r * io.lda), io.lda, active.tile(t), w, bias, layer.relu, c.add(r * io.ldc), io.ldc);
            }
            let r = full_tiles * MR;
            let (a, c) = (a.add(r * io.lda), c.add(r * io.ldc));
            let ks = if r < io.rows { active.tile(full_tiles) } else { Inputs::All(0) };
            match io.rows - r {
                0 => {}
                1 => row(a, ks, w, bias, layer.relu, c),
                2 => tile::<2>(a, io.lda, ks, w, bias, layer.relu, c, io.ldc),
                3 => tile::<3>(a, io.lda, ks, w, bias, layer.relu, c, io.ldc),
                4 => tile::<4>(a, io.lda, ks, w, bias, layer.relu, c, io.ldc),
                _ => tile::<5>(a, io.lda, ks, w, bias, layer.relu, c, io.ldc),
            }
        }
    }

    /// See [`super::nonzero_mask`]: four masked compares, reading nothing past `width`.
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

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load_panel_row(w: *const f32) -> [__m512; 4] {
        [_mm512_load_ps(w), _mm512_load_ps(w.add(16)), _mm512_load_ps(w.add(32)), _mm512_load_ps(w.add(48))]
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn store(acc: [__m512; 4], relu: bool, c: *mut f32) {
        for (v, &x) in acc.iter().enumerate() {
            let y = if relu { _mm512_max_ps(x, _mm512_setzero_ps()) } else { x };
            _mm512_store_ps(c.add(16 * v), y);
        }
    }

    /// `R` rows x one panel over the inputs `ks`, accumulators seeded with the bias.
    #[inline]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize>(a: *const f32, lda: usize, ks: Inputs, w: *const f32, bias: *const f32, relu: bool, c: *mut f32, ldc: usize) {
        // one instance of the loop for each kind of input set, each compiled on its own
        match ks {
            Inputs::All(k) => tile_over::<R, _>(a, lda, 0..k, w, bias, relu, c, ldc),
            Inputs::Listed(list) => tile_over::<R, _>(a, lda, list.iter().map(|&k| k as usize), w, bias, relu, c, ldc),
        }
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile_over<const R: usize, I: Iterator<Item = usize>>(a: *const f32, lda: usize, ks: I, w: *const f32, bias: *const f32, relu: bool, c: *mut f32, ldc: usize) {
        let mut acc = [load_panel_row(bias); R];
        for kk in ks {
            let wk = load_panel_row(w.add(kk * PANEL));
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*a.add(r * lda + kk));
                for v in 0..4 {
                    acc_r[v] = _mm512_fmadd_ps(x, wk[v], acc_r[v]);
                }
            }
        }
        for (r, acc_r) in acc.into_iter().enumerate() {
            store(acc_r, relu, c.add(r * ldc));
        }
    }

    /// One row (a matrix-vector product) over the inputs `ks`: two interleaved sums (the 1st, 3rd,
    /// ... input and the 2nd, 4th, ...) give eight independent FMA chains, enough to hide FMA latency
    /// while weights stream in.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn row(a: *const f32, ks: Inputs, w: *const f32, bias: *const f32, relu: bool, c: *mut f32) {
        match ks {
            Inputs::All(k) => row_over(a, 0..k, w, bias, relu, c),
            Inputs::Listed(list) => row_over(a, list.iter().map(|&k| k as usize), w, bias, relu, c),
        }
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn row_over(a: *const f32, mut ks: impl Iterator<Item = usize>, w: *const f32, bias: *const f32, relu: bool, c: *mut f32) {
        let mut even = load_panel_row(bias);
        let mut odd = [_mm512_setzero_ps(); 4];
        while let Some(k0) = ks.next() {
            let (w0, x0) = (load_panel_row(w.add(k0 * PANEL)), _mm512_set1_ps(*a.add(k0)));
            for v in 0..4 {
                even[v] = _mm512_fmadd_ps(x0, w0[v], even[v]);
            }
            let Some(k1) = ks.next() else { break };
            let (w1, x1) = (load_panel_row(w.add(k1 * PANEL)), _mm512_set1_ps(*a.add(k1)));
            for v in 0..4 {
                odd[v] = _mm512_fmadd_ps(x1, w1[v], odd[v]);
            }
        }
        for v in 0..4 {
            even[v] = _mm512_add_ps(even[v], odd[v]);
        }
        store(even, relu, c);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{ActiveInputs, Inputs, LayerIo, PackedLinear, PANEL};
    use std::arch::x86_64::*;

    /// A panel is done as two halves of 32 columns (4 vectors of 8); 3 rows x 4 = 12 accumulators of
    /// the 16 registers.
    pub const MR: usize = 3;
    const HALF: usize = PANEL / 2;

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn panels(layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>, active: &ActiveInputs) {
        let k = layer.inputs;
        let full_tiles = io.rows / MR;
        for p in panels {
            for half in 0..2 {
                let w = layer.weights.as_slice().as_ptr().add(p * k * PANEL + half * HALF);
                let bias = layer.bias.as_slice().as_ptr().add(p * PANEL + half * HALF);
                let (a, c) = (io.a, io.c.add(p * PANEL + half * HALF));
                for t in 0..full_tiles {
                    let r = t * MR;
                    tile::<MR>(a.add(r * io.lda), io.lda, active.tile(t), w, bias, layer.relu, c.add(r * io.ldc), io.ldc);
                }
                let r = full_tiles * MR;
                let (a, c) = (a.add(r * io.lda), c.add(r * io.ldc));
                match io.rows - r {
                    0 => {}
                    1 => tile::<1>(a, io.lda, active.tile(full_tiles), w, bias, layer.relu, c, io.ldc),
                    _ => tile::<2>(a, io.lda, active.tile(full_tiles), w, bias, layer.relu, c, io.ldc),
                }
            }
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_half_row(w: *const f32) -> [__m256; 4] {
        [_mm256_load_ps(w), _mm256_load_ps(w.add(8)), _mm256_load_ps(w.add(16)), _mm256_load_ps(w.add(24))]
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize>(a: *const f32, lda: usize, ks: Inputs, w: *const f32, bias: *const f32, relu: bool, c: *mut f32, ldc: usize) {
        match ks {
            Inputs::All(k) => tile_over::<R, _>(a, lda, 0..k, w, bias, relu, c, ldc),
            Inputs::Listed(list) => tile_over::<R, _>(a, lda, list.iter().map(|&k| k as usize), w, bias, relu, c, ldc),
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile_over<const R: usize, I: Iterator<Item = usize>>(a: *const f32, lda: usize, ks: I, w: *const f32, bias: *const f32, relu: bool, c: *mut f32, ldc: usize) {
        let mut acc = [load_half_row(bias); R];
        for kk in ks {
            let wk = load_half_row(w.add(kk * PANEL));
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let x = _mm256_set1_ps(*a.add(r * lda + kk));
                for v in 0..4 {
                    acc_r[v] = _mm256_fmadd_ps(x, wk[v], acc_r[v]);
                }
            }
        }
        for (r, acc_r) in acc.into_iter().enumerate() {
            for (v, &x) in acc_r.iter().enumerate() {
                let y = if relu { _mm256_max_ps(x, _mm256_setzero_ps()) } else { x };
                _mm256_store_ps(c.add(r * ldc + 8 * v), y);
            }
        }
    }
}

mod portable {
    use super::{ActiveInputs, LayerIo, PackedLinear, PANEL};

    /// Plain Rust over the same panels, one row per tile; the compiler vectorises the 64-wide inner
    /// loop with whatever the build target guarantees (SSE2 on x86_64).
    pub unsafe fn panels(layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>, active: &ActiveInputs) {
        let k = layer.inputs;
        let w_all = layer.weights.as_slice();
        let bias_all = layer.bias.as_slice();
        for p in panels {
            let w = &w_all[p * k * PANEL..(p + 1) * k * PANEL];
            let bias = &bias_all[p * PANEL..(p + 1) * PANEL];
            for r in 0..io.rows {
                // SAFETY: the caller guarantees row r of a holds `inputs` values and row r of c holds this panel.
                let a = std::slice::from_raw_parts(io.a.add(r * io.lda), k);
                let c = std::slice::from_raw_parts_mut(io.c.add(r * io.ldc + p * PANEL), PANEL);
                let mut acc = [0.0f32; PANEL];
                acc.copy_from_slice(bias);
                for kk in active.tile(r).iter() {
                    let (x, wk) = (a[kk], &w[kk * PANEL..(kk + 1) * PANEL]);
                    for (s, &wv) in acc.iter_mut().zip(wk) {
                        *s += x * wv;
                    }
                }
                for (out, s) in c.iter_mut().zip(acc) {
                    *out = if layer.relu { s.max(0.0) } else { s };
                }
            }
        }
    }
}

/// A chain of dense layers (ReLU after every layer but the last).
#[derive(Debug, Clone)]
pub struct FastMlp {
    layers: Vec<PackedLinear>,
    isa: Isa,
}

/// One thread's activation buffers.
#[derive(Debug, Default)]
struct Buffers {
    a: AlignedBuf,
    b: AlignedBuf,
}

/// Reusable buffers, so that serving allocates nothing per call (after the first call of a size).
#[derive(Debug, Default)]
pub struct Scratch {
    threads: Vec<Buffers>,
}

impl Scratch {
    fn for_threads(&mut self, n: usize) -> &mut [Buffers] {
        if self.threads.len() < n {
            self.threads.resize_with(n, Buffers::default);
        }
        &mut self.threads[..n]
    }
}

impl FastMlp {
    /// Builds the MLP from (weight `[out, in]`, bias `[out]`) pairs, input to output, with the best
    /// instruction set of this CPU. Panics if the shapes do not chain (callers check weights first).
    pub fn new(linears: &[(HostTensor, HostTensor)]) -> Self {
        assert!(!linears.is_empty(), "an MLP has at least one layer");
        let n = linears.len();
        let layers: Vec<PackedLinear> =
            linears.iter().enumerate().map(|(k, (w, b))| PackedLinear::pack(w, b, k + 1 < n)).collect();
        for pair in layers.windows(2) {
            assert_eq!(pair[0].outputs, pair[1].inputs, "consecutive layers do not chain");
        }
        Self { layers, isa: Isa::best() }
    }

    /// The same MLP on another instruction set (for comparisons); panics if this CPU lacks it.
    pub fn with_isa(mut self, isa: Isa) -> Self {
        assert!(isa.is_supported(), "this CPU does not support {}", isa.name());
        self.isa = isa;
        self
    }

    pub fn isa(&self) -> Isa {
        self.isa
    }

    pub fn input_dim(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn output_dim(&self) -> usize {
        self.layers.last().unwrap().outputs
    }

    /// Multiply-accumulates of one row.
    pub fn macs_per_row(&self) -> usize {
        self.layers.iter().map(|l| l.inputs * l.outputs).sum()
    }

    fn widest_padded(&self) -> usize {
        self.layers.iter().map(PackedLinear::padded_outputs).max().unwrap()
    }

    /// Runs `batch` row-major input rows on this thread; writes `batch * output_dim` values to `out`.
    pub fn forward(&self, input: &[f32], batch: usize, scratch: &mut Scratch, out: &mut Vec<f32>) {
        assert_eq!(input.len(), batch * self.input_dim(), "input is not batch x input_dim");
        out.clear();
        out.resize(batch * self.output_dim(), 0.0);
        self.forward_rows(input, batch, &mut scratch.for_threads(1)[0], out);
    }

    /// As [`forward`](Self::forward), on the threads of `pool`. Results agree with one thread to
    /// rounding: a row that ends up alone in a tile is summed in two interleaved halves.
    pub fn forward_parallel(&self, input: &[f32], batch: usize, pool: &WorkerPool, scratch: &mut Scratch, out: &mut Vec<f32>) {
        assert_eq!(input.len(), batch * self.input_dim(), "input is not batch x input_dim");
        if pool.threads() == 1 || batch == 0 {
            return self.forward(input, batch, scratch, out);
        }
        out.clear();
        out.resize(batch * self.output_dim(), 0.0);
        if batch <= COLUMN_SPLIT_MAX_ROWS {
            self.forward_split_columns(input, batch, pool, scratch, out);
        } else {
            self.forward_split_rows(input, batch, pool, scratch, out);
        }
    }

    /// Whole network, chunk by chunk, on one thread; `out` already has `rows * output_dim` values.
    fn forward_rows(&self, input: &[f32], rows: usize, bufs: &mut Buffers, out: &mut [f32]) {
        let (inputs, outputs) = (self.input_dim(), self.output_dim());
        let widest = self.widest_padded();
        bufs.a.ensure(CHUNK_ROWS.min(rows) * widest);
        bufs.b.ensure(CHUNK_ROWS.min(rows) * widest);
        for start in (0..rows).step_by(CHUNK_ROWS) {
            let n = CHUNK_ROWS.min(rows - start);
            let (mut cur, mut next) = (&mut bufs.a, &mut bufs.b);
            let chunk_input = &input[start * inputs..(start + n) * inputs];
            run_layer(self.isa, &self.layers[0], chunk_input, inputs, n, cur.as_mut_slice());
            for pair in self.layers.windows(2) {
                run_layer(self.isa, &pair[1], cur.as_slice(), pair[0].padded_outputs(), n, next.as_mut_slice());
                std::mem::swap(&mut cur, &mut next);
            }
            let stride = self.layers.last().unwrap().padded_outputs();
            copy_rows(cur.as_slice(), stride, &mut out[start * outputs..(start + n) * outputs], outputs);
        }
    }

    /// Small batch: every thread computes its share of each layer's panels, then waits for the
    /// others before the next layer reads the full activations.
    fn forward_split_columns(&self, input: &[f32], rows: usize, pool: &WorkerPool, scratch: &mut Scratch, out: &mut [f32]) {
        let threads = pool.threads();
        let widest = self.widest_padded();
        let bufs = &mut scratch.for_threads(1)[0];
        bufs.a.ensure(rows * widest);
        bufs.b.ensure(rows * widest);
        let buffers = [SharedPtr(bufs.a.as_mut_slice().as_mut_ptr()), SharedPtr(bufs.b.as_mut_slice().as_mut_ptr())];
        let input_ptr = SharedPtr(input.as_ptr() as *mut f32);
        let barrier = SpinBarrier::new(threads);
        let job = |t: usize| {
            let mut lda = self.input_dim();
            let mut src = input_ptr;
            for (l, layer) in self.layers.iter().enumerate() {
                let dst = buffers[l % 2];
                let io = LayerIo { a: src.get(), lda, rows, c: dst.get(), ldc: layer.padded_outputs() };
                // SAFETY: both buffers hold rows x widest floats (aligned, row strides multiples of
                // 64); threads write disjoint panels of `dst` and only read `src`, which the barrier
                // of the previous layer made complete and which nobody writes during this layer.
                unsafe { run_panels(self.isa, layer, io, share(layer.panels, threads, t)) };
                barrier.wait();
                (src, lda) = (dst, layer.padded_outputs());
            }
        };
        pool.run(&job);
        let last = self.layers.last().unwrap();
        let result = if self.layers.len() % 2 == 1 { bufs.a.as_slice() } else { bufs.b.as_slice() };
        copy_rows(result, last.padded_outputs(), out, last.outputs);
    }

    /// Large batch: each thread runs the whole network on its own contiguous rows.
    fn forward_split_rows(&self, input: &[f32], rows: usize, pool: &WorkerPool, scratch: &mut Scratch, out: &mut [f32]) {
        let threads = pool.threads();
        let (inputs, outputs) = (self.input_dim(), self.output_dim());
        let bufs = scratch.for_threads(threads);
        let bufs_ptr = SharedPtr(bufs.as_mut_ptr());
        let out_ptr = SharedPtr(out.as_mut_ptr());
        let job = |t: usize| {
            let range = share(rows, threads, t);
            if range.is_empty() {
                return;
            }
            // SAFETY: thread t alone uses bufs[t] and output rows `range`; ranges are disjoint and
            // `out` holds rows x outputs floats.
            let (mine, out_rows) = unsafe {
                let mine = &mut *bufs_ptr.get().add(t);
                let out_rows = std::slice::from_raw_parts_mut(out_ptr.get().add(range.start * outputs), range.len() * outputs);
                (mine, out_rows)
            };
            self.forward_rows(&input[range.start * inputs..range.end * inputs], range.len(), mine, out_rows);
        };
        pool.run(&job);
    }
}

/// The `t`-th of `parts` near-equal contiguous shares of `0..n`.
fn share(n: usize, parts: usize, t: usize) -> std::ops::Range<usize> {
    (n * t / parts)..(n * (t + 1) / parts)
}

fn copy_rows(src: &[f32], src_stride: usize, dst: &mut [f32], width: usize) {
    for (d, s) in dst.chunks_exact_mut(width).zip(src.chunks(src_stride)) {
        d.copy_from_slice(&s[..width]);
    }
}

/// A raw pointer that a job may hand to the pool's threads; every use states why it is sound.
struct SharedPtr<T>(*mut T);

// by hand: a derive would require `T: Copy`
impl<T> Clone for SharedPtr<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SharedPtr<T> {}

impl<T> SharedPtr<T> {
    // a method, so closures capture the whole (Sync) wrapper rather than its raw field
    fn get(self) -> *mut T {
        self.0
    }
}
// SAFETY: the pointer itself is plain data; the jobs that dereference it partition the memory.
unsafe impl<T> Send for SharedPtr<T> {}
unsafe impl<T> Sync for SharedPtr<T> {}

/// A barrier that spins: between layers of a decode the wait is microseconds, far less than a
/// futex round trip. It yields after a while in case the machine is oversubscribed.
struct SpinBarrier {
    parties: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
}

impl SpinBarrier {
    fn new(parties: usize) -> Self {
        Self { parties, arrived: AtomicUsize::new(0), generation: AtomicUsize::new(0) }
    }

    fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.parties {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
            return;
        }
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            spins = spins.saturating_add(1);
            if spins < 1 << 16 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The textbook definition, for comparison: dot products over PyTorch's `[out, in]` rows.
    fn reference(linears: &[(HostTensor, HostTensor)], input: &[f32], batch: usize) -> Vec<f32> {
        let mut x = input.to_vec();
        for (k, (w, b)) in linears.iter().enumerate() {
            let (outs, ins) = (w.shape[0], w.shape[1]);
            let mut y = vec![0.0f32; batch * outs];
            for r in 0..batch {
                for o in 0..outs {
                    let dot: f64 = (0..ins).map(|i| w.data[o * ins + i] as f64 * x[r * ins + i] as f64).sum();
                    let v = (dot + b.data[o] as f64) as f32;
                    y[r * outs + o] = if k + 1 < linears.len() { v.max(0.0) } else { v };
                }
            }
            x = y;
        }
        x
    }

    fn random_mlp(dims: &[usize], seed: u64) -> Vec<(HostTensor, HostTensor)> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        dims.windows(2)
            .map(|d| {
                let scale = (2.0 / d[0] as f32).sqrt();
                let w = (0..d[0] * d[1]).map(|_| rng.gen_range(-1.0..1.0) * scale).collect();
                let b = (0..d[1]).map(|_| rng.gen_range(-0.1..0.1)).collect();
                (HostTensor::new(vec![d[1], d[0]], w), HostTensor::new(vec![d[1]], b))
            })
            .collect()
    }

    fn random_input(len: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|_| rng.gen_range(-2.0..2.0)).collect()
    }

    fn assert_close(got: &[f32], want: &[f32], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= 1e-5 * scale, "{what}: value {i}: {g} vs {w} (scale {scale})");
        }
    }

    /// Half the values exactly zero, and input 1 zero in every row, as after a ReLU.
    fn sparse_input(len: usize, width: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|i| if i % width == 1 || rng.gen_bool(0.5) { 0.0 } else { rng.gen_range(-2.0..2.0) }).collect()
    }

    /// The decoder of cvae_02_3, latent 64, and an odd shape that exercises partial panels and tiles.
    const SHAPES: [&[usize]; 2] = [&[94, 128, 256, 512, 1024, 114], &[7, 65, 1, 130, 3]];

    fn supported_isas() -> Vec<Isa> {
        [Isa::Avx512, Isa::Avx2Fma, Isa::Portable].into_iter().filter(|i| i.is_supported()).collect()
    }

    #[test]
    fn every_isa_matches_the_reference_at_every_batch_size() {
        for (s, dims) in SHAPES.iter().enumerate() {
            let linears = random_mlp(dims, s as u64);
            for isa in supported_isas() {
                let mlp = FastMlp::new(&linears).with_isa(isa);
                let mut scratch = Scratch::default();
                for batch in [1, 2, 3, 5, 7, 16, 97, 1024] {
                    for (kind, input) in [("dense", random_input(batch * dims[0], batch as u64)), ("sparse", sparse_input(batch * dims[0], dims[0], batch as u64))] {
                        let mut out = Vec::new();
                        mlp.forward(&input, batch, &mut scratch, &mut out);
                        assert_close(&out, &reference(&linears, &input, batch), &format!("{} {dims:?} batch {batch}, {kind} input", isa.name()));
                    }
                }
            }
        }
    }

    #[test]
    fn threads_agree_with_one_thread() {
        let linears = random_mlp(SHAPES[0], 9);
        let mlp = FastMlp::new(&linears);
        for threads in [2, 3] {
            let pool = WorkerPool::new(threads);
            let mut scratch = Scratch::default();
            for batch in [1, 3, 16, COLUMN_SPLIT_MAX_ROWS, COLUMN_SPLIT_MAX_ROWS + 1, 200, 1024] {
                let input = random_input(batch * 94, 100 + batch as u64);
                let (mut one, mut many) = (Vec::new(), Vec::new());
                mlp.forward(&input, batch, &mut Scratch::default(), &mut one);
                mlp.forward_parallel(&input, batch, &pool, &mut scratch, &mut many);
                assert_close(&many, &one, &format!("{threads} threads, batch {batch}"));
            }
        }
    }

    #[test]
    fn active_inputs_are_those_non_zero_in_some_row_of_each_tile() {
        #[rustfmt::skip]
        let a: [f32; 7 * 4] = [
            0.0, 1.0, 0.0, 0.0,
            0.0, 0.0, 0.0, -0.0,
            0.0, 0.0, 2.0, 0.0,  // tile 0: inputs 1 and 2
            0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,  // tile 1: none
            f32::NAN, 0.0, 0.0, 3.0, // tile 2 (one row): a NaN is not zero and must reach the output
        ];
        let io = LayerIo { a: a.as_ptr(), lda: 4, rows: 7, c: std::ptr::null_mut(), ldc: 0 };
        let mut active = ActiveInputs::default();
        // SAFETY: `a` holds 7 rows of 4 floats.
        unsafe { active.fill(Isa::Portable, &io, 4, 3) };
        let listed = |t| match active.tile(t) {
            Inputs::Listed(list) => list.to_vec(),
            all => panic!("tile {t}: {all:?}, expected a list"),
        };
        assert_eq!((listed(0), listed(1), listed(2)), (vec![1, 2], vec![], vec![0, 3]));
        // three of four active: the plain loop
        let dense = [1.0f32, 0.0, 2.0, 3.0];
        let io = LayerIo { a: dense.as_ptr(), lda: 4, rows: 1, c: std::ptr::null_mut(), ldc: 0 };
        // SAFETY: `dense` holds one row of 4 floats.
        unsafe { active.fill(Isa::Portable, &io, 4, 3) };
        assert_eq!(active.tile(0), Inputs::All(4));
    }

    #[test]
    fn every_isa_finds_the_same_non_zero_inputs() {
        let mut values: Vec<f32> = sparse_input(70, 70, 3);
        values[69] = f32::NAN;
        values[17] = -0.0;
        for width in [1, 15, 16, 17, 40, 64] {
            let want: u64 = (0..width).filter(|&i| values[i] != 0.0).map(|i| 1u64 << i).sum();
            for isa in supported_isas() {
                // SAFETY: `values` holds 70 >= width floats.
                let got = unsafe { nonzero_mask(isa, values.as_ptr(), width) };
                assert_eq!(got, want, "{} width {width}", isa.name());
            }
        }
        // SAFETY: as above.
        assert_eq!(unsafe { nonzero_mask(Isa::best(), values.as_ptr().add(6), 64) } >> 63, 1, "a NaN is not zero");
    }

    #[test]
    fn packing_pads_partial_panels_with_zeros() {
        let linears = random_mlp(&[3, 70], 2);
        let layer = PackedLinear::pack(&linears[0].0, &linears[0].1, false);
        assert_eq!((layer.panels, layer.padded_outputs()), (2, 128));
        let w = layer.weights.as_slice();
        assert_eq!(w[(3 + 1) * PANEL + 5], linears[0].0.data[69 * 3 + 1]);
        assert!(w[(3 + 1) * PANEL + 6..(3 + 2) * PANEL].iter().all(|&v| v == 0.0));
        assert_eq!(layer.weights.as_slice().as_ptr() as usize % 64, 0);
    }

    #[test]
    fn an_aligned_buffer_stays_aligned_when_cloned_and_grown() {
        let mut b = AlignedBuf::zeroed(5);
        b.as_mut_slice()[4] = 2.0;
        let c = b.clone();
        assert_eq!(c.as_slice()[4], 2.0);
        assert_eq!(c.as_slice().as_ptr() as usize % 64, 0);
        b.ensure(10_000);
        assert_eq!(b.as_slice().as_ptr() as usize % 64, 0);
        assert_eq!(b.as_slice().len(), 10_000);
    }
}
