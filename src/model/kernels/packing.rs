//! Weights packed once, at load, into aligned panels; the buffers the kernels read and write.

use super::PANEL;
use crate::model::weights::HostTensor;

/// A float buffer whose first element is 64-byte aligned (one cache line, one AVX-512 vector), so
/// no vector load or store straddles two cache lines.
#[derive(Default)]
pub(super) struct AlignedBuf {
    raw: Vec<f32>,
    start: usize,
    len: usize,
}

const ALIGN_FLOATS: usize = 16;

impl AlignedBuf {
    pub(super) fn zeroed(len: usize) -> Self {
        let mut buf = Self::default();
        buf.ensure(len);
        buf
    }

    /// Makes room for `len` floats; the contents are unspecified afterwards (callers write first).
    pub(super) fn ensure(&mut self, len: usize) {
        if self.raw.len() < self.start + len || self.raw.is_empty() {
            self.raw = vec![0.0; len + ALIGN_FLOATS];
            let misalignment =
                (self.raw.as_ptr() as usize / std::mem::size_of::<f32>()) % ALIGN_FLOATS;
            self.start = (ALIGN_FLOATS - misalignment) % ALIGN_FLOATS;
        }
        self.len = len;
    }

    pub(super) fn as_slice(&self) -> &[f32] {
        &self.raw[self.start..self.start + self.len]
    }

    pub(super) fn as_mut_slice(&mut self) -> &mut [f32] {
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
pub(super) struct PackedLinear {
    pub(super) inputs: usize,
    pub(super) outputs: usize,
    pub(super) panels: usize,
    pub(super) relu: bool,
    /// `panels x inputs x PANEL`; columns past `outputs` are zero.
    pub(super) weights: AlignedBuf,
    /// `panels x PANEL`, zero-padded.
    pub(super) bias: AlignedBuf,
}

impl PackedLinear {
    /// Packs a PyTorch Linear (weight `[out, in]`, bias `[out]`).
    pub(super) fn pack(weight: &HostTensor, bias: &HostTensor, relu: bool) -> Self {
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
    pub(super) fn padded_outputs(&self) -> usize {
        self.panels * PANEL
    }
}

/// Where the values of an activation matrix lie: row `r`, column `j` at
/// `panel * (j / PANEL) + row * r + j % PANEL` floats from its start.
///
/// A caller's input and the last layer's output are row-major. Between layers the rows of each
/// panel lie one after the other ([`Strides::panel_major`]): a kernel passes over every row of a
/// panel (or of a block of inputs, which is one panel of the layer before) in turn, and so reads and
/// writes memory in order, within a few pages, where row-major rows 4 KB apart (1,024 columns) each
/// took another page and defeated the prefetchers (docs/benchmarks/2026-12-21.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Strides {
    pub(super) panel: usize,
    pub(super) row: usize,
}

impl Strides {
    /// Rows of `width` floats, one after the other.
    pub(super) fn row_major(width: usize) -> Self {
        Strides { panel: PANEL, row: width }
    }

    /// Each panel's `rows` rows of [`PANEL`] floats, one after the other, panel after panel.
    pub(super) fn panel_major(rows: usize) -> Self {
        Strides { panel: rows * PANEL, row: PANEL }
    }

    #[inline(always)]
    pub(super) fn offset(self, r: usize, j: usize) -> usize {
        self.panel * (j / PANEL) + self.row * r + j % PANEL
    }

    /// Floats a matrix of `rows` rows and `columns` columns spans.
    pub(super) fn span(self, rows: usize, columns: usize) -> usize {
        self.offset(rows - 1, columns - 1) + 1
    }

    /// Whether every panel row starts 64-byte aligned where the matrix does.
    pub(super) fn keeps_alignment(self) -> bool {
        self.panel.is_multiple_of(16) && self.row.is_multiple_of(16)
    }
}

/// Where one layer reads and writes: `rows` rows of `a` (the first `inputs` values of each used)
/// into `rows` rows of `c` (full panels written).
#[derive(Clone, Copy)]
pub(super) struct LayerIo {
    pub(super) a: *const f32,
    pub(super) a_strides: Strides,
    pub(super) rows: usize,
    pub(super) c: *mut f32,
    pub(super) c_strides: Strides,
}

impl LayerIo {
    /// Row `r`'s inputs from `j` on (to the end of `j`'s panel).
    #[inline(always)]
    pub(super) unsafe fn input(&self, r: usize, j: usize) -> *const f32 {
        self.a.add(self.a_strides.offset(r, j))
    }

    /// Row `r`'s outputs of panel `p`.
    #[inline(always)]
    pub(super) unsafe fn output(&self, r: usize, p: usize) -> *mut f32 {
        self.c.add(self.c_strides.offset(r, p * PANEL))
    }
}
