//! The serving kernels: inference of ReLU MLPs on the host, without a tensor library, one file per
//! instruction set (as candle's `cpu/` is arranged).
//!
//! At batch 1 a decode is a chain of matrix-vector products over 3.3 MB of weights; per-op overhead
//! of a general tensor library dominates there, so serving uses these kernels.
//!
//! How they are fast:
//! - Weights are packed once, at load, into panels of [`PANEL`] output columns ([`packing`]): panel
//!   `p` holds, for each input `k`, the weights of outputs `64p .. 64p+64` contiguously and 64-byte
//!   aligned. The inner loop is one broadcast activation times contiguous vectors of weights, and a
//!   layer is one sequential stream of memory, which is what the hardware prefetcher serves best.
//! - Inputs that are exactly zero are skipped, with their weights ([`active`]). After a ReLU most
//!   activations of a trained decoder are zero (more of them in the last hidden layer than in the
//!   first), so at batch 1 a decode reads a fraction of the weights. Each kernel skips each row's
//!   own zeros, and keeps a block of weights in L1 while the rows pass over it (see each file).
//! - Large batches run the whole network on chunks of rows ([`chunk_rows_for_l2`]), so a chunk's
//!   activations stay in the core's caches while the weights stream past. Between layers they lie
//!   panel by panel ([`packing::Strides`]), so each pass of a kernel over the rows reads and writes
//!   memory in order.
//! - With a [`WorkerPool`] of several threads ([`Scratch::with_threads`]), a large batch is split
//!   into pieces of rows at tile boundaries; a small one has each layer's panels split between
//!   threads, which wait for a layer to be complete before the next. Threads claim their work
//!   piece by piece, so one that is late holds nothing up; neither split changes a single sum.
//!   Each core then reads only its share of the weights, and that share stays in its own L2 between
//!   calls.
//!
//! Every kernel sums each output as one chain over its inputs in increasing order, seeded with the
//! bias; the AVX-512 and AVX2 kernels do it with fused multiply-adds, so their results agree bit for
//! bit, as does the portable kernel on aarch64, where it fuses too. The portable kernel on x86_64
//! rounds each product (no FMA there).
//!
//! The instruction set is chosen at run time: the best this CPU supports ([`Isa::best`]), or the one
//! [`KERNEL_ENV`] names ([`Isa::from_env`]), so one binary runs on any x86_64 (and elsewhere).

use std::cell::RefCell;
use std::sync::atomic::{AtomicUsize, Ordering};

mod active;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod packing;
pub mod peak;
mod portable;
#[cfg(test)]
mod tests;

use active::ActiveInputs;
use packing::{AlignedBuf, LayerIo, PackedLinear, Strides};

use super::pool::WorkerPool;
use super::weights::HostTensor;

/// Output columns per packed weight panel: four AVX-512 vectors, eight AVX2 ones.
pub const PANEL: usize = 64;
/// Rows of a batch that go through the whole network together (a multiple of every tile height),
/// on a core with less than [`LARGE_L2_BYTES`] of L2 cache.
pub const CHUNK_ROWS: usize = 96;
/// Chunk rows on a core with at least [`LARGE_L2_BYTES`] of L2.
pub const LARGE_L2_CHUNK_ROWS: usize = 384;
/// L2 per core from which chunks are [`LARGE_L2_CHUNK_ROWS`] high.
pub const LARGE_L2_BYTES: usize = 2 << 20;
/// Batches up to this many rows split each layer's columns between threads; larger ones split rows.
pub const COLUMN_SPLIT_MAX_ROWS: usize = 48;
/// Groups of panels each layer of a column split is cut into, per thread: more than one, so that a
/// thread that is late or slow leaves some to the others.
const PANEL_GROUPS_PER_THREAD: usize = 2;
/// The environment variable that picks the serving kernel: `avx512`, `avx2` or `portable`; unset or
/// empty, the best this CPU supports.
pub const KERNEL_ENV: &str = "GRASP_POSE_GEN_KERNEL";

/// The instruction set a kernel runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2Fma,
    Portable,
}

/// A serving kernel that [`KERNEL_ENV`] asks for and this process cannot give.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KernelError {
    #[error("{}={value:?} names no serving kernel: use one of avx512, avx2, portable (or leave it unset for the best this CPU supports)", KERNEL_ENV)]
    Unknown { value: String },
    #[error(
        "{}={kernel}: this CPU does not support the {kernel} kernel (it supports {supported})",
        KERNEL_ENV
    )]
    Unsupported { kernel: &'static str, supported: String },
}

impl Isa {
    /// Every kernel, fastest first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2Fma, Isa::Portable];

    /// The fastest instruction set this CPU supports.
    pub fn best() -> Isa {
        Isa::ALL.into_iter().find(|isa| isa.is_supported()).unwrap_or(Isa::Portable)
    }

    /// The kernels this CPU can run, fastest first.
    pub fn supported() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|isa| isa.is_supported()).collect()
    }

    /// The kernel [`KERNEL_ENV`] names, or the best one where it is unset or empty.
    pub fn from_env() -> Result<Isa, KernelError> {
        let value = std::env::var_os(KERNEL_ENV).map(|v| v.to_string_lossy().into_owned());
        Isa::from_choice(value.as_deref())
    }

    /// The kernel a value of [`KERNEL_ENV`] names (None or empty: the best one), if this CPU runs it.
    pub fn from_choice(value: Option<&str>) -> Result<Isa, KernelError> {
        let value = value.map(str::trim).unwrap_or_default();
        if value.is_empty() {
            return Ok(Isa::best());
        }
        let isa = Isa::ALL
            .into_iter()
            .find(|isa| isa.name() == value)
            .ok_or_else(|| KernelError::Unknown { value: value.to_owned() })?;
        match isa.is_supported() {
            true => Ok(isa),
            false => {
                let supported =
                    Isa::supported().iter().map(|i| i.name()).collect::<Vec<_>>().join(", ");
                Err(KernelError::Unsupported { kernel: isa.name(), supported })
            }
        }
    }

    pub fn is_supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            Isa::Portable => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// Panels a row's pass over its non-zero inputs computes at once: two 64-column panels for
    /// AVX-512 (a lone one has too few FMA chains), one for the others. Column splits hand out
    /// panels in such steps.
    fn panels_per_pass(self) -> usize {
        match self {
            Isa::Avx512 => 2,
            _ => 1,
        }
    }

    /// Rows of the kernel's tiles over dense inputs (the first layer's), which share each weight
    /// they load.
    fn dense_tile_rows(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => avx512::MR,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => avx2::MR,
            _ => 1,
        }
    }

    /// Whether the kernel reads lists of each row's active inputs, or only their masks.
    fn lists_inputs(self) -> bool {
        self == Isa::Portable
    }

    /// The kernel's name, as [`KERNEL_ENV`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2Fma => "avx2",
            Isa::Portable => "portable",
        }
    }

    /// Floats in one vector register, and whether the kernel fuses multiply and add.
    pub fn lanes_and_fma(self) -> (usize, bool) {
        match self {
            Isa::Avx512 => (16, true),
            Isa::Avx2Fma => (8, true),
            Isa::Portable => (4, portable::FUSED),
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
/// `io.a` must be readable for `rows` rows of `layer.inputs` values; `io.c` must be writable for
/// `rows` rows of `layer.padded_outputs()` values, 64-byte aligned, with strides that keep the
/// alignment; no one else may access the columns of these panels meanwhile; the ISA must be
/// supported by this CPU.
unsafe fn run_panels(isa: Isa, layer: &PackedLinear, io: LayerIo, panels: std::ops::Range<usize>) {
    ACTIVE_INPUTS.with_borrow_mut(|active| {
        active.fill(isa, &io, layer.inputs, isa.lists_inputs());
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
fn run_layer(
    isa: Isa,
    layer: &PackedLinear,
    a: &[f32],
    a_strides: Strides,
    rows: usize,
    c: &mut [f32],
    c_strides: Strides,
) {
    assert!(a.len() >= a_strides.span(rows, layer.inputs), "layer input too short");
    assert!(c.len() >= c_strides.span(rows, layer.padded_outputs()), "layer output too short");
    assert!(
        (c.as_ptr() as usize).is_multiple_of(64) && c_strides.keeps_alignment(),
        "layer output unaligned"
    );
    let io = LayerIo { a: a.as_ptr(), a_strides, rows, c: c.as_mut_ptr(), c_strides };
    // SAFETY: bounds and alignment checked above; `c` is borrowed mutably, so no one else writes it.
    unsafe { run_panels(isa, layer, io, 0..layer.panels) }
}

/// A chain of dense layers (ReLU after every layer but the last).
#[derive(Debug, Clone)]
pub struct PackedMlp {
    layers: Vec<PackedLinear>,
    isa: Isa,
    chunk_rows: usize,
}

/// One thread's activation buffers.
#[derive(Debug, Default)]
struct Buffers {
    a: AlignedBuf,
    b: AlignedBuf,
}

/// What one caller brings to its decodes: activation buffers it reuses, so that serving allocates
/// nothing per call (after the first call of a size), and, made [`with_threads`](Self::with_threads),
/// worker threads that share each decode. The result does not depend on how many threads share it,
/// bit for bit: they split rows at tile boundaries or columns by panels, never a sum.
#[derive(Debug, Default)]
pub struct Scratch {
    buffers: Vec<Buffers>,
    pool: Option<WorkerPool>,
}

impl Scratch {
    /// Scratch whose decodes run on `threads` threads: the caller's and `threads - 1` workers
    /// (0 or 1: the caller's alone).
    pub fn with_threads(threads: usize) -> Scratch {
        Scratch { buffers: Vec::new(), pool: (threads > 1).then(|| WorkerPool::new(threads)) }
    }

    /// The threads each decode runs on.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, WorkerPool::threads)
    }

    /// The worker threads, for other work of the same caller that splits as a decode does.
    pub fn pool(&self) -> Option<&WorkerPool> {
        self.pool.as_ref()
    }
}

fn buffers_for(buffers: &mut Vec<Buffers>, n: usize) -> &mut [Buffers] {
    if buffers.len() < n {
        buffers.resize_with(n, Buffers::default);
    }
    &mut buffers[..n]
}

impl PackedMlp {
    /// Builds the MLP from (weight `[out, in]`, bias `[out]`) pairs, input to output, with the best
    /// instruction set of this CPU. Panics if the shapes do not chain (callers check weights first).
    pub fn new(linears: &[(HostTensor, HostTensor)]) -> Self {
        assert!(!linears.is_empty(), "an MLP has at least one layer");
        let n = linears.len();
        let layers: Vec<PackedLinear> = linears
            .iter()
            .enumerate()
            .map(|(k, (w, b))| PackedLinear::pack(w, b, k + 1 < n))
            .collect();
        for pair in layers.windows(2) {
            assert_eq!(pair[0].outputs, pair[1].inputs, "consecutive layers do not chain");
        }
        Self { layers, isa: Isa::best(), chunk_rows: chunk_rows_for_l2(l2_bytes_per_core()) }
    }

    /// The same MLP run on chunks of `rows` rows (a multiple of every tile height), for
    /// comparisons: a row's result does not depend on its chunk.
    pub fn with_chunk_rows(mut self, rows: usize) -> Self {
        assert!(
            rows > 0 && Isa::ALL.iter().all(|isa| rows.is_multiple_of(isa.dense_tile_rows())),
            "chunks of {rows} rows cut dense tiles"
        );
        self.chunk_rows = rows;
        self
    }

    /// Rows of a batch that go through the whole network together.
    pub fn chunk_rows(&self) -> usize {
        self.chunk_rows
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

    /// Runs `batch` row-major input rows, on the threads of `scratch`; writes `batch * output_dim`
    /// values to `out`.
    pub fn forward(&self, input: &[f32], batch: usize, scratch: &mut Scratch, out: &mut Vec<f32>) {
        assert_eq!(input.len(), batch * self.input_dim(), "input is not batch x input_dim");
        out.clear();
        out.resize(batch * self.output_dim(), 0.0);
        let Scratch { buffers, pool } = scratch;
        match pool {
            Some(pool) if batch > 0 && batch <= COLUMN_SPLIT_MAX_ROWS => {
                self.forward_split_columns(input, batch, pool, buffers, out)
            }
            Some(pool) if batch > 0 => self.forward_pieces(input, batch, pool, buffers, out),
            _ => self.forward_rows(input, batch, &mut buffers_for(buffers, 1)[0], out),
        }
    }

    /// Whole network, chunk by chunk, on one thread; `out` already has `rows * output_dim` values.
    fn forward_rows(&self, input: &[f32], rows: usize, bufs: &mut Buffers, out: &mut [f32]) {
        let (inputs, outputs) = (self.input_dim(), self.output_dim());
        let widest = self.widest_padded();
        let chunk = self.chunk_rows;
        bufs.a.ensure(chunk.min(rows) * widest);
        bufs.b.ensure(chunk.min(rows) * widest);
        for start in (0..rows).step_by(chunk) {
            let n = chunk.min(rows - start);
            let chunk_input = &input[start * inputs..(start + n) * inputs];
            // layer l writes buffer l % 2 and reads the other (the chunk's input for layer 0)
            for (l, layer) in self.layers.iter().enumerate() {
                let (read, write) =
                    if l % 2 == 0 { (&bufs.b, &mut bufs.a) } else { (&bufs.a, &mut bufs.b) };
                let (a, a_strides) = match l {
                    0 => (chunk_input, Strides::row_major(inputs)),
                    _ => (read.as_slice(), self.output_strides(l - 1, n)),
                };
                run_layer(
                    self.isa,
                    layer,
                    a,
                    a_strides,
                    n,
                    write.as_mut_slice(),
                    self.output_strides(l, n),
                );
            }
            let result = if self.layers.len() % 2 == 1 { &bufs.a } else { &bufs.b };
            let stride = self.layers.last().unwrap().padded_outputs();
            copy_rows(
                result.as_slice(),
                stride,
                &mut out[start * outputs..(start + n) * outputs],
                outputs,
            );
        }
    }

    /// Where layer `l` of a chunk of `rows` rows writes: panel-major for the next layer, row-major
    /// for the caller after the last.
    fn output_strides(&self, l: usize, rows: usize) -> Strides {
        match l + 1 == self.layers.len() {
            true => Strides::row_major(self.layers[l].padded_outputs()),
            false => Strides::panel_major(rows),
        }
    }

    /// Small batch: the threads claim each layer's panels a few at a time, and wait for the layer
    /// to be complete before the next reads it. A late thread finds the panels claimed and passes
    /// through ([`WorkerPool::share`]); no one waits for a thread to arrive, only for panels
    /// being computed.
    fn forward_split_columns(
        &self,
        input: &[f32],
        rows: usize,
        pool: &WorkerPool,
        buffers: &mut Vec<Buffers>,
        out: &mut [f32],
    ) {
        let widest = self.widest_padded();
        let bufs = &mut buffers_for(buffers, 1)[0];
        bufs.a.ensure(rows * widest);
        bufs.b.ensure(rows * widest);
        let buffers = [
            SharedPtr(bufs.a.as_mut_slice().as_mut_ptr()),
            SharedPtr(bufs.b.as_mut_slice().as_mut_ptr()),
        ];
        let input_ptr = SharedPtr(input.as_ptr() as *mut f32);
        let step = self.isa.panels_per_pass();
        let groups: Vec<usize> = self
            .layers
            .iter()
            .map(|l| l.panels.div_ceil(step).min(PANEL_GROUPS_PER_THREAD * pool.threads()))
            .collect();
        let claimed: Vec<AtomicUsize> = self.layers.iter().map(|_| AtomicUsize::new(0)).collect();
        let done: Vec<AtomicUsize> = self.layers.iter().map(|_| AtomicUsize::new(0)).collect();
        let job = |_: usize| {
            let mut a_strides = Strides::row_major(self.input_dim());
            let mut src = input_ptr;
            for (l, layer) in self.layers.iter().enumerate() {
                let dst = buffers[l % 2];
                let c_strides = self.output_strides(l, rows);
                let io = LayerIo { a: src.get(), a_strides, rows, c: dst.get(), c_strides };
                loop {
                    let g = claimed[l].fetch_add(1, Ordering::Relaxed);
                    if g >= groups[l] {
                        break;
                    }
                    // SAFETY: both buffers hold rows x widest floats (aligned, strides multiples of
                    // 16 floats); each group of panels of `dst` is claimed by one thread, and `src` is
                    // complete (its layer's groups are all done) and written by no one meanwhile:
                    // the layer after this one writes it only once this one is complete.
                    let steps = contiguous_part(layer.panels.div_ceil(step), groups[l], g);
                    let panels = step * steps.start..layer.panels.min(step * steps.end);
                    unsafe { run_panels(self.isa, layer, io, panels) };
                    done[l].fetch_add(1, Ordering::Release);
                }
                while done[l].load(Ordering::Acquire) < groups[l] {
                    std::hint::spin_loop();
                }
                (src, a_strides) = (dst, c_strides);
            }
        };
        pool.share(&job);
        let last = self.layers.last().unwrap();
        let result = if self.layers.len() % 2 == 1 { bufs.a.as_slice() } else { bufs.b.as_slice() };
        copy_rows(result, last.padded_outputs(), out, last.outputs);
    }

    /// Larger batch: the rows are cut into pieces that the threads claim one at a time and run
    /// through the whole network, so a thread that is late (asleep, or not scheduled) leaves its
    /// pieces to the others instead of holding them up ([`WorkerPool::share`]). A row's sums do not
    /// depend on the piece it is in; pieces start at multiples of the dense tile height, so that
    /// the first layer runs whole tiles.
    fn forward_pieces(
        &self,
        input: &[f32],
        rows: usize,
        pool: &WorkerPool,
        buffers: &mut Vec<Buffers>,
        out: &mut [f32],
    ) {
        let (inputs, outputs) = (self.input_dim(), self.output_dim());
        let piece = piece_rows(rows, pool.threads(), self.isa.dense_tile_rows(), self.chunk_rows);
        let pieces = rows.div_ceil(piece);
        let next = AtomicUsize::new(0);
        let bufs_ptr = SharedPtr(buffers_for(buffers, pool.threads()).as_mut_ptr());
        let out_ptr = SharedPtr(out.as_mut_ptr());
        let job = |t: usize| loop {
            let p = next.fetch_add(1, Ordering::Relaxed);
            if p >= pieces {
                return;
            }
            let range = p * piece..((p + 1) * piece).min(rows);
            // SAFETY: thread t alone uses bufs[t]; each piece is claimed by one thread, pieces are
            // disjoint, and `out` holds rows x outputs floats.
            let (mine, out_rows) = unsafe {
                let mine = &mut *bufs_ptr.get().add(t);
                let out_rows = std::slice::from_raw_parts_mut(
                    out_ptr.get().add(range.start * outputs),
                    range.len() * outputs,
                );
                (mine, out_rows)
            };
            self.forward_rows(
                &input[range.start * inputs..range.end * inputs],
                range.len(),
                mine,
                out_rows,
            );
        };
        pool.share(&job);
    }
}

/// The chunk height for a core with `l2_bytes` of L2 cache (None: unknown). Every chunk streams all
/// the weights past its rows (3.3 MB for cvae_02_3, more than one core's L2 holds), so taller chunks
/// stream them fewer times, as long as a chunk's activations come back from the caches in time.
/// With 2 MB of L2 (the Emerald Rapids Xeons) and panel-major activations, 384 rows beat 192 and
/// match 288 or 512 (docs/benchmarks/2026-12-21.md); cores with less (Zen 3: 512 KB) use 96.
pub fn chunk_rows_for_l2(l2_bytes: Option<usize>) -> usize {
    match l2_bytes {
        Some(bytes) if bytes >= LARGE_L2_BYTES => LARGE_L2_CHUNK_ROWS,
        _ => CHUNK_ROWS,
    }
}

/// One core's L2 cache, as CPUID reports it (leaf 0x8000_0006, which AMD and Intel both fill).
#[cfg(target_arch = "x86_64")]
pub fn l2_bytes_per_core() -> Option<usize> {
    use std::arch::x86_64::__cpuid;
    // leaf 0x8000_0000 gives the highest extended leaf
    if __cpuid(0x8000_0000).eax < 0x8000_0006 {
        return None;
    }
    let kib = (__cpuid(0x8000_0006).ecx >> 16) as usize;
    (kib > 0).then_some(kib << 10)
}

/// One core's L2 cache: not read on this architecture.
#[cfg(not(target_arch = "x86_64"))]
pub fn l2_bytes_per_core() -> Option<usize> {
    None
}

/// Rows a piece of a shared decode has at least, where the batch allows. Every piece streams all
/// the weights, which do not fit in one core's L2, so small pieces (a batch of 10 objects cut in
/// eight) paid that stream for too few rows.
const MIN_PIECE_ROWS: usize = 48;

/// Rows of each piece of a shared decode: as many pieces as threads, up to four a thread for large
/// batches (a thread that falls behind is made up for), rounded up to whole tiles. A piece has at
/// least [`MIN_PIECE_ROWS`] and at least half a chunk's rows where the batch allows: a piece runs as
/// chunks of its own, each streaming all the weights, so pieces far shorter than a chunk throw away
/// what tall chunks gain (docs/benchmarks/2026-12-21.md).
fn piece_rows(rows: usize, threads: usize, tile: usize, chunk_rows: usize) -> usize {
    let least = MIN_PIECE_ROWS.max(chunk_rows / 2);
    let pieces = threads * (rows / (threads * least)).clamp(1, 4);
    rows.div_ceil(pieces).div_ceil(tile) * tile
}

/// The `t`-th of `parts` near-equal contiguous shares of `0..n`.
fn contiguous_part(n: usize, parts: usize, t: usize) -> std::ops::Range<usize> {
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
