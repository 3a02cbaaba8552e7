//! The fast trainer: forward and backward passes of the ReLU-MLP CVAEs written out by hand over
//! the `gemm` crate (the matrix kernel candle itself uses), with a fused Adam.
//!
//! candle's autograd is the reference ([`super::cvae`]); this engine computes the same loss and the
//! same gradients (a test checks them against candle's to 1e-4) without the per-op allocations that
//! make candle's backward pass and optimiser step an order of magnitude slower at batch 64.
//! It draws its randomness in the same order as the candle model, so both start from the same
//! weights for a seed. BatchNorm and dropout (cvae_03) are left to the candle engine.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use super::arch::ArchSpec;
use super::pool::WorkerPool;
use super::weights::{HostTensor, NamedTensors};
use crate::locks::lock_unpoisoned;

/// `dst[m, n] (+)= lhs[m, k] * rhs[k, n]` with arbitrary strides (rs: row stride, cs: column stride).
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) {
    check_bounds(m, n, k, dst, lhs, rhs);
    // SAFETY: bounds checked above; dst does not alias lhs or rhs (distinct borrows).
    unsafe { gemm_columns(m, n, k, (dst.as_mut_ptr(), n), accumulate, lhs, rhs, 0..n) }
}

/// The asserts that keep every index gemm computes from the strides inside the slices.
fn check_bounds(
    m: usize,
    n: usize,
    k: usize,
    dst: &[f32],
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) {
    let ((l, l_rs, l_cs), (r, r_rs, r_cs)) = (lhs, rhs);
    assert!(dst.len() >= m * n);
    assert!(m == 0 || k == 0 || l.len() > (m - 1) * l_rs + (k - 1) * l_cs);
    assert!(k == 0 || n == 0 || r.len() > (k - 1) * r_rs + (n - 1) * r_cs);
}

/// Columns `cols` of `dst[m, n] (+)= lhs rhs`, on this thread (`dst` is a pointer and its row stride).
///
/// # Safety
/// [`check_bounds`] must hold for the whole product, `dst` must not alias `lhs` or `rhs`, and no one
/// else may access these columns of `dst` meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_columns(
    m: usize,
    n: usize,
    k: usize,
    dst: (*mut f32, usize),
    accumulate: bool,
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
    cols: std::ops::Range<usize>,
) {
    let ((l, l_rs, l_cs), (r, r_rs, r_cs)) = (lhs, rhs);
    debug_assert!(cols.end <= n);
    gemm::gemm(
        m,
        cols.len(),
        k,
        dst.0.add(cols.start),
        1,
        dst.1 as isize,
        accumulate,
        l.as_ptr(),
        l_cs as isize,
        l_rs as isize,
        r.as_ptr().add(cols.start * r_cs),
        r_cs as isize,
        r_rs as isize,
        if accumulate { 1.0 } else { 0.0 },
        1.0,
        // one thread: `matmul_columns` shares products between threads a level up
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// The fewest output columns worth a thread of their own in one product.
const MIN_SPLIT_COLUMNS: usize = 32;

/// Where the products of a pass run: on this thread alone, or with their output columns split
/// between the threads of a pool.
///
/// Splitting by columns changes no bit of the result: every output element is still one dot
/// product summed in the same order (the kernel blocks the inner dimension by its length alone),
/// so training gives the same weights on any number of threads (a test checks it).
#[derive(Clone, Copy)]
struct Threads<'a> {
    pool: Option<&'a WorkerPool>,
}

impl Threads<'_> {
    fn count(&self) -> usize {
        self.pool.map_or(1, WorkerPool::threads)
    }
}

/// A pointer into a matrix that threads write disjoint columns of.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: each thread given a SharedMut writes only its own columns (see `matmul_columns`).
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// As [`matmul`] with `rhs` [k, n] and `dst` [m, n] (row stride n), the n columns cut between the
/// threads.
#[allow(clippy::too_many_arguments)]
fn matmul_columns(
    threads: Threads,
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) {
    let parts = threads.count().min(n / MIN_SPLIT_COLUMNS).max(1);
    let pool = match threads.pool {
        Some(pool) if parts > 1 => pool,
        _ => return matmul(m, n, k, dst, accumulate, lhs, rhs),
    };
    check_bounds(m, n, k, dst, lhs, rhs);
    // whole AVX-512 vectors per part, except the last
    let per = n.div_ceil(parts).next_multiple_of(16);
    let d = SharedMut(dst.as_mut_ptr());
    pool.run(&|t| {
        let first = t * per;
        if first < n {
            #[allow(clippy::redundant_locals)]
            // moves the whole SharedMut (Sync) into the closure, not its raw pointer field
            let d = d;
            // SAFETY: bounds checked above for the whole product; this part writes dst columns
            // first..first + per only, which no other part touches, and dst does not alias lhs or rhs.
            unsafe {
                gemm_columns(m, n, k, (d.0, n), accumulate, lhs, rhs, first..(first + per).min(n))
            }
        }
    });
}

/// One Linear layer: parameters, the batch's gradient and Adam moments.
struct Dense {
    inputs: usize,
    outputs: usize,
    weight: Vec<f32>, // [out, in]
    bias: Vec<f32>,
    grad_weight: Vec<f32>,
    grad_bias: Vec<f32>,
    moments: [Vec<f32>; 4], // m_w, v_w, m_b, v_b
}

impl Dense {
    fn new(weight: &HostTensor, bias: &HostTensor) -> Dense {
        let (outputs, inputs) = (weight.shape[0], weight.shape[1]);
        Dense {
            inputs,
            outputs,
            weight: weight.data.clone(),
            bias: bias.data.clone(),
            grad_weight: vec![0.0; weight.data.len()],
            grad_bias: vec![0.0; outputs],
            moments: [
                vec![0.0; weight.data.len()],
                vec![0.0; weight.data.len()],
                vec![0.0; outputs],
                vec![0.0; outputs],
            ],
        }
    }

    /// y[rows, out] = x[rows, in] W^T + bias
    fn forward(&self, x: &[f32], rows: usize, y: &mut [f32], threads: Threads) {
        for row in y.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias);
        }
        matmul_columns(
            threads,
            rows,
            self.outputs,
            self.inputs,
            y,
            true,
            (x, self.inputs, 1),
            (&self.weight, 1, self.inputs),
        );
    }

    /// dx[rows, in] = dy[rows, out] W
    fn input_gradient(&self, dy: &[f32], rows: usize, dx: &mut [f32], threads: Threads) {
        matmul_columns(
            threads,
            rows,
            self.inputs,
            self.outputs,
            dx,
            false,
            (dy, self.outputs, 1),
            (&self.weight, self.inputs, 1),
        );
    }

    /// The batch's dW = dy^T x and db = sum of dy's rows (in row order).
    fn parameter_gradient(&mut self, x: &[f32], dy: &[f32], batch: usize) {
        matmul(
            self.outputs,
            self.inputs,
            batch,
            &mut self.grad_weight,
            false,
            (dy, 1, self.outputs),
            (x, self.inputs, 1),
        );
        self.grad_bias.iter_mut().for_each(|g| *g = 0.0);
        for row in dy.chunks_exact(self.outputs) {
            self.grad_bias.iter_mut().zip(row).for_each(|(g, d)| *g += d);
        }
    }

    /// One Adam update with the gradient of the last backward pass.
    fn adam_update(&mut self, a: &Adam, scale_m: f32, scale_v: f32) {
        let [mw, vw, mb, vb] = &mut self.moments;
        adam_update(&mut self.weight, &self.grad_weight, mw, vw, a, scale_m, scale_v);
        adam_update(&mut self.bias, &self.grad_bias, mb, vb, a, scale_m, scale_v);
    }
}

/// The record of one batch's pass through a ReLU MLP, kept for the backward pass and the weight
/// gradients.
#[derive(Default)]
struct Tape {
    /// values[k]: the input of layer k (post-ReLU), [batch, inputs of k]; the last entry is the
    /// MLP's output.
    values: Vec<Vec<f32>>,
    /// grads[k]: the loss gradient at layer k's output (before its ReLU), [batch, outputs of k].
    grads: Vec<Vec<f32>>,
}

impl Tape {
    /// Sizes the buffers for `batch` rows through `layers`.
    fn size_for(&mut self, layers: &[Dense], batch: usize) {
        let n = layers.len();
        self.values.resize_with(n + 1, Vec::new);
        self.grads.resize_with(n, Vec::new);
        for (k, l) in layers.iter().enumerate() {
            self.values[k].resize(batch * l.inputs, 0.0);
            self.grads[k].resize(batch * l.outputs, 0.0);
        }
        self.values[n].resize(batch * layers[n - 1].outputs, 0.0);
    }

    /// Forward pass of `rows` rows from values[0]; fills every later value.
    fn forward(&mut self, layers: &[Dense], rows: usize, threads: Threads) {
        for (k, layer) in layers.iter().enumerate() {
            let (done, rest) = self.values.split_at_mut(k + 1);
            layer.forward(&done[k], rows, &mut rest[0], threads);
            if k + 1 < layers.len() {
                rest[0].iter_mut().for_each(|v| *v = v.max(0.0));
            }
        }
    }

    /// Backward pass from the gradient at the output (the last grads entry, filled by the
    /// caller): fills every layer's output gradient, and returns the gradient of the MLP's input
    /// when `input_gradient` asks for it (the decoder's feeds the encoder; the encoder's would go
    /// nowhere).
    fn backward(
        &mut self,
        layers: &[Dense],
        rows: usize,
        input_gradient: bool,
        threads: Threads,
    ) -> Vec<f32> {
        for k in (1..layers.len()).rev() {
            let (below, here) = self.grads.split_at_mut(k);
            let dx = &mut below[k - 1];
            layers[k].input_gradient(&here[0], rows, dx, threads);
            // ReLU: the stored input of layer k is post-ReLU, so zero where it is zero
            dx.iter_mut().zip(&self.values[k]).for_each(|(g, a)| {
                if *a <= 0.0 {
                    *g = 0.0
                }
            });
        }
        let mut dx = Vec::new();
        if input_gradient {
            dx.resize(rows * layers[0].inputs, 0.0);
            layers[0].input_gradient(&self.grads[0], rows, &mut dx, threads);
        }
        dx
    }
}

/// Adam's settings (as candle's AdamW with no weight decay).
#[derive(Debug, Clone, Copy)]
pub struct Adam {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Adam {
    pub fn with_lr(lr: f64) -> Adam {
        Adam { lr: lr as f32, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

fn adam_update(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    a: &Adam,
    scale_m: f32,
    scale_v: f32,
) {
    for (((pi, &gi), mi), vi) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *mi = a.beta1 * *mi + (1.0 - a.beta1) * gi;
        *vi = a.beta2 * *vi + (1.0 - a.beta2) * gi * gi;
        *pi -= a.lr * (*mi * scale_m) / ((*vi * scale_v).sqrt() + a.eps);
    }
}

/// The whole CVAE with its optimiser state.
pub struct NativeCvae {
    pub arch: ArchSpec,
    encoder: Vec<Dense>,
    decoder: Vec<Dense>,
    encoder_tape: Tape,
    decoder_tape: Tape,
    /// The reparameterisation noise of the last batch, [batch, latent].
    eps: Vec<f32>,
    adam: Adam,
    step_count: i32,
    /// The prior-coverage term, when training with one.
    coverage: Option<Coverage>,
    /// The decoded prior candidates of the last batch (values only).
    prior_tape: Tape,
    /// Shares each product, and then the layers' gradients, between threads (None: one thread).
    pool: Option<WorkerPool>,
}

/// Summed loss terms of one batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchLoss {
    pub reconstruction: f32,
    pub kl: f32,
    /// Squared error of each row's nearest prior candidate, summed (0 without [`Coverage`]).
    pub coverage: f32,
}

/// The prior-coverage term of the loss: for every row, `candidates` latents are drawn from the
/// prior N(0, I) and decoded with the row's condition, and the decode nearest the row's hand (in
/// standardised units) is pulled toward it, weighted by `weight`.
///
/// Why: the dissertation's loss trains the decoder only on latents from the encoder, so nothing
/// asks that K draws from the prior land near every way of holding an object, which is what a
/// best-of-K figure (and a planner choosing among K grasps) needs. This term asks exactly that,
/// as implicit maximum likelihood estimation does; the encoder and the KL term are unchanged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    pub candidates: usize,
    pub weight: f32,
}

/// An architecture the native engine cannot train.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NativeError {
    #[error("{arch}: the native engine has no BatchNorm or dropout; use --engine candle")]
    BatchNormOrDropout { arch: String },
}

impl NativeCvae {
    /// Builds the engine from PyTorch-named weights. Refuses BatchNorm/dropout architectures.
    pub fn new(
        arch: &ArchSpec,
        w: &NamedTensors,
        adam: Adam,
        threads: usize,
    ) -> Result<NativeCvae, NativeError> {
        if arch.batch_norm || arch.dropout > 0.0 {
            return Err(NativeError::BatchNormOrDropout { arch: arch.name.clone() });
        }
        let mlp = |net: &str, count: usize| -> Vec<Dense> {
            (0..count)
                .map(|k| {
                    let i = arch.linear_index(k);
                    Dense::new(&w[&format!("{net}.{i}.weight")], &w[&format!("{net}.{i}.bias")])
                })
                .collect()
        };
        let pool = (threads > 1).then(|| WorkerPool::new(threads));
        Ok(NativeCvae {
            arch: arch.clone(),
            encoder: mlp("encoder", arch.encoder_linears().len()),
            decoder: mlp("decoder", arch.decoder_linears().len()),
            encoder_tape: Tape::default(),
            decoder_tape: Tape::default(),
            eps: Vec::new(),
            adam,
            step_count: 0,
            coverage: None,
            prior_tape: Tape::default(),
            pool,
        })
    }

    /// Adds the prior-coverage term to the training loss (validation is unchanged).
    pub fn with_coverage(mut self, coverage: Option<Coverage>) -> NativeCvae {
        self.coverage = coverage.filter(|c| c.candidates > 0);
        self
    }

    pub fn weights(&self) -> NamedTensors {
        self.named(|l| (&l.weight, &l.bias))
    }

    /// Runs `f` on every thread this engine computes on (to set per-thread floating-point modes).
    pub fn on_every_thread(&self, f: &(dyn Fn() + Sync)) {
        match &self.pool {
            Some(pool) => pool.run(&|_| f()),
            None => f(),
        }
    }

    /// Weight and bias tensors of every layer, PyTorch-named, as `pick` chooses them.
    fn named(&self, pick: impl Fn(&Dense) -> (&Vec<f32>, &Vec<f32>)) -> NamedTensors {
        let mut out = NamedTensors::new();
        for (name, net) in [("encoder", &self.encoder), ("decoder", &self.decoder)] {
            for (k, l) in net.iter().enumerate() {
                let i = self.arch.linear_index(k);
                let (w, b) = pick(l);
                out.insert(
                    format!("{name}.{i}.weight"),
                    HostTensor::new(vec![l.outputs, l.inputs], w.clone()),
                );
                out.insert(format!("{name}.{i}.bias"), HostTensor::new(vec![l.outputs], b.clone()));
            }
        }
        out
    }

    /// Forward pass of a batch (`hand` [b, 114], `cond` [b, 30], standardised), with noise drawn
    /// from `rng` as the candle model draws it; fills the tapes and returns the summed loss.
    fn forward(
        &mut self,
        hand: &[f32],
        cond: &[f32],
        batch: usize,
        training: bool,
        rng: &mut ChaCha8Rng,
    ) -> BatchLoss {
        let (hd, cd, l) = (self.arch.hand_dim, self.arch.condition_dim, self.arch.latent_dim);
        self.eps.clear();
        self.eps.extend((0..batch * l).map(|_| -> f32 { StandardNormal.sample(rng) }));
        let coverage = self.coverage.filter(|_| training);
        let coverage_rows = if coverage.is_some() { batch } else { 0 };
        let threads = Threads { pool: self.pool.as_ref() };
        let (enc, dec) = (&mut self.encoder_tape, &mut self.decoder_tape);
        enc.size_for(&self.encoder, batch);
        dec.size_for(&self.decoder, batch + coverage_rows);
        if self.arch.encoder_sees_condition {
            interleave_into(&mut enc.values[0], hand, hd, cond, cd);
        } else {
            enc.values[0].copy_from_slice(hand);
        }
        enc.forward(&self.encoder, batch, threads);
        let enc_out = &enc.values[self.encoder.len()];
        let dec_in = &mut dec.values[0];
        let mut kl = 0f32;
        for b in 0..batch {
            for j in 0..l {
                let (mu, lv) = (enc_out[b * 2 * l + j], enc_out[b * 2 * l + l + j]);
                dec_in[b * (l + cd) + j] = mu + (0.5 * lv).exp() * self.eps[b * l + j];
                kl += 1.0 + lv - mu * mu - lv.exp();
            }
            dec_in[b * (l + cd) + l..(b + 1) * (l + cd)]
                .copy_from_slice(&cond[b * cd..(b + 1) * cd]);
        }
        // The chosen candidates join the decoder's batch and are decoded again there (1/K of the
        // candidates' work): simpler than copying every layer's values of the chosen rows.
        if let Some(c) = coverage {
            nearest_prior_candidates(
                &self.decoder,
                &mut self.prior_tape,
                c.candidates,
                hand,
                cond,
                batch,
                threads,
                rng,
                &mut dec.values[0][batch * (l + cd)..],
            );
        }
        dec.forward(&self.decoder, batch + coverage_rows, threads);
        let decoded = &dec.values[self.decoder.len()];
        BatchLoss {
            reconstruction: squared_distance(&decoded[..batch * hd], hand),
            kl: -0.5 * kl,
            coverage: squared_distance(&decoded[batch * hd..], hand),
        }
    }

    /// The backward pass of the last forward pass to every layer's output gradient.
    fn backward(&mut self, hand: &[f32], batch: usize, beta: f32) {
        let (cd, l) = (self.arch.condition_dim, self.arch.latent_dim);
        let threads = Threads { pool: self.pool.as_ref() };
        let (enc, dec) = (&mut self.encoder_tape, &mut self.decoder_tape);
        let (n_enc, n_dec) = (self.encoder.len(), self.decoder.len());
        let (decoded, grad_out) = (&dec.values[n_dec], &mut dec.grads[n_dec - 1]);
        let hd = self.arch.hand_dim;
        // the posterior rows, then (when training with coverage) each row's nearest prior candidate
        let decoded_rows = decoded.len() / hd;
        let coverage_weight = self.coverage.map_or(0.0, |c| c.weight);
        for (i, (g, r)) in grad_out.chunks_exact_mut(hd).zip(decoded.chunks_exact(hd)).enumerate() {
            let (truth, w) = if i < batch { (i, 1.0) } else { (i - batch, coverage_weight) };
            for ((g, r), x) in g.iter_mut().zip(r).zip(&hand[truth * hd..(truth + 1) * hd]) {
                *g = 2.0 * w * (r - x);
            }
        }
        let grad_dec_in = dec.backward(&self.decoder, decoded_rows, true, threads);
        let (enc_out, grad_enc_out) = (&enc.values[n_enc], &mut enc.grads[n_enc - 1]);
        for b in 0..batch {
            for j in 0..l {
                let (mu, lv) = (enc_out[b * 2 * l + j], enc_out[b * 2 * l + l + j]);
                let dz = grad_dec_in[b * (l + cd) + j];
                grad_enc_out[b * 2 * l + j] = dz + beta * mu;
                grad_enc_out[b * 2 * l + l + j] = dz * self.eps[b * l + j] * 0.5 * (0.5 * lv).exp()
                    - 0.5 * beta * (1.0 - lv.exp());
            }
        }
        enc.backward(&self.encoder, batch, false, threads);
    }

    /// Every layer's weight gradient over the batch of the last backward pass, each followed by
    /// its Adam update when `adam` gives the bias corrections (while the gradient is still in
    /// cache); layers run side by side on the pool.
    fn parameter_gradients(&mut self, adam: Option<(f32, f32)>) {
        let a = self.adam;
        let mut tasks: Vec<(&mut Dense, &[f32], &[f32])> = Vec::new();
        for (layers, tape) in
            [(&mut self.encoder, &self.encoder_tape), (&mut self.decoder, &self.decoder_tape)]
        {
            for (k, layer) in layers.iter_mut().enumerate() {
                tasks.push((layer, &tape.values[k][..], &tape.grads[k][..]));
            }
        }
        // largest first, so that the threads end at about the same time
        tasks.sort_by_key(|(l, _, _)| std::cmp::Reverse(l.weight.len()));
        let work = |(layer, x, dy): (&mut Dense, &[f32], &[f32])| {
            // the decoder's tape holds the coverage rows too
            layer.parameter_gradient(x, dy, dy.len() / layer.outputs);
            if let Some((scale_m, scale_v)) = adam {
                layer.adam_update(&a, scale_m, scale_v);
            }
        };
        match &self.pool {
            Some(pool) => {
                // each thread takes the next task left until none is
                let (tasks, next) =
                    (tasks.into_iter().map(Mutex::new).collect::<Vec<_>>(), AtomicUsize::new(0));
                pool.run(&|_| {
                    while let Some(task) = tasks.get(next.fetch_add(1, Ordering::Relaxed)) {
                        let mut task = lock_unpoisoned(task);
                        let (layer, x, dy) = &mut *task;
                        work((&mut **layer, *x, *dy));
                    }
                });
            }
            None => tasks.into_iter().for_each(work),
        }
    }

    /// Loss and reconstruction of a batch without touching the gradients (validation).
    pub fn evaluate(
        &mut self,
        hand: &[f32],
        cond: &[f32],
        batch: usize,
        rng: &mut ChaCha8Rng,
    ) -> (BatchLoss, Vec<f32>) {
        let loss = self.forward(hand, cond, batch, false, rng);
        let n = self.decoder.len();
        (loss, self.decoder_tape.values[n][..batch * self.arch.hand_dim].to_vec())
    }

    /// Forward and backward pass of one batch; leaves the gradients in the layers (for the tests
    /// that compare them with candle's; training takes [`step`](Self::step)).
    #[cfg(test)]
    pub fn forward_backward(
        &mut self,
        hand: &[f32],
        cond: &[f32],
        batch: usize,
        beta: f32,
        rng: &mut ChaCha8Rng,
    ) -> BatchLoss {
        let loss = self.forward(hand, cond, batch, true, rng);
        self.backward(hand, batch, beta);
        self.parameter_gradients(None);
        loss
    }

    /// Adam's bias corrections for the next step (counts the step).
    fn next_bias_corrections(&mut self) -> (f32, f32) {
        self.step_count += 1;
        let a = self.adam;
        (1.0 / (1.0 - a.beta1.powi(self.step_count)), 1.0 / (1.0 - a.beta2.powi(self.step_count)))
    }

    /// One training step: forward, backward, and each layer's gradient followed at once by its
    /// Adam update.
    pub fn step(
        &mut self,
        hand: &[f32],
        cond: &[f32],
        batch: usize,
        beta: f32,
        rng: &mut ChaCha8Rng,
    ) -> BatchLoss {
        let corrections = self.next_bias_corrections();
        let loss = self.forward(hand, cond, batch, true, rng);
        self.backward(hand, batch, beta);
        self.parameter_gradients(Some(corrections));
        loss
    }

    /// The gradient of every parameter after the last backward pass, PyTorch-named (for tests).
    #[cfg(test)]
    pub fn gradients(&self) -> NamedTensors {
        self.named(|l| (&l.grad_weight, &l.grad_bias))
    }
}

/// For each of the `batch` rows, decodes `candidates` prior latents with the row's condition and
/// writes the decoder input of the one nearest the row's hand into `chosen` ([batch, latent +
/// condition]). Latents are drawn row by row, candidate by candidate, from `rng`.
#[allow(clippy::too_many_arguments)]
fn nearest_prior_candidates(
    decoder: &[Dense],
    tape: &mut Tape,
    candidates: usize,
    hand: &[f32],
    cond: &[f32],
    batch: usize,
    threads: Threads,
    rng: &mut ChaCha8Rng,
    chosen: &mut [f32],
) {
    let (width, cd) = (decoder[0].inputs, cond.len() / batch);
    let (l, hd) = (width - cd, hand.len() / batch);
    let rows = batch * candidates;
    tape.size_for(decoder, rows);
    for (i, input) in tape.values[0].chunks_exact_mut(width).enumerate() {
        input[..l].iter_mut().for_each(|z| *z = StandardNormal.sample(rng));
        let b = i / candidates;
        input[l..].copy_from_slice(&cond[b * cd..(b + 1) * cd]);
    }
    tape.forward(decoder, rows, threads);
    let decoded = &tape.values[decoder.len()];
    for b in 0..batch {
        let truth = &hand[b * hd..(b + 1) * hd];
        let distance = |k: usize| {
            squared_distance(
                &decoded[(b * candidates + k) * hd..(b * candidates + k + 1) * hd],
                truth,
            )
        };
        // the first of equally near candidates, so that the choice never depends on sort order
        let (nearest, _) = (0..candidates)
            .map(|k| (k, distance(k)))
            .fold((0, f32::INFINITY), |best, c| if c.1 < best.1 { c } else { best });
        let row = b * candidates + nearest;
        chosen[b * width..(b + 1) * width]
            .copy_from_slice(&tape.values[0][row * width..(row + 1) * width]);
    }
}

/// Summed squared differences of `a` and `b`, over the shorter of the two.
fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum()
}

/// Rows of `a` [rows, wa] and `b` [rows, wb] side by side into `out` [rows, wa + wb].
fn interleave_into(out: &mut [f32], a: &[f32], wa: usize, b: &[f32], wb: usize) {
    for ((row, ra), rb) in
        out.chunks_exact_mut(wa + wb).zip(a.chunks_exact(wa)).zip(b.chunks_exact(wb))
    {
        row[..wa].copy_from_slice(ra);
        row[wa..].copy_from_slice(rb);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::cvae::{initial_weights, loss, Cvae, Mode};
    use candle_core::{Device, Tensor};
    use rand::SeedableRng;

    fn random(rows: usize, cols: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..rows * cols).map(|_| StandardNormal.sample(&mut rng)).collect()
    }

    /// Gradients of the native engine equal candle's autograd gradients for the same batch and noise
    /// (with the coverage term, of the same loss on the decodes of the prior candidates it chose).
    fn compare_with_candle(arch_name: &str, batch: usize, coverage: Option<Coverage>) {
        let arch = ArchSpec::named(arch_name, 16).unwrap();
        let w = initial_weights(&arch, &mut ChaCha8Rng::seed_from_u64(3));
        let (x, c) = (random(batch, 114, 4), random(batch, 30, 5));
        let mut native =
            NativeCvae::new(&arch, &w, Adam::with_lr(1e-3), 2).unwrap().with_coverage(coverage);
        let ours = native.forward_backward(&x, &c, batch, 1.0, &mut ChaCha8Rng::seed_from_u64(6));

        let dev = Device::Cpu;
        let mut reference = Cvae::from_weights(&arch, &w, &dev).unwrap();
        let xt = Tensor::from_vec(x.clone(), (batch, 114), &dev).unwrap();
        let ct = Tensor::from_vec(c.clone(), (batch, 30), &dev).unwrap();
        let out =
            reference.forward(&xt, &ct, Mode::Train, &mut ChaCha8Rng::seed_from_u64(6)).unwrap();
        let terms = loss(&out, &xt, 1.0).unwrap();
        let close = |a: f32, b: f32| (a - b).abs() < 1e-3 * a.abs().max(1.0);
        assert!(close(terms.reconstruction, ours.reconstruction));
        assert!(close(terms.kl, ours.kl));
        let mut total = terms.total;
        if let Some(cov) = coverage {
            let chosen = chosen_prior_latents(&native, &x, batch);
            let decoded = reference
                .decode(
                    &Tensor::from_vec(chosen, (batch, 16), &dev).unwrap(),
                    &ct,
                    Mode::Train,
                    &mut ChaCha8Rng::seed_from_u64(0),
                )
                .unwrap();
            let squared = (decoded - &xt).unwrap().sqr().unwrap().sum_all().unwrap();
            assert!(close(squared.to_scalar::<f32>().unwrap(), ours.coverage));
            total = (total + (squared * cov.weight as f64).unwrap()).unwrap();
        }
        let grads = total.backward().unwrap();
        let theirs = reference.vars();
        let names: Vec<String> = reference.weights().unwrap().keys().cloned().collect();
        let mine = native.gradients();
        // vars() lists weight, bias per layer, encoder first, in layer order: match by value shape
        for var in theirs {
            let g = grads.get(&var).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let value = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let name =
                names.iter().find(|n| w[*n].data == value).expect("every var is a named weight");
            let ours = &mine[name].data;
            let scale = g.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
            let worst = g.iter().zip(ours).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(
                worst <= 1e-4 * scale.max(1.0),
                "{arch_name} {name}: gradients differ by {worst} (scale {scale})"
            );
        }
    }

    /// The prior latents the last forward pass chose, [batch, latent], after checking that each
    /// is the candidate whose decode lies nearest its row's hand (`truth`).
    fn chosen_prior_latents(native: &NativeCvae, truth: &[f32], batch: usize) -> Vec<f32> {
        let (l, width, hd) =
            (native.arch.latent_dim, native.decoder[0].inputs, native.arch.hand_dim);
        let candidates = native.coverage.unwrap().candidates;
        let (inputs, decoded) =
            (&native.prior_tape.values[0], &native.prior_tape.values[native.decoder.len()]);
        let candidate = |data: &[f32], stride: usize, b: usize, k: usize| -> Vec<f32> {
            data[(b * candidates + k) * stride..][..stride].to_vec()
        };
        let mut chosen = Vec::new();
        for b in 0..batch {
            // the coverage rows follow the batch's posterior rows in the decoder's tape
            let row = &native.decoder_tape.values[0][(batch + b) * width..][..width];
            let k = (0..candidates)
                .position(|k| candidate(inputs, width, b, k) == row)
                .expect("the chosen input is a candidate");
            let distance =
                |k: usize| squared_distance(&candidate(decoded, hd, b, k), &truth[b * hd..]);
            assert!(
                (0..candidates).all(|j| distance(k) <= distance(j)),
                "row {b}: candidate {k} is not the nearest"
            );
            chosen.extend_from_slice(&row[..l]);
        }
        chosen
    }

    #[test]
    fn gradients_match_candle_autograd_for_cvae_02_3() {
        compare_with_candle("cvae_02_3", 8, None);
    }

    #[test]
    fn gradients_of_products_split_between_threads_match_candle_autograd() {
        compare_with_candle("cvae_02_3", 70, None);
    }

    #[test]
    fn gradients_with_the_coverage_term_match_candle_autograd() {
        compare_with_candle("cvae_02_3", 8, Some(Coverage { candidates: 5, weight: 0.5 }));
        compare_with_candle("cvae_01", 40, Some(Coverage { candidates: 3, weight: 2.0 }));
    }

    #[test]
    fn gradients_match_candle_autograd_when_the_encoder_sees_the_condition() {
        compare_with_candle("cvae_01", 8, None);
    }

    #[test]
    fn batch_norm_archs_are_refused() {
        let arch = ArchSpec::named("cvae_03", 16).unwrap();
        let w = initial_weights(&arch, &mut ChaCha8Rng::seed_from_u64(3));
        let refused = NativeCvae::new(&arch, &w, Adam::with_lr(1e-3), 1)
            .err()
            .expect("cvae_03 must be refused");
        assert!(refused.to_string().contains("candle"));
    }

    #[test]
    fn steps_reduce_the_loss_and_repeat_exactly() {
        for coverage in [None, Some(Coverage { candidates: 8, weight: 1.0 })] {
            let run = |threads| {
                let arch = ArchSpec::named("cvae_02", 8).unwrap();
                let w = initial_weights(&arch, &mut ChaCha8Rng::seed_from_u64(1));
                let mut m = NativeCvae::new(&arch, &w, Adam::with_lr(1e-3), threads)
                    .unwrap()
                    .with_coverage(coverage);
                let (x, c) = (random(64, 114, 2), random(64, 30, 3));
                let mut rng = ChaCha8Rng::seed_from_u64(4);
                let first = m.step(&x, &c, 64, 1.0, &mut rng);
                let mut last = first;
                for _ in 0..40 {
                    last = m.step(&x, &c, 64, 1.0, &mut rng);
                }
                (first, last, m.weights())
            };
            let (first, last, w1) = run(1);
            assert!(last.reconstruction < 0.7 * first.reconstruction, "{coverage:?}");
            assert!(
                last.coverage <= 0.7 * first.coverage,
                "{coverage:?}: the nearest prior decodes must come closer"
            );
            assert_eq!(w1, run(1).2);
            assert_eq!(w1, run(2).2, "{coverage:?}: thread count must not change the weights");
            assert_eq!(w1, run(3).2, "{coverage:?}: thread count must not change the weights");
        }
    }
}
