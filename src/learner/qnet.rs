//! learner › qnet: the Q-network, the hot path of the learner stage. A multi-output MLP
//! Q(s,·) with ReLU hidden layers, all parameters in one flat f32 buffer, forward and backward
//! over `matrixmultiply`'s sgemm, and a fused Adam loop that also moves the target network.
//!
//! Hand-written rather than taken from candle or burn: on this machine a whole DQN update at
//! batch 32 measured 26–35 µs (64 wide) hand-written against 91 µs (candle) and 105–160 µs
//! (burn), and a greedy action 0.6 µs against 2.5–30 µs. The matrix products stay in a
//! well-kept crate; only the glue is ours. One thread: extra threads only slowed these sizes.
//!
//! Layout: layer l has weights `W_l` of shape `[in_l, out_l]` (row-major; the transpose of
//! PyTorch's `nn.Linear.weight`, so a batch-1 forward pass is a run of contiguous `axpy`s)
//! followed by its bias `b_l` of length `out_l`.

use std::ops::Range;

use rand::Rng as _;

use crate::kernels::{
    AdamStep, Strided, adam_plain, adam_with_target, axpy_layer, column_sums, gemm, relu,
    relu_backward,
};
use crate::seed;

/// Where one layer's parameters sit in the flat buffer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layer {
    /// Inputs of the layer.
    pub fan_in: usize,
    /// Outputs of the layer.
    pub fan_out: usize,
    /// Range of `W` (`fan_in × fan_out`, row-major) in the flat buffer.
    pub weight: Range<usize>,
    /// Range of `b` (`fan_out`) in the flat buffer.
    pub bias: Range<usize>,
}

impl Layer {
    /// The layers of a chain of `widths` (one layer per consecutive pair), their weights and
    /// biases laid out one after another from `*offset`, which moves past them.
    pub fn chain(widths: &[usize], offset: &mut usize, layers: &mut Vec<Layer>) {
        for pair in widths.windows(2) {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let weight = *offset..*offset + fan_in * fan_out;
            let bias = weight.end..weight.end + fan_out;
            *offset = bias.end;
            layers.push(Layer {
                fan_in,
                fan_out,
                weight,
                bias,
            });
        }
    }
}

/// A multilayer perceptron: `sizes[0]` inputs, ReLU hidden layers, linear outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    sizes: Vec<usize>,
    layers: Vec<Layer>,
    /// All weights and biases, layer after layer.
    pub params: Vec<f32>,
}

impl Mlp {
    /// A network of layer widths `sizes` (input, hidden…, output) with Glorot-uniform weights
    /// (U(−a, a), a = √(6 / (fan_in + fan_out)), MATLAB's default) and zero biases.
    pub fn new(sizes: &[usize], rng: &mut seed::Rng) -> Mlp {
        let mut net = Mlp::zeros(sizes);
        for layer in net.layers.clone() {
            let a = (6.0 / (layer.fan_in + layer.fan_out) as f64).sqrt() as f32;
            for w in &mut net.params[layer.weight] {
                *w = rng.random_range(-a..a);
            }
        }
        net
    }

    /// A network of widths `sizes` with every parameter 0 (to be filled from a checkpoint).
    pub fn zeros(sizes: &[usize]) -> Mlp {
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0));
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        let mut offset = 0;
        Layer::chain(sizes, &mut offset, &mut layers);
        Mlp {
            sizes: sizes.to_vec(),
            layers,
            params: vec![0.0; offset],
        }
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Where each layer's parameters are.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// Number of inputs.
    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }

    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Multiply–adds of one forward pass of one sample.
    pub fn macs(&self) -> usize {
        self.layers.iter().map(|l| l.fan_in * l.fan_out).sum()
    }

    /// Forward pass of `batch` rows of `x` (`batch × inputs`, row-major); the outputs
    /// (`batch × outputs`) are `ws.output(batch)`. Keeps what `backward` needs in `ws`.
    ///
    /// # Panics
    /// If `x` is not `batch × inputs` long, or `ws` was made for another network or for
    /// smaller batches.
    pub fn forward(&self, x: &[f32], batch: usize, ws: &mut Workspace) {
        self.check_rows("Mlp::forward", "x", x.len(), batch, self.inputs());
        self.check_workspace("Mlp::forward", ws, batch);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, after) = ws.acts.split_at_mut(l);
            let input: &[f32] = if l == 0 {
                x
            } else {
                &before[l - 1][..batch * layer.fan_in]
            };
            let out = &mut after[0][..batch * layer.fan_out];
            affine(&self.params, layer, input, batch, out);
            if l < last {
                relu(out);
            }
        }
    }

    /// Gradient of a loss with respect to every parameter, written into `grads` (length
    /// `params.len()`), given `d_out = ∂loss/∂output` (`batch × outputs`), the same `x`, and
    /// the workspace of the `forward` call on it. (A workspace that last saw other rows gives
    /// a wrong gradient, never a read outside its buffers.)
    ///
    /// # Panics
    /// If `x` is not `batch × inputs` long, `d_out` not `batch × outputs`, `grads` not
    /// `params.len()`, or `ws` was made for another network or for smaller batches.
    pub fn backward(
        &self,
        x: &[f32],
        batch: usize,
        ws: &mut Workspace,
        d_out: &[f32],
        grads: &mut [f32],
    ) {
        self.check_rows("Mlp::backward", "x", x.len(), batch, self.inputs());
        self.check_rows("Mlp::backward", "d_out", d_out.len(), batch, self.outputs());
        assert!(
            grads.len() == self.params.len(),
            "Mlp::backward: grads has {} values, expected one per parameter ({})",
            grads.len(),
            self.params.len()
        );
        self.check_workspace("Mlp::backward", ws, batch);
        let Workspace { acts, deltas, .. } = ws;
        let top = self.layers.len() - 1;
        for l in (0..=top).rev() {
            let layer = &self.layers[l];
            // `delta` is ∂loss/∂(pre-activation) of layer l: d_out on top, then deltas[l].
            let (lower, upper) = deltas.split_at_mut(l.min(top));
            let delta: &[f32] = if l == top {
                &d_out[..batch * layer.fan_out]
            } else {
                &upper[0][..batch * layer.fan_out]
            };
            let input: &[f32] = if l == 0 {
                x
            } else {
                &acts[l - 1][..batch * layer.fan_in]
            };
            // dW = inputᵀ · delta   (fan_in × fan_out)
            let dw = &mut grads[layer.weight.clone()];
            gemm(
                Strided {
                    data: input,
                    rows: layer.fan_in,
                    cols: batch,
                    row_stride: 1,
                    col_stride: layer.fan_in,
                },
                Strided {
                    data: delta,
                    rows: batch,
                    cols: layer.fan_out,
                    row_stride: layer.fan_out,
                    col_stride: 1,
                },
                0.0,
                dw,
            );
            // db = column sums of delta
            column_sums(delta, &mut grads[layer.bias.clone()]);
            if l == 0 {
                break;
            }
            // d(input) = delta · Wᵀ, then through the ReLU of the layer below.
            let next = &mut lower[l - 1][..batch * layer.fan_in];
            let w = &self.params[layer.weight.clone()];
            gemm(
                Strided {
                    data: delta,
                    rows: batch,
                    cols: layer.fan_out,
                    row_stride: layer.fan_out,
                    col_stride: 1,
                },
                Strided {
                    data: w,
                    rows: layer.fan_out,
                    cols: layer.fan_in,
                    row_stride: 1,
                    col_stride: layer.fan_out,
                },
                0.0,
                next,
            );
            relu_backward(next, input);
        }
    }

    /// Q-values of one observation into `out` (length `outputs`) without a workspace: the
    /// greedy-action path. Faster than sgemm's packing at batch 1 (the kernels' batch-1 layer: a run of
    /// contiguous `axpy`s over the rows of W, skipping the zeros ReLU leaves).
    ///
    /// # Panics
    /// If `x` is not `inputs` long or `out` not `outputs`.
    pub fn forward_one(&self, x: &[f32], scratch: &mut [Vec<f32>; 2], out: &mut [f32]) {
        self.check_rows("Mlp::forward_one", "x", x.len(), 1, self.inputs());
        self.check_rows("Mlp::forward_one", "out", out.len(), 1, self.outputs());
        let last = self.layers.len() - 1;
        let [a, b] = scratch;
        a.clear();
        a.extend_from_slice(x);
        for (l, layer) in self.layers.iter().enumerate() {
            b.clear();
            b.extend_from_slice(&self.params[layer.bias.clone()]);
            axpy_layer(&self.params[layer.weight.clone()], a, b);
            if l < last {
                relu(b);
            }
            std::mem::swap(a, b);
        }
        out.copy_from_slice(a);
    }

    /// Panics unless a buffer `name` of `len` values holds `batch` rows of `width`.
    #[inline]
    fn check_rows(&self, caller: &str, name: &str, len: usize, batch: usize, width: usize) {
        assert!(
            batch.checked_mul(width) == Some(len),
            "{caller}: {name} has {len} values, expected {batch} row(s) × {width} = {} for the \
             {:?} network",
            batch.saturating_mul(width),
            self.sizes
        );
    }

    /// Panics unless `ws` was made for this network's widths and batches of `batch` rows.
    #[inline]
    fn check_workspace(&self, caller: &str, ws: &Workspace, batch: usize) {
        assert!(
            ws.sizes == self.sizes,
            "{caller}: the workspace was made for a {:?} network, not this {:?} one",
            ws.sizes,
            self.sizes
        );
        assert!(
            batch <= ws.max_batch,
            "{caller}: batch {batch} > the workspace's max batch {}",
            ws.max_batch
        );
    }
}

/// out = input · W + b for the first `batch` rows of `input` into the first `batch` rows of
/// `out`.
fn affine(params: &[f32], layer: &Layer, input: &[f32], batch: usize, out: &mut [f32]) {
    let input = &input[..batch * layer.fan_in];
    let out = &mut out[..batch * layer.fan_out];
    let w = &params[layer.weight.clone()];
    let bias = &params[layer.bias.clone()];
    for row in out.chunks_exact_mut(layer.fan_out) {
        row.copy_from_slice(bias);
    }
    gemm(
        Strided {
            data: input,
            rows: batch,
            cols: layer.fan_in,
            row_stride: layer.fan_in,
            col_stride: 1,
        },
        Strided {
            data: w,
            rows: layer.fan_in,
            cols: layer.fan_out,
            row_stride: layer.fan_out,
            col_stride: 1,
        },
        1.0,
        out,
    );
}

/// Buffers for forward and backward passes of up to `max_batch` rows, allocated once.
#[derive(Clone, Debug)]
pub struct Workspace {
    /// Layer widths of the network it was made for.
    sizes: Vec<usize>,
    max_batch: usize,
    /// Post-activation output of each layer (the last one holds the Q-values).
    acts: Vec<Vec<f32>>,
    /// ∂loss/∂(pre-activation) of each hidden layer.
    deltas: Vec<Vec<f32>>,
}

impl Workspace {
    /// Buffers for `net` and batches of at most `max_batch` rows.
    pub fn new(net: &Mlp, max_batch: usize) -> Workspace {
        let acts = net.sizes[1..]
            .iter()
            .map(|&w| vec![0.0; w * max_batch])
            .collect();
        let deltas = net.sizes[1..net.sizes.len() - 1]
            .iter()
            .map(|&w| vec![0.0; w * max_batch])
            .collect();
        Workspace {
            sizes: net.sizes.clone(),
            max_batch,
            acts,
            deltas,
        }
    }

    /// The outputs of the last forward pass (`batch × outputs`).
    ///
    /// # Panics
    /// If `batch` is larger than the workspace's max batch.
    pub fn output(&self, batch: usize) -> &[f32] {
        assert!(
            batch <= self.max_batch,
            "Workspace::output: batch {batch} > the workspace's max batch {}",
            self.max_batch
        );
        &self.acts.last().unwrap()[..batch * self.sizes.last().unwrap()]
    }
}

/// Adam (MATLAB's `adamupdate`): m ← β1 m + (1 − β1) g, v ← β2 v + (1 − β2) g²,
/// p ← p − lr · m̂ / (√v̂ + ε) with m̂ = m / (1 − β1ᵗ), v̂ = v / (1 − β2ᵗ).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Step size.
    pub learn_rate: f32,
    /// Decay of the first moment.
    pub beta1: f32,
    /// Decay of the second moment.
    pub beta2: f32,
    /// Denominator offset.
    pub epsilon: f32,
    /// Steps taken.
    pub t: u64,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

/// A stretch of parameters that shares one gradient treatment in [`Adam::step`]: the
/// gradient used is `scale · (g + l2 · p)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Which parameters.
    pub range: Range<usize>,
    /// L2 regularisation factor λ (the gradient of ½·λ·‖p‖²).
    pub l2: f32,
    /// Gradient scale (clipping).
    pub scale: f32,
}

impl Adam {
    /// Adam for `n` parameters.
    pub fn new(n: usize, learn_rate: f32, beta1: f32, beta2: f32, epsilon: f32) -> Adam {
        Adam {
            learn_rate,
            beta1,
            beta2,
            epsilon,
            t: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// One step on `params` with `grads`, segment by segment (parameters outside every
    /// segment do not move). With `target = Some((target_params, tau))` the same loop also
    /// moves the target network: target ← tau · params + (1 − tau) · target.
    ///
    /// # Panics
    /// If `params`, `grads` or the target's parameters are not as long as the moments, or a
    /// segment reaches past them.
    pub fn step(
        &mut self,
        params: &mut [f32],
        grads: &[f32],
        segments: &[Segment],
        mut target: Option<(&mut [f32], f32)>,
    ) {
        let n = self.m.len();
        assert!(
            params.len() == n && grads.len() == n && self.v.len() == n,
            "Adam::step: {} parameters and {} gradients for moments of {n} and {}",
            params.len(),
            grads.len(),
            self.v.len()
        );
        if let Some((tp, _)) = &target {
            assert!(
                tp.len() == n,
                "Adam::step: {} target parameters, expected {n}",
                tp.len()
            );
        }
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let mut k = AdamStep {
            beta1: self.beta1,
            beta2: self.beta2,
            c1: 1.0 / (1.0 - self.beta1.powi(t)),
            c2: 1.0 / (1.0 - self.beta2.powi(t)),
            learn_rate: self.learn_rate,
            epsilon: self.epsilon,
            l2: 0.0,
            scale: 1.0,
            tau: target.as_ref().map_or(0.0, |t| t.1),
            square_floor: (f32::MIN_POSITIVE / (1.0 - self.beta2)).sqrt(),
        };
        for seg in segments {
            let r = seg.range.clone();
            (k.l2, k.scale) = (seg.l2, seg.scale);
            let (p, g) = (&mut params[r.clone()], &grads[r.clone()]);
            let (m, v) = (&mut self.m[r.clone()], &mut self.v[r.clone()]);
            match target.as_mut() {
                Some((tp, _)) => adam_with_target(p, g, m, v, &mut tp[r], k),
                None => adam_plain(p, g, m, v, k),
            }
        }
    }

    /// One step with no regularisation or clipping over all parameters.
    pub fn step_all(
        &mut self,
        params: &mut [f32],
        grads: &[f32],
        target: Option<(&mut [f32], f32)>,
    ) {
        let all = [Segment {
            range: 0..params.len(),
            l2: 0.0,
            scale: 1.0,
        }];
        self.step(params, grads, &all, target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{Simd, active_simd, force_simd};
    use proptest::prelude::*;

    /// The network in f64 with plain loops: the reference the fast path is checked against.
    /// Also returns the ReLU pattern: `z > 0` for every hidden pre-activation z, layer by layer.
    fn reference_forward(net: &Mlp, params: &[f64], x: &[f64]) -> (Vec<f64>, Vec<bool>) {
        let mut a = x.to_vec();
        let mut pattern = Vec::new();
        let last = net.layers().len() - 1;
        for (l, layer) in net.layers().iter().enumerate() {
            let mut out = vec![0.0; layer.fan_out];
            for (j, o) in out.iter_mut().enumerate() {
                let mut s = params[layer.bias.start + j];
                for k in 0..layer.fan_in {
                    s += params[layer.weight.start + k * layer.fan_out + j] * a[k];
                }
                if l < last {
                    pattern.push(s > 0.0);
                }
                *o = if l < last { s.max(0.0) } else { s };
            }
            a = out;
        }
        (a, pattern)
    }

    /// What a gradient check found.
    #[derive(Debug)]
    struct GradientCheck {
        /// The fast gradient (empty when the case was skipped).
        grads: Vec<f32>,
        /// Parameters not compared: their ±h step moves a hidden pre-activation across the
        /// ReLU kink, where the loss has no derivative to take a finite difference of.
        kinks: Vec<usize>,
    }

    /// Backward's gradient of loss = Σ c ⊙ Q over a batch against central finite differences
    /// (step h = 1e-6) of the f64 reference network, within 1e-3 + 1e-3 · |numeric| (f32 sums
    /// against f64 ones, for values of order 1).
    ///
    /// Kinks: while the ReLU pattern stays the same, every pre-activation is linear in any one
    /// parameter (each parameter enters one layer once), so the loss is too, and the central
    /// difference is exact up to rounding. A parameter whose pattern at p − h or p + h differs
    /// from the one at p crosses a kink inside the step and is skipped (listed in `kinks`), so
    /// the check is exact and deterministic instead of failing for the rare draw with a
    /// pre-activation within ~1e-6 of 0. When f32 and f64 disagree on the pattern at p itself
    /// (a pre-activation within f32 rounding of 0), the whole case is skipped: `Ok(None)`.
    fn check_gradients(
        seed: u64,
        inputs: usize,
        hidden: usize,
        outputs: usize,
        batch: usize,
    ) -> Result<Option<GradientCheck>, String> {
        let mut rng = seed::stream(seed, seed::Stream::Init);
        let mut net = Mlp::new(&[inputs, hidden, hidden + 1, outputs], &mut rng);
        // Random biases too: with zero biases a dead unit feeds an exact 0 into the next
        // layer, putting its pre-activation on the ReLU kink.
        for p in &mut net.params {
            *p = rng.random_range(-1.0..1.0);
        }
        let x: Vec<f32> = (0..batch * inputs)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let c: Vec<f32> = (0..batch * outputs)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut ws = Workspace::new(&net, batch);
        net.forward(&x, batch, &mut ws);
        let mut grads = vec![0.0; net.params.len()];
        net.backward(&x, batch, &mut ws, &c, &mut grads);

        let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let loss = |p: &[f64]| -> (f64, Vec<bool>) {
            let mut pattern = Vec::new();
            let mut total = 0.0;
            for b in 0..batch {
                let (q, pat) = reference_forward(&net, p, &x64[b * inputs..(b + 1) * inputs]);
                total += q
                    .iter()
                    .zip(&c[b * outputs..])
                    .map(|(q, &c)| q * c as f64)
                    .sum::<f64>();
                pattern.extend(pat);
            }
            (total, pattern)
        };
        let (_, base) = loss(&p64);
        let fast_pattern: Vec<bool> = (0..batch)
            .flat_map(|b| {
                let ws = &ws;
                (0..2).flat_map(move |l| {
                    let w = ws.sizes[l + 1];
                    ws.acts[l][b * w..(b + 1) * w].iter().map(|&a| a > 0.0)
                })
            })
            .collect();
        if fast_pattern != base {
            return Ok(None);
        }
        let h = 1e-6;
        let mut kinks = Vec::new();
        for i in 0..p64.len() {
            let (mut plus, mut minus) = (p64.clone(), p64.clone());
            plus[i] += h;
            minus[i] -= h;
            let ((up, up_pattern), (down, down_pattern)) = (loss(&plus), loss(&minus));
            if up_pattern != base || down_pattern != base {
                kinks.push(i);
                continue;
            }
            let numeric = (up - down) / (2.0 * h);
            let tol = 1e-3 + 1e-3 * numeric.abs();
            if (grads[i] as f64 - numeric).abs() >= tol {
                return Err(format!(
                    "seed {seed}, {inputs}-{hidden}-{}-{outputs}, batch {batch}, param {i}: \
                     backward {} vs numeric {numeric}",
                    hidden + 1,
                    grads[i]
                ));
            }
        }
        Ok(Some(GradientCheck { grads, kinks }))
    }

    /// The sgemm forward pass, the batch-1 path and the f64 reference agree within 1e-4 (f32
    /// against f64 sums of ≤ 40 terms of order 1: a few f32 ulps of the largest). Returns the
    /// sgemm outputs then the batch-1 ones.
    fn check_forward_paths(seed: u64, sizes: &[usize], batch: usize) -> Result<Vec<f32>, String> {
        let mut rng = seed::stream(seed, seed::Stream::Init);
        let net = Mlp::new(sizes, &mut rng);
        let (n_in, n_out) = (net.inputs(), net.outputs());
        let x: Vec<f32> = (0..batch * n_in)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let mut ws = Workspace::new(&net, batch + 2);
        net.forward(&x, batch, &mut ws);
        let mut seen = ws.output(batch).to_vec();
        let mut scratch = [Vec::new(), Vec::new()];
        let mut one = vec![0.0; n_out];
        let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
        for b in 0..batch {
            let row = &x[b * n_in..(b + 1) * n_in];
            net.forward_one(row, &mut scratch, &mut one);
            let row64: Vec<f64> = row.iter().map(|&v| v as f64).collect();
            let (reference, _) = reference_forward(&net, &p64, &row64);
            for j in 0..n_out {
                let fast = ws.output(batch)[b * n_out + j];
                if (fast - one[j]).abs() >= 1e-4 || (fast as f64 - reference[j]).abs() >= 1e-4 {
                    return Err(format!(
                        "seed {seed}, {sizes:?}, row {b} of {batch}, output {j}: sgemm {fast}, \
                         batch-1 {}, reference {}",
                        one[j], reference[j]
                    ));
                }
            }
            seen.extend_from_slice(&one);
        }
        Ok(seen)
    }

    proptest! {
        /// See [`check_gradients`]; under the detected SIMD version.
        #[test]
        fn gradients_match_finite_differences(
            seed in any::<u64>(),
            inputs in 1usize..6,
            hidden in 1usize..7,
            outputs in 1usize..5,
            batch in 1usize..5,
        ) {
            check_gradients(seed, inputs, hidden, outputs, batch).map_err(TestCaseError::fail)?;
        }

        /// See [`check_forward_paths`]; under the detected SIMD version.
        #[test]
        fn forward_paths_agree(seed in any::<u64>(), batch in 1usize..9) {
            check_forward_paths(seed, &[5, 16, 9, 4], batch).map_err(TestCaseError::fail)?;
        }

    }

    /// The draw proptest once found failing (`gradients_match_finite_differences` on the code
    /// before kinks were skipped: "param 16: backward 0 vs numeric 0.0372"): parameter 16, W₂
    /// from hidden unit 1 to unit 0 of the second layer, moves that unit's pre-activation
    /// across 0 within ±1e-6. The check must skip it and pass on the rest.
    #[test]
    fn gradient_check_skips_a_parameter_whose_step_crosses_a_relu_kink() {
        let check = check_gradients(1475471292003217327, 1, 5, 3, 2)
            .unwrap()
            .expect("f32 and f64 agree on the ReLU pattern of this draw");
        assert!(check.kinks.contains(&16), "kinks found: {:?}", check.kinks);
        assert!(
            check.kinks.len() < check.grads.len() / 4,
            "{:?}",
            check.kinks
        );
    }

    /// Under every version of the hand-written loops (AVX-512, AVX2 + FMA, generic), forced in
    /// turn on this thread, the network passes its numeric checks — forward passes and
    /// gradients against finite differences, with the tolerances stated at each check — and the
    /// versions agree bit for bit (the loops themselves are checked in `kernels`). A version
    /// the CPU lacks is skipped with a message.
    #[test]
    fn the_network_passes_its_checks_under_every_simd_version() {
        let mut results: Vec<(Simd, Vec<u32>)> = Vec::new();
        for simd in Simd::ALL {
            if let Err(e) = force_simd(Some(simd)) {
                println!("skipping the {simd:?} version: {e}");
                assert!(!simd.is_available() && active_simd() == Simd::detected());
                continue;
            }
            assert_eq!(active_simd(), simd);
            let mut seen = Vec::new();
            for (sizes, batch) in [
                (&[5, 16, 9, 4][..], 3),
                (&[6, 64, 64, 8][..], 5),
                (&[6, 33, 70, 8][..], 2),
            ] {
                for seed in 0..3 {
                    let out = check_forward_paths(seed, sizes, batch)
                        .unwrap_or_else(|e| panic!("{simd:?}: {e}"));
                    seen.extend(out);
                }
            }
            for (inputs, hidden, outputs, batch) in [(1, 5, 3, 2), (5, 6, 4, 4), (3, 24, 5, 6)] {
                for seed in [0, 1, 1475471292003217327] {
                    let check = check_gradients(seed, inputs, hidden, outputs, batch)
                        .unwrap_or_else(|e| panic!("{simd:?}: {e}"));
                    seen.extend(check.map_or(Vec::new(), |c| c.grads));
                }
            }
            results.push((simd, seen.iter().map(|v| v.to_bits()).collect()));
        }
        force_simd(None).unwrap();
        assert_eq!(active_simd(), Simd::detected());
        let generic = &results.last().expect("the generic version always runs").1;
        assert_eq!(results.last().unwrap().0, Simd::Generic);
        for (simd, bits) in &results {
            assert!(
                bits == generic,
                "{simd:?} differs from the generic version in some bits"
            );
        }
    }

    fn small_net() -> (Mlp, Workspace) {
        let net = Mlp::new(&[6, 4, 3], &mut seed::stream(0, seed::Stream::Init));
        let ws = Workspace::new(&net, 2);
        (net, ws)
    }

    #[test]
    #[should_panic(expected = "Mlp::forward: x has 11 values, expected 2 row(s) × 6 = 12")]
    fn forward_refuses_a_short_input() {
        let (net, mut ws) = small_net();
        net.forward(&[0.0; 11], 2, &mut ws);
    }

    #[test]
    #[should_panic(expected = "Mlp::forward: batch 3 > the workspace's max batch 2")]
    fn forward_refuses_a_batch_larger_than_the_workspace() {
        let (net, mut ws) = small_net();
        net.forward(&[0.0; 18], 3, &mut ws);
    }

    #[test]
    #[should_panic(
        expected = "Mlp::forward: the workspace was made for a [6, 2, 3] network, not this [6, 4, 3] one"
    )]
    fn forward_refuses_a_workspace_of_another_network() {
        let (net, _) = small_net();
        let mut ws = Workspace::new(&Mlp::zeros(&[6, 2, 3]), 2);
        net.forward(&[0.0; 6], 1, &mut ws);
    }

    #[test]
    #[should_panic(expected = "Mlp::backward: d_out has 5 values, expected 2 row(s) × 3 = 6")]
    fn backward_refuses_a_short_output_gradient() {
        let (net, mut ws) = small_net();
        net.forward(&[0.0; 12], 2, &mut ws);
        let mut grads = vec![0.0; net.params.len()];
        net.backward(&[0.0; 12], 2, &mut ws, &[0.0; 5], &mut grads);
    }

    #[test]
    #[should_panic(expected = "Mlp::backward: x has 6 values, expected 2 row(s) × 6 = 12")]
    fn backward_refuses_a_short_input() {
        let (net, mut ws) = small_net();
        let mut grads = vec![0.0; net.params.len()];
        net.backward(&[0.0; 6], 2, &mut ws, &[0.0; 6], &mut grads);
    }

    #[test]
    #[should_panic(expected = "Mlp::backward: grads has 3 values, expected one per parameter (43)")]
    fn backward_refuses_a_short_gradient_buffer() {
        let (net, mut ws) = small_net();
        net.backward(&[0.0; 6], 1, &mut ws, &[0.0; 3], &mut [0.0; 3]);
    }

    #[test]
    #[should_panic(expected = "Mlp::forward_one: x has 5 values, expected 1 row(s) × 6 = 6")]
    fn forward_one_refuses_a_short_input() {
        let (net, _) = small_net();
        net.forward_one(&[0.0; 5], &mut [Vec::new(), Vec::new()], &mut [0.0; 3]);
    }

    #[test]
    #[should_panic(expected = "Mlp::forward_one: out has 2 values, expected 1 row(s) × 3 = 3")]
    fn forward_one_refuses_a_short_output() {
        let (net, _) = small_net();
        net.forward_one(&[0.0; 6], &mut [Vec::new(), Vec::new()], &mut [0.0; 2]);
    }

    #[test]
    #[should_panic(expected = "Adam::step: 4 parameters and 3 gradients for moments of 4 and 4")]
    fn adam_refuses_a_short_gradient() {
        Adam::new(4, 1e-3, 0.9, 0.999, 1e-8).step_all(&mut [0.0; 4], &[0.0; 3], None);
    }

    #[test]
    #[should_panic(expected = "Adam::step: 2 target parameters, expected 4")]
    fn adam_refuses_a_short_target() {
        Adam::new(4, 1e-3, 0.9, 0.999, 1e-8).step_all(
            &mut [0.0; 4],
            &[0.0; 4],
            Some((&mut [0.0; 2], 0.1)),
        );
    }

    #[test]
    fn glorot_init_stays_in_its_bound_and_biases_start_at_zero() {
        let net = Mlp::new(&[6, 256, 8], &mut seed::stream(0, seed::Stream::Init));
        let a = (6.0f32 / (6 + 256) as f32).sqrt();
        let l0 = &net.layers()[0];
        assert!(net.params[l0.weight.clone()].iter().all(|w| w.abs() <= a));
        assert!(net.params[l0.bias.clone()].iter().all(|&b| b == 0.0));
        assert_eq!(net.params.len(), 6 * 256 + 256 + 256 * 8 + 8);
        assert_eq!(net.macs(), 6 * 256 + 256 * 8);
    }

    /// Values derived by hand for one parameter with lr 0.1, β1 0.9, β2 0.999, ε 1e-8:
    /// step 1 with g = 2: m = 0.2, v = 0.004, m̂ = 0.2 / 0.1 = 2, v̂ = 0.004 / 0.001 = 4,
    ///   p = 1 − 0.1 · 2 / (2 + 1e-8) ≈ 0.9;
    /// step 2 with g = −1: m = 0.18 − 0.1 = 0.08, v = 0.003996 + 0.001 = 0.004996,
    ///   m̂ = 0.08 / 0.19 = 0.421053, v̂ = 0.004996 / 0.001999 = 2.499250,
    ///   p = 0.9 − 0.1 · 0.421053 / 1.580902 = 0.873366.
    /// The target, smoothed with τ = 0.5 from 0, follows 0.45 then 0.661683.
    #[test]
    fn adam_matches_hand_derived_steps() {
        let mut adam = Adam::new(1, 0.1, 0.9, 0.999, 1e-8);
        let mut p = [1.0f32];
        let mut target = [0.0f32];
        adam.step_all(&mut p, &[2.0], Some((&mut target, 0.5)));
        assert!((p[0] - 0.9).abs() < 1e-6, "{}", p[0]);
        assert!((target[0] - 0.45).abs() < 1e-6);
        assert!((adam.m[0] - 0.2).abs() < 1e-6 && (adam.v[0] - 0.004).abs() < 1e-6);
        adam.step_all(&mut p, &[-1.0], Some((&mut target, 0.5)));
        assert!((p[0] - 0.873366).abs() < 1e-5, "{}", p[0]);
        assert!((target[0] - 0.661683).abs() < 1e-5, "{}", target[0]);
    }

    /// The square floor is the exact edge of f32's normal range for (1 − β2)·g·g: over a sweep
    /// of |g| from 1e-45 to 1e-5 (eight points per binade), every g at or above it squares to a
    /// normal f32 and every g below it to 0 or a subnormal — what flush-to-zero mode turned
    /// into 0. Checked for three β2, MATLAB's 0.999 among them.
    #[test]
    fn the_square_floor_is_where_the_second_moment_term_leaves_the_normal_range() {
        for beta2 in [0.9f32, 0.999, 0.99999] {
            let floor = (f32::MIN_POSITIVE / (1.0 - beta2)).sqrt();
            let term = |g: f32| (1.0 - beta2) * g * g;
            let mut checked = 0;
            for e in -150 * 8..-17 * 8 {
                let g = 2f32.powf(e as f32 / 8.0);
                if g == 0.0 {
                    continue;
                }
                for g in [g, -g] {
                    if g.abs() >= floor {
                        assert!(term(g).is_normal(), "β2 {beta2}, g {g:e}: {:e}", term(g));
                    } else {
                        assert!(!term(g).is_normal(), "β2 {beta2}, g {g:e}: {:e}", term(g));
                    }
                    checked += 1;
                }
            }
            assert!(checked > 2000);
        }
    }

    /// A gradient below the square floor leaves the second moment at exactly β2·v (the term
    /// is 0, as under flush-to-zero), while its first moment still moves; one just above it
    /// adds its (normal) square.
    #[test]
    fn a_gradient_below_the_square_floor_adds_nothing_to_the_second_moment() {
        let (b1, b2) = (0.9f32, 0.999f32);
        let floor = (f32::MIN_POSITIVE / (1.0 - b2)).sqrt();
        for (g, adds) in [(floor * 0.75, false), (floor * 1.25, true)] {
            let mut adam = Adam::new(1, 1e-3, b1, b2, 1e-8);
            adam.m[0] = 1e-12;
            adam.v[0] = 1e-12;
            let mut p = [0.5f32];
            adam.step_all(&mut p, &[g], None);
            let expected_v = if adds {
                b2 * 1e-12 + (1.0 - b2) * g * g
            } else {
                b2 * 1e-12
            };
            assert_eq!(adam.v[0].to_bits(), expected_v.to_bits(), "g {g:e}");
            assert_eq!(adam.m[0], b1 * 1e-12 + (1.0 - b1) * g);
        }
    }

    #[test]
    fn tiny_moments_are_flushed_to_zero_not_left_subnormal() {
        let mut adam = Adam::new(1, 1e-3, 0.9, 0.999, 1e-8);
        let mut p = [0.0f32];
        adam.step_all(&mut p, &[1e-20], None);
        for _ in 0..20_000 {
            adam.step_all(&mut p, &[0.0], None);
        }
        assert_eq!(adam.m[0], 0.0);
        assert_eq!(adam.v[0], 0.0);
    }

    /// A tiny regression: fit y = sin(x0) + x1² on 64 points with Adam; the half-MSE drops
    /// from about 0.5 to below 0.01.
    #[test]
    fn tiny_regression_fits() {
        let mut rng = seed::stream(3, seed::Stream::Init);
        let mut net = Mlp::new(&[2, 32, 32, 1], &mut rng);
        let n = 64;
        let x: Vec<f32> = (0..2 * n).map(|_| rng.random_range(-1.5..1.5)).collect();
        let y: Vec<f32> = x.chunks(2).map(|p| p[0].sin() + p[1] * p[1]).collect();
        let mut ws = Workspace::new(&net, n);
        let mut grads = vec![0.0; net.params.len()];
        let mut adam = Adam::new(net.params.len(), 1e-2, 0.9, 0.999, 1e-8);
        let mut d = vec![0.0; n];
        let mut loss = f32::MAX;
        for _ in 0..2000 {
            net.forward(&x, n, &mut ws);
            let out = ws.output(n);
            loss = 0.0;
            for i in 0..n {
                let e = out[i] - y[i];
                loss += 0.5 * e * e / n as f32;
                d[i] = e / n as f32;
            }
            net.backward(&x, n, &mut ws, &d, &mut grads);
            adam.step_all(&mut net.params, &grads, None);
        }
        assert!(loss < 0.01, "final loss {loss}");
    }
}
