//! The CVAE in candle, for training: encoder and decoder MLPs built from an [`ArchSpec`], with
//! parameters named as PyTorch names them, the dissertation's loss, and Adam.
//!
//! All randomness (initial weights, reparameterisation noise, dropout masks) comes from one seeded
//! ChaCha RNG, never from candle's device RNG, so the same seed and data give the same weights.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::arch::ArchSpec;
use super::weights::{expected_shapes, HostTensor, NamedTensors};

type Result<T> = candle_core::Result<T>;

/// BatchNorm1d's running-statistics momentum, as PyTorch.
const BN_MOMENTUM: f64 = 0.1;
const BN_EPS: f64 = 1e-5;

struct Linear {
    weight: Var,
    bias: Var,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight.as_tensor().t()?)?.broadcast_add(self.bias.as_tensor())
    }
}

/// BatchNorm1d: affine parameters are trained, running statistics are updated by hand.
struct BatchNorm {
    gamma: Var,
    beta: Var,
    running_mean: Vec<f32>,
    running_var: Vec<f32>,
}

struct Mlp {
    linears: Vec<Linear>,
    norms: Vec<BatchNorm>,
    dropout: f32,
}

/// Whether a forward pass trains (batch statistics, dropout) or evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

impl Mlp {
    fn forward(&mut self, x: &Tensor, mode: Mode, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.linears.len() - 1;
        for k in 0..=last {
            h = self.linears[k].forward(&h)?;
            if k == last {
                break;
            }
            if let Some(bn) = self.norms.get_mut(k) {
                h = batch_norm(bn, &h, mode)?;
            }
            h = h.relu()?;
            if self.dropout > 0.0 && mode == Mode::Train {
                h = dropout(&h, self.dropout, rng)?;
            }
        }
        Ok(h)
    }
}

fn batch_norm(bn: &mut BatchNorm, h: &Tensor, mode: Mode) -> Result<Tensor> {
    let (mean, var) = match mode {
        Mode::Train => {
            let mean = h.mean(0)?;
            let centred = h.broadcast_sub(&mean)?;
            let var = centred.sqr()?.mean(0)?;
            let n = h.dim(0)? as f32;
            let (m, v): (Vec<f32>, Vec<f32>) = (mean.to_vec1()?, var.to_vec1()?);
            for i in 0..m.len() {
                let unbiased = if n > 1.0 { v[i] * n / (n - 1.0) } else { v[i] };
                bn.running_mean[i] =
                    (1.0 - BN_MOMENTUM as f32) * bn.running_mean[i] + BN_MOMENTUM as f32 * m[i];
                bn.running_var[i] =
                    (1.0 - BN_MOMENTUM as f32) * bn.running_var[i] + BN_MOMENTUM as f32 * unbiased;
            }
            (mean, var)
        }
        Mode::Eval => {
            let dev = h.device();
            (
                Tensor::new(bn.running_mean.as_slice(), dev)?,
                Tensor::new(bn.running_var.as_slice(), dev)?,
            )
        }
    };
    let normed = h.broadcast_sub(&mean)?.broadcast_div(&(var + BN_EPS)?.sqrt()?)?;
    normed.broadcast_mul(bn.gamma.as_tensor())?.broadcast_add(bn.beta.as_tensor())
}

fn dropout(h: &Tensor, p: f32, rng: &mut ChaCha8Rng) -> Result<Tensor> {
    let keep = 1.0 / (1.0 - p);
    let mask: Vec<f32> =
        (0..h.elem_count()).map(|_| if rng.gen::<f32>() < p { 0.0 } else { keep }).collect();
    h.mul(&Tensor::from_vec(mask, h.shape(), h.device())?)
}

/// What one forward pass of the whole CVAE gives.
pub struct CvaeOutput {
    pub reconstruction: Tensor,
    pub mean: Tensor,
    pub log_var: Tensor,
}

/// Loss terms of one batch, summed over its samples (the dissertation's reduction).
pub struct LossTerms {
    pub total: Tensor,
    pub reconstruction: f32,
    pub kl: f32,
}

pub struct Cvae {
    pub arch: ArchSpec,
    encoder: Mlp,
    decoder: Mlp,
    device: Device,
}

fn var_from(t: &HostTensor, device: &Device) -> Result<Var> {
    Var::from_tensor(&Tensor::from_vec(t.data.clone(), t.shape.as_slice(), device)?)
}

/// PyTorch's default Linear initialisation: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
pub fn initial_weights(arch: &ArchSpec, rng: &mut ChaCha8Rng) -> NamedTensors {
    let mut out = NamedTensors::new();
    for (name, shape) in expected_shapes(arch) {
        let len: usize = shape.iter().product();
        let data: Vec<f32> = if name.ends_with("running_var") {
            vec![1.0; len]
        } else if name.ends_with("running_mean") {
            vec![0.0; len]
        } else if is_batch_norm(arch, &name) {
            vec![if name.ends_with("weight") { 1.0 } else { 0.0 }; len]
        } else {
            let fan_in = fan_in_of(arch, &name);
            let bound = 1.0 / (fan_in as f32).sqrt();
            (0..len).map(|_| rng.gen_range(-bound..bound)).collect()
        };
        out.insert(name, HostTensor::new(shape, data));
    }
    out
}

fn layer_index(name: &str) -> usize {
    name.split('.').nth(1).and_then(|i| i.parse().ok()).expect("PyTorch-style tensor name")
}

fn is_batch_norm(arch: &ArchSpec, name: &str) -> bool {
    arch.batch_norm && layer_index(name) % arch.slots_per_hidden_layer() == 1
}

fn fan_in_of(arch: &ArchSpec, name: &str) -> usize {
    let k = layer_index(name) / arch.slots_per_hidden_layer();
    let linears =
        if name.starts_with("encoder") { arch.encoder_linears() } else { arch.decoder_linears() };
    linears[k].0
}

impl Cvae {
    /// Builds the model from tensors that passed `weights::check_against(arch, ..)`.
    pub fn from_weights(arch: &ArchSpec, w: &NamedTensors, device: &Device) -> Result<Cvae> {
        let mlp = |net: &str, linears: usize| -> Result<Mlp> {
            let get = |n: String| {
                w.get(&n).ok_or_else(|| candle_core::Error::Msg(format!("tensor {n} missing")))
            };
            let mut layers = vec![];
            let mut norms = vec![];
            for k in 0..linears {
                let i = arch.linear_index(k);
                layers.push(Linear {
                    weight: var_from(get(format!("{net}.{i}.weight"))?, device)?,
                    bias: var_from(get(format!("{net}.{i}.bias"))?, device)?,
                });
                if let Some(b) = arch.batch_norm_index(k).filter(|_| k + 1 < linears) {
                    norms.push(BatchNorm {
                        gamma: var_from(get(format!("{net}.{b}.weight"))?, device)?,
                        beta: var_from(get(format!("{net}.{b}.bias"))?, device)?,
                        running_mean: get(format!("{net}.{b}.running_mean"))?.data.clone(),
                        running_var: get(format!("{net}.{b}.running_var"))?.data.clone(),
                    });
                }
            }
            Ok(Mlp { linears: layers, norms, dropout: arch.dropout })
        };
        Ok(Cvae {
            arch: arch.clone(),
            encoder: mlp("encoder", arch.encoder_linears().len())?,
            decoder: mlp("decoder", arch.decoder_linears().len())?,
            device: device.clone(),
        })
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Every trainable variable, for the optimiser.
    pub fn vars(&self) -> Vec<Var> {
        let mut v = vec![];
        for net in [&self.encoder, &self.decoder] {
            for l in &net.linears {
                v.push(l.weight.clone());
                v.push(l.bias.clone());
            }
            for n in &net.norms {
                v.push(n.gamma.clone());
                v.push(n.beta.clone());
            }
        }
        v
    }

    /// The current weights, PyTorch-named, as host tensors.
    pub fn weights(&self) -> Result<NamedTensors> {
        let mut out = NamedTensors::new();
        let host = |t: &Tensor| -> Result<HostTensor> {
            Ok(HostTensor::new(t.dims().to_vec(), t.flatten_all()?.to_vec1()?))
        };
        for (name, net) in [("encoder", &self.encoder), ("decoder", &self.decoder)] {
            for (k, l) in net.linears.iter().enumerate() {
                let i = self.arch.linear_index(k);
                out.insert(format!("{name}.{i}.weight"), host(l.weight.as_tensor())?);
                out.insert(format!("{name}.{i}.bias"), host(l.bias.as_tensor())?);
            }
            for (k, n) in net.norms.iter().enumerate() {
                let b = self.arch.batch_norm_index(k).expect("norms exist only with batch_norm");
                out.insert(format!("{name}.{b}.weight"), host(n.gamma.as_tensor())?);
                out.insert(format!("{name}.{b}.bias"), host(n.beta.as_tensor())?);
                out.insert(
                    format!("{name}.{b}.running_mean"),
                    HostTensor::new(vec![n.running_mean.len()], n.running_mean.clone()),
                );
                out.insert(
                    format!("{name}.{b}.running_var"),
                    HostTensor::new(vec![n.running_var.len()], n.running_var.clone()),
                );
            }
        }
        Ok(out)
    }

    /// Encoder: mean and log-variance of q(z | hand [, condition]).
    pub fn encode(
        &mut self,
        hand: &Tensor,
        cond: &Tensor,
        mode: Mode,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Tensor, Tensor)> {
        let input = if self.arch.encoder_sees_condition {
            Tensor::cat(&[hand, cond], 1)?
        } else {
            hand.clone()
        };
        let out = self.encoder.forward(&input, mode, rng)?;
        let l = self.arch.latent_dim;
        Ok((out.narrow(1, 0, l)?, out.narrow(1, l, l)?))
    }

    pub fn decode(
        &mut self,
        z: &Tensor,
        cond: &Tensor,
        mode: Mode,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        self.decoder.forward(&Tensor::cat(&[z, cond], 1)?, mode, rng)
    }

    /// Full pass with the reparameterisation trick, noise from `rng`.
    pub fn forward(
        &mut self,
        hand: &Tensor,
        cond: &Tensor,
        mode: Mode,
        rng: &mut ChaCha8Rng,
    ) -> Result<CvaeOutput> {
        let (mean, log_var) = self.encode(hand, cond, mode, rng)?;
        let eps = normal_tensor(mean.dims2()?, rng, &self.device)?;
        let z = (&mean + (log_var.affine(0.5, 0.0)?.exp()? * eps)?)?;
        let reconstruction = self.decode(&z, cond, mode, rng)?;
        Ok(CvaeOutput { reconstruction, mean, log_var })
    }
}

/// A `[rows, cols]` tensor of standard normal draws from `rng`.
pub fn normal_tensor(
    (rows, cols): (usize, usize),
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Tensor> {
    let v: Vec<f32> = (0..rows * cols).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(v, (rows, cols), device)
}

/// Sum-reduced MSE plus beta times the summed KL divergence to N(0, I).
pub fn loss(out: &CvaeOutput, target: &Tensor, beta: f64) -> Result<LossTerms> {
    let rec = (&out.reconstruction - target)?.sqr()?.sum_all()?;
    let kl_terms = ((out.log_var.affine(1.0, 1.0)? - out.mean.sqr()?)? - out.log_var.exp()?)?;
    let kl = (kl_terms.sum_all()? * -0.5)?;
    let total = (&rec + (&kl * beta)?)?;
    Ok(LossTerms { reconstruction: rec.to_scalar()?, kl: kl.to_scalar()?, total })
}

/// Model, optimiser and RNG of a training run.
pub struct Trainer {
    pub model: Cvae,
    optimizer: AdamW,
    pub beta: f64,
}

impl Trainer {
    pub fn new(model: Cvae, lr: f64, beta: f64) -> Result<Trainer> {
        // Adam: AdamW without weight decay
        let params = ParamsAdamW { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 };
        let optimizer = AdamW::new(model.vars(), params)?;
        Ok(Trainer { model, optimizer, beta })
    }

    /// One optimiser step on a batch; returns the summed loss terms.
    pub fn step(
        &mut self,
        hand: &Tensor,
        cond: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f32, f32)> {
        let out = self.model.forward(hand, cond, Mode::Train, rng)?;
        let terms = loss(&out, hand, self.beta)?;
        self.optimizer.backward_step(&terms.total)?;
        Ok((terms.reconstruction, terms.kl))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::arch::ARCH_NAMES;
    use crate::model::weights::check_against;
    use rand::SeedableRng;

    fn batch(rows: usize, cols: usize, seed: u64) -> Tensor {
        normal_tensor((rows, cols), &mut ChaCha8Rng::seed_from_u64(seed), &Device::Cpu).unwrap()
    }

    #[test]
    fn every_arch_has_the_right_shapes_and_names() {
        for name in ARCH_NAMES {
            let arch = ArchSpec::named(name, 16).unwrap();
            let w = initial_weights(&arch, &mut ChaCha8Rng::seed_from_u64(1));
            check_against(&arch, &w).unwrap();
            let mut m = Cvae::from_weights(&arch, &w, &Device::Cpu).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let out =
                m.forward(&batch(5, 114, 3), &batch(5, 30, 4), Mode::Train, &mut rng).unwrap();
            assert_eq!(out.reconstruction.dims(), &[5, 114], "{name}");
            assert_eq!(out.mean.dims(), &[5, 16]);
            assert_eq!(out.log_var.dims(), &[5, 16]);
            check_against(&arch, &m.weights().unwrap()).unwrap();
        }
    }

    #[test]
    fn training_steps_lower_the_loss_and_repeat_exactly() {
        let run = || {
            let arch = ArchSpec::named("cvae_02", 8).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let w = initial_weights(&arch, &mut rng);
            let mut t =
                Trainer::new(Cvae::from_weights(&arch, &w, &Device::Cpu).unwrap(), 1e-3, 1.0)
                    .unwrap();
            let (x, c) = (batch(32, 114, 6), batch(32, 30, 7));
            let first = t.step(&x, &c, &mut rng).unwrap();
            let mut last = first;
            for _ in 0..40 {
                last = t.step(&x, &c, &mut rng).unwrap();
            }
            (first, last, t.model.weights().unwrap())
        };
        let (first, last, w1) = run();
        assert!(last.0 < 0.7 * first.0, "reconstruction {} -> {}", first.0, last.0);
        let (_, _, w2) = run();
        assert_eq!(w1, w2, "same seed and data must give the same weights");
    }

    #[test]
    fn eval_mode_batch_norm_uses_running_statistics() {
        let arch = ArchSpec::named("cvae_03", 8).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let w = initial_weights(&arch, &mut rng);
        let mut m = Cvae::from_weights(&arch, &w, &Device::Cpu).unwrap();
        let (x, c) = (batch(16, 114, 1), batch(16, 30, 2));
        m.forward(&x, &c, Mode::Train, &mut rng).unwrap();
        let w = m.weights().unwrap();
        assert_ne!(
            w["encoder.1.running_mean"].data,
            vec![0.0; 512],
            "running mean was not updated"
        );
        // eval mode is deterministic: the same input twice gives the same decode
        let z = batch(4, 8, 3);
        let a = m
            .decode(&z, &c.narrow(0, 0, 4).unwrap(), Mode::Eval, &mut rng)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let b = m
            .decode(&z, &c.narrow(0, 0, 4).unwrap(), Mode::Eval, &mut rng)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(a, b);
    }
}
