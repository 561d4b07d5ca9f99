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

use crate::seed;

/// Compiles `$generic` (an `#[inline(always)]` loop) for the baseline target and for AVX-512 and
/// AVX2 + FMA, and picks the best the CPU has at run time. For the hand-written hot loops only
/// (the matrix products are matrixmultiply's, which dispatches by itself). Rust never fuses a
/// multiply and an add into an FMA on its own, and `sqrt` and `/` are exact in every width, so
/// every version gives bit-identical results.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $generic:ident) => {
        simd_dispatch! { $(#[$meta])* $vis fn $name($($arg: $ty),*) -> () => $generic }
    };
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty => $generic:ident) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) -> $ret {
                    $generic($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $generic($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has the feature the function is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}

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
        for pair in sizes.windows(2) {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let weight = offset..offset + fan_in * fan_out;
            let bias = weight.end..weight.end + fan_out;
            offset = bias.end;
            layers.push(Layer {
                fan_in,
                fan_out,
                weight,
                bias,
            });
        }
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
    pub fn forward(&self, x: &[f32], batch: usize, ws: &mut Workspace) {
        debug_assert_eq!(x.len(), batch * self.inputs());
        debug_assert!(batch <= ws.max_batch);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, after) = ws.acts.split_at_mut(l);
            let input: &[f32] = if l == 0 { x } else { &before[l - 1] };
            let out = &mut after[0][..batch * layer.fan_out];
            affine(&self.params, layer, input, batch, out);
            if l < last {
                relu(out);
            }
        }
    }

    /// Gradient of a loss with respect to every parameter, written into `grads` (length
    /// `params.len()`), given `d_out = ∂loss/∂output` (`batch × outputs`), the same `x`, and
    /// the workspace of the `forward` call on it.
    pub fn backward(
        &self,
        x: &[f32],
        batch: usize,
        ws: &mut Workspace,
        d_out: &[f32],
        grads: &mut [f32],
    ) {
        debug_assert_eq!(grads.len(), self.params.len());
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
                layer.fan_in,
                batch,
                layer.fan_out,
                (input.as_ptr(), 1, layer.fan_in as isize),
                (delta.as_ptr(), layer.fan_out as isize, 1),
                0.0,
                (dw.as_mut_ptr(), layer.fan_out as isize, 1),
            );
            // db = column sums of delta
            column_sums(delta, &mut grads[layer.bias.clone()]);
            if l == 0 {
                break;
            }
            // d(input) = delta · Wᵀ, then through the ReLU of the layer below.
            let next = &mut lower[l - 1][..batch * layer.fan_in];
            gemm(
                batch,
                layer.fan_out,
                layer.fan_in,
                (delta.as_ptr(), layer.fan_out as isize, 1),
                (
                    self.params[layer.weight.clone()].as_ptr(),
                    1,
                    layer.fan_out as isize,
                ),
                0.0,
                (next.as_mut_ptr(), layer.fan_in as isize, 1),
            );
            relu_backward(next, input);
        }
    }

    /// Q-values of one observation into `out` (length `outputs`) without a workspace: the
    /// greedy-action path. Faster than sgemm's packing at batch 1; see [`axpy_layer`].
    pub fn forward_one(&self, x: &[f32], scratch: &mut [Vec<f32>; 2], out: &mut [f32]) {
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
}

simd_dispatch! {
    /// y += x · W for one row x, as a run of `y += x[k] · W[k, :]` over contiguous rows of W,
    /// skipping the zeros ReLU leaves.
    fn axpy_layer(w: &[f32], x: &[f32], y: &mut [f32]) => axpy_layer_generic
}

#[inline(always)]
fn axpy_layer_generic(w: &[f32], x: &[f32], y: &mut [f32]) {
    for (row, &xk) in w.chunks_exact(y.len()).zip(x) {
        if xk != 0.0 {
            for (yj, &wj) in y.iter_mut().zip(row) {
                *yj += xk * wj;
            }
        }
    }
}

simd_dispatch! {
    /// x ← max(x, 0).
    fn relu(x: &mut [f32]) => relu_generic
}

#[inline(always)]
fn relu_generic(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

simd_dispatch! {
    /// d ← d where the ReLU's output `a` is positive, else 0 (a branch-free select, so it
    /// vectorises).
    fn relu_backward(d: &mut [f32], a: &[f32]) => relu_backward_generic
}

#[inline(always)]
fn relu_backward_generic(d: &mut [f32], a: &[f32]) {
    for (d, &a) in d.iter_mut().zip(a) {
        *d = if a > 0.0 { *d } else { 0.0 };
    }
}

simd_dispatch! {
    /// sums ← column sums of the rows of `m` (row length `sums.len()`).
    fn column_sums(m: &[f32], sums: &mut [f32]) => column_sums_generic
}

#[inline(always)]
fn column_sums_generic(m: &[f32], sums: &mut [f32]) {
    sums.fill(0.0);
    for row in m.chunks_exact(sums.len()) {
        for (s, &x) in sums.iter_mut().zip(row) {
            *s += x;
        }
    }
}

simd_dispatch! {
    /// Σ (g + l2 · p)², the squared norm of a regularised gradient.
    pub(crate) fn regularized_sq_norm(g: &[f32], p: &[f32], l2: f32) -> f32 => regularized_sq_norm_generic
}

/// Sixteen independent partial sums, so the reduction vectorises (a single running sum is one
/// long chain of dependent adds, which measured ~100 µs for the 256-wide critic).
#[inline(always)]
fn regularized_sq_norm_generic(g: &[f32], p: &[f32], l2: f32) -> f32 {
    let mut acc = [0.0f32; 16];
    let (gc, pc) = (g.chunks_exact(16), p.chunks_exact(16));
    let (gr, pr) = (gc.remainder(), pc.remainder());
    for (g, p) in gc.zip(pc) {
        for i in 0..16 {
            let x = g[i] + l2 * p[i];
            acc[i] += x * x;
        }
    }
    let mut total = 0.0;
    for (g, p) in gr.iter().zip(pr) {
        let x = g + l2 * p;
        total += x * x;
    }
    total + acc.iter().sum::<f32>()
}

/// out = input · W + b for `batch` rows.
fn affine(params: &[f32], layer: &Layer, input: &[f32], batch: usize, out: &mut [f32]) {
    let bias = &params[layer.bias.clone()];
    for row in out.chunks_exact_mut(layer.fan_out) {
        row.copy_from_slice(bias);
    }
    gemm(
        batch,
        layer.fan_in,
        layer.fan_out,
        (input.as_ptr(), layer.fan_in as isize, 1),
        (
            params[layer.weight.clone()].as_ptr(),
            layer.fan_out as isize,
            1,
        ),
        1.0,
        (out.as_mut_ptr(), layer.fan_out as isize, 1),
    );
}

/// C (m × n) = A (m × k) · B (k × n) + beta · C, each given as (pointer, row stride, column
/// stride). Callers pass slices that cover the strided extents.
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: (*const f32, isize, isize),
    b: (*const f32, isize, isize),
    beta: f32,
    c: (*mut f32, isize, isize),
) {
    // SAFETY: every caller derives the pointers from slices of at least m·k, k·n and m·n
    // elements laid out with exactly these strides (checked by the gradient tests).
    unsafe {
        matrixmultiply::sgemm(
            m, k, n, 1.0, a.0, a.1, a.2, b.0, b.1, b.2, beta, c.0, c.1, c.2,
        );
    }
}

/// While alive, the current thread flushes subnormal floats to zero (x86's FTZ and DAZ bits of
/// MXCSR); dropping it restores the previous mode. Near-zero activations, gradients and Adam
/// moments of dead ReLU units otherwise turn subnormal a few hundred updates into training and
/// slow every product that touches them: measured 280 → 490 µs per 256-wide update. The result
/// stays deterministic: every update of a run runs in the same mode.
pub struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

impl FlushSubnormals {
    /// Turns flushing on for this thread.
    #[allow(clippy::new_without_default)]
    pub fn new() -> FlushSubnormals {
        #[cfg(target_arch = "x86_64")]
        {
            let mut saved: u32 = 0;
            // SAFETY: stmxcsr/ldmxcsr read and write the SSE control register of this thread
            // only; FTZ (bit 15) and DAZ (bit 6) change no other behaviour.
            unsafe {
                std::arch::asm!("stmxcsr [{}]", in(reg) &mut saved, options(nostack));
                let flushing = saved | 0x8040;
                std::arch::asm!("ldmxcsr [{}]", in(reg) &flushing, options(nostack));
            }
            FlushSubnormals { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        FlushSubnormals {}
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: restores the value read in `new`.
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &self.saved, options(nostack));
        }
    }
}

/// Buffers for forward and backward passes of up to `max_batch` rows, allocated once.
#[derive(Clone, Debug)]
pub struct Workspace {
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
            max_batch,
            acts,
            deltas,
        }
    }

    /// The outputs of the last forward pass (`batch × outputs`).
    pub fn output(&self, batch: usize) -> &[f32] {
        let last = self.acts.last().unwrap();
        &last[..batch * (last.len() / self.max_batch)]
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

/// Moments smaller than this are set to 0. With dead ReLU units Adam's moments decay
/// geometrically and would otherwise become subnormal floats within ~1,000 steps, which cost
/// 15–22 % of an update on x86 (measured); 1e-30 is far above f32's subnormal range (1.2e-38)
/// and far below any moment that moves a parameter.
const MOMENT_FLOOR: f32 = 1e-30;

/// The per-step constants of the Adam loop.
#[derive(Clone, Copy)]
struct AdamStep {
    beta1: f32,
    beta2: f32,
    /// 1 / (1 − β1ᵗ)
    c1: f32,
    /// 1 / (1 − β2ᵗ)
    c2: f32,
    learn_rate: f32,
    epsilon: f32,
    l2: f32,
    scale: f32,
    tau: f32,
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
    pub fn step(
        &mut self,
        params: &mut [f32],
        grads: &[f32],
        segments: &[Segment],
        mut target: Option<(&mut [f32], f32)>,
    ) {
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

/// One parameter's Adam update; returns the new parameter.
#[inline(always)]
fn adam_one(p: f32, g: f32, m: &mut f32, v: &mut f32, k: AdamStep) -> f32 {
    let g = k.scale * (g + k.l2 * p);
    let mut mi = k.beta1 * *m + (1.0 - k.beta1) * g;
    let mut vi = k.beta2 * *v + (1.0 - k.beta2) * g * g;
    if mi.abs() < MOMENT_FLOOR {
        mi = 0.0;
    }
    if vi < MOMENT_FLOOR {
        vi = 0.0;
    }
    *m = mi;
    *v = vi;
    p - k.learn_rate * (mi * k.c1) / ((vi * k.c2).sqrt() + k.epsilon)
}

simd_dispatch! {
    fn adam_plain(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) => adam_plain_generic
}

#[inline(always)]
fn adam_plain_generic(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *p = adam_one(*p, g, m, v, k);
    }
}

simd_dispatch! {
    fn adam_with_target(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: &mut [f32], k: AdamStep) => adam_with_target_generic
}

#[inline(always)]
fn adam_with_target_generic(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    t: &mut [f32],
    k: AdamStep,
) {
    let n = p.len();
    let (g, m, v, t) = (&g[..n], &mut m[..n], &mut v[..n], &mut t[..n]);
    for i in 0..n {
        let new = adam_one(p[i], g[i], &mut m[i], &mut v[i], k);
        p[i] = new;
        t[i] = k.tau * new + (1.0 - k.tau) * t[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The network in f64 with plain loops: the reference the fast path is checked against.
    fn reference_forward(net: &Mlp, params: &[f64], x: &[f64]) -> Vec<f64> {
        let mut a = x.to_vec();
        let last = net.layers().len() - 1;
        for (l, layer) in net.layers().iter().enumerate() {
            let mut out = vec![0.0; layer.fan_out];
            for (j, o) in out.iter_mut().enumerate() {
                let mut s = params[layer.bias.start + j];
                for k in 0..layer.fan_in {
                    s += params[layer.weight.start + k * layer.fan_out + j] * a[k];
                }
                *o = if l < last { s.max(0.0) } else { s };
            }
            a = out;
        }
        a
    }

    proptest! {
        /// Backward's gradient of loss = Σ c ⊙ Q over a batch equals central finite differences
        /// of the f64 reference network (step 1e-6; a ReLU kink inside ±1e-6 is improbable).
        #[test]
        fn gradients_match_finite_differences(
            seed in any::<u64>(),
            inputs in 1usize..6,
            hidden in 1usize..7,
            outputs in 1usize..5,
            batch in 1usize..5,
        ) {
            let mut rng = seed::stream(seed, seed::Stream::Init);
            let mut net = Mlp::new(&[inputs, hidden, hidden + 1, outputs], &mut rng);
            // Random biases too: with zero biases a dead unit feeds an exact 0 into the next
            // layer, putting its pre-activation on the ReLU kink.
            for p in &mut net.params {
                *p = rng.random_range(-1.0..1.0);
            }
            let x: Vec<f32> = (0..batch * inputs).map(|_| rng.random_range(-2.0..2.0)).collect();
            let c: Vec<f32> = (0..batch * outputs).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut ws = Workspace::new(&net, batch);
            net.forward(&x, batch, &mut ws);
            let d_out = c.clone();
            let mut grads = vec![0.0; net.params.len()];
            net.backward(&x, batch, &mut ws, &d_out, &mut grads);

            let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
            let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            let loss = |p: &[f64]| -> f64 {
                (0..batch).map(|b| {
                    let q = reference_forward(&net, p, &x64[b * inputs..(b + 1) * inputs]);
                    q.iter().zip(&c[b * outputs..]).map(|(q, &c)| q * c as f64).sum::<f64>()
                }).sum()
            };
            let h = 1e-6;
            for i in 0..p64.len() {
                let (mut plus, mut minus) = (p64.clone(), p64.clone());
                plus[i] += h;
                minus[i] -= h;
                let numeric = (loss(&plus) - loss(&minus)) / (2.0 * h);
                let tol = 1e-3 + 1e-3 * numeric.abs();
                prop_assert!((grads[i] as f64 - numeric).abs() < tol,
                    "param {i}: backward {} vs numeric {numeric}", grads[i]);
            }
        }

        /// The sgemm forward, the batch-1 path and the f64 reference agree.
        #[test]
        fn forward_paths_agree(seed in any::<u64>(), batch in 1usize..9) {
            let mut rng = seed::stream(seed, seed::Stream::Init);
            let net = Mlp::new(&[5, 16, 9, 4], &mut rng);
            let x: Vec<f32> = (0..batch * 5).map(|_| rng.random_range(-3.0..3.0)).collect();
            let mut ws = Workspace::new(&net, 8);
            net.forward(&x, batch, &mut ws);
            let mut scratch = [Vec::new(), Vec::new()];
            let mut one = [0.0; 4];
            let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
            for b in 0..batch {
                let row = &x[b * 5..(b + 1) * 5];
                net.forward_one(row, &mut scratch, &mut one);
                let reference = reference_forward(&net, &p64, &row.iter().map(|&v| v as f64).collect::<Vec<_>>());
                for j in 0..4 {
                    let fast = ws.output(batch)[b * 4 + j];
                    prop_assert!((fast - one[j]).abs() < 1e-4);
                    prop_assert!((fast as f64 - reference[j]).abs() < 1e-4);
                }
            }
        }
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
