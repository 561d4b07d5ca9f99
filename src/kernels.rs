//! kernels: the hot loops of the learner, and the one module of the crate that holds `unsafe`
//! code (the crate root denies it everywhere else). What is here: the run-time choice of SIMD
//! version ([`Simd`], [`force_simd`]) and the `simd_dispatch!` macro that compiles a loop for
//! AVX-512, AVX2 + FMA and the baseline target; the matrix product (`gemm`, a checked safe
//! wrapper around matrixmultiply's `sgemm`); and the hand-written loops of the Q-network —
//! the batch-1 layer, ReLU and its backward pass, column sums, the regularised squared norm
//! and Adam's fused update. Each `unsafe` block carries its SAFETY argument (clippy enforces
//! it); every SIMD version is checked against scalar references and against the others, bit
//! for bit, in this module's tests.

#![allow(unsafe_code)]
#![deny(clippy::undocumented_unsafe_blocks)]

/// A version of the hand-written hot loops (see [`force_simd`]). The matrix products are not
/// affected: matrixmultiply picks its own kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Simd {
    /// Compiled for AVX-512F (x86-64).
    Avx512,
    /// Compiled for AVX2 + FMA (x86-64).
    Avx2,
    /// Compiled for the baseline target (SSE2 on x86-64); runs on every CPU.
    Generic,
}

impl Simd {
    /// Every version, best first.
    pub const ALL: [Simd; 3] = [Simd::Avx512, Simd::Avx2, Simd::Generic];

    /// Whether this CPU can run this version.
    #[inline]
    pub fn is_available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Simd::Avx512 | Simd::Avx2 => false,
            Simd::Generic => true,
        }
    }

    /// The best version this CPU has: what the loops run unless [`force_simd`] says otherwise.
    #[inline]
    pub fn detected() -> Simd {
        if Simd::Avx512.is_available() {
            Simd::Avx512
        } else if Simd::Avx2.is_available() {
            Simd::Avx2
        } else {
            Simd::Generic
        }
    }
}

/// A forced version the CPU cannot run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "this CPU cannot run the {0:?} version of the hot loops (it has {detected:?} at best)",
    detected = Simd::detected()
)]
pub struct SimdUnavailable(pub Simd);

thread_local! {
    /// The calling thread's override of the detected version; `None`: detect.
    static FORCED_SIMD: std::cell::Cell<Option<Simd>> = const { std::cell::Cell::new(None) };
}

/// Overrides, for the calling thread only, which version of the hand-written loops runs:
/// `Some(version)` forces it, `None` returns to [`Simd::detected`]. For tests and benchmarks,
/// so every version can be checked and timed on one machine (`pickplace bench --simd`); a
/// version the CPU lacks is refused (running it would be undefined behaviour) and the setting
/// stays as it was. Other threads, and runs that never call this, keep the detected version.
pub fn force_simd(choice: Option<Simd>) -> Result<(), SimdUnavailable> {
    if let Some(simd) = choice.filter(|s| !s.is_available()) {
        return Err(SimdUnavailable(simd));
    }
    FORCED_SIMD.with(|f| f.set(choice));
    Ok(())
}

/// The version the calling thread's hand-written loops run now: forced, else detected. Only
/// ever a version [`Simd::is_available`] accepts.
#[inline]
pub fn active_simd() -> Simd {
    FORCED_SIMD
        .with(std::cell::Cell::get)
        .unwrap_or_else(Simd::detected)
}

/// Compiles `$generic` (an `#[inline(always)]` loop) for the baseline target and for AVX-512 and
/// AVX2 + FMA, and runs the version [`active_simd`] names: by default the best the CPU has.
/// For the hand-written hot loops only (the matrix products are matrixmultiply's, which
/// dispatches by itself). Rust never fuses a multiply and an add into an FMA on its own, and
/// `sqrt` and `/` are exact in every width, so every version gives bit-identical results (the
/// tests check each against a scalar reference, and against each other).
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
                match active_simd() {
                    // SAFETY: `active_simd` names only versions the CPU has (detected, or
                    // forced after `Simd::is_available` accepted it), and this one is compiled
                    // for exactly the features `Simd::Avx512.is_available` checks.
                    Simd::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above, for avx2 and fma.
                    Simd::Avx2 => return unsafe { avx2($($arg),*) },
                    Simd::Generic => {}
                }
            }
            $generic($($arg),*)
        }
    };
}

/// A matrix read from a slice: `rows × cols` values, element (i, j) at
/// `i · row_stride + j · col_stride`.
#[derive(Clone, Copy)]
pub(crate) struct Strided<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

impl Strided<'_> {
    /// Whether every element (i, j) lies in `data` (an empty matrix needs nothing).
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1)
                .checked_mul(self.row_stride)
                .zip((self.cols - 1).checked_mul(self.col_stride))
                .and_then(|(a, b)| a.checked_add(b))
                .is_some_and(|last| last < self.data.len())
    }
}

/// C = A · B + beta · C, with C `a.rows × b.cols` and row-major (exactly that many values):
/// matrixmultiply's `sgemm` with α = 1, strides passed through so nothing is transposed or
/// copied.
///
/// # Panics
/// If the inner dimensions differ, C is not `a.rows · b.cols` long, or A or B reaches past its
/// slice.
pub(crate) fn gemm(a: Strided<'_>, b: Strided<'_>, beta: f32, c: &mut [f32]) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert!(
        b.rows == k && a.in_bounds() && b.in_bounds() && Some(c.len()) == m.checked_mul(n),
        "gemm: A {m}×{k} (in {} values), B {}×{n} (in {}), C of {} values",
        a.data.len(),
        b.rows,
        b.data.len(),
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: every (i, p) < (m, k) of A is at i·rs + p·cs ≤ (m−1)·rs + (k−1)·cs, inside
    // `a.data` (checked above), and likewise for B; C is row-major m × n, exactly `c.len()`
    // values, so each (i, j) is its own element at i·n + j. C is a `&mut` borrow, so it
    // overlaps neither A nor B. Strides are at most a slice's length, so they fit an isize.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.data.as_ptr(),
            a.row_stride as isize,
            a.col_stride as isize,
            b.data.as_ptr(),
            b.row_stride as isize,
            b.col_stride as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

simd_dispatch! {
    /// y += x · W for one row x, as a run of `y += x[k] · W[k, :]` over contiguous rows of W,
    /// skipping the zeros ReLU leaves.
    pub(crate) fn axpy_layer(w: &[f32], x: &[f32], y: &mut [f32]) => axpy_layer_generic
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
    pub(crate) fn relu(x: &mut [f32]) => relu_generic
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
    pub(crate) fn relu_backward(d: &mut [f32], a: &[f32]) => relu_backward_generic
}

#[inline(always)]
fn relu_backward_generic(d: &mut [f32], a: &[f32]) {
    for (d, &a) in d.iter_mut().zip(a) {
        *d = if a > 0.0 { *d } else { 0.0 };
    }
}

simd_dispatch! {
    /// sums ← column sums of the rows of `m` (row length `sums.len()`).
    pub(crate) fn column_sums(m: &[f32], sums: &mut [f32]) => column_sums_generic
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

/// Moments smaller than this are set to 0. With dead ReLU units Adam's moments decay
/// geometrically and would otherwise become subnormal floats within ~1,000 steps, which cost
/// 15–22 % of an update on x86 (measured); 1e-30 is far above f32's subnormal range (1.2e-38)
/// and far below any moment that moves a parameter.
pub(crate) const MOMENT_FLOOR: f32 = 1e-30;

/// The per-step constants of the Adam loop.
#[derive(Clone, Copy)]
pub(crate) struct AdamStep {
    pub(crate) beta1: f32,
    pub(crate) beta2: f32,
    /// 1 / (1 − β1ᵗ)
    pub(crate) c1: f32,
    /// 1 / (1 − β2ᵗ)
    pub(crate) c2: f32,
    pub(crate) learn_rate: f32,
    pub(crate) epsilon: f32,
    pub(crate) l2: f32,
    pub(crate) scale: f32,
    pub(crate) tau: f32,
    /// √(f32::MIN_POSITIVE / (1 − β2)): below it (1 − β2) · g · g is not a normal f32.
    ///
    /// Updates used to run with x86's flush-to-zero mode switched on around them (an MXCSR
    /// guard, removed: Rust code may not run under a floating-point mode it did not set), which
    /// turned such products into 0. They are common: the L2 term shrinks the weights of dead
    /// units to 1e-25…1e-30, and g = l2 · p then squares far below f32's range (14,000 of the
    /// 70,000 parameters of the 256-wide bench fixture after 10,000 updates). As subnormal
    /// arithmetic each costs a microcode assist: measured on this Zen 5, the 256-wide Adam step
    /// took 57 µs instead of 18 µs and a whole update 261 µs instead of 226 µs (the fixture,
    /// flush-to-zero on and off in alternating blocks in one process). Giving those g a square
    /// of 0 here is the same arithmetic as the flush, without the mode: the update then costs
    /// the same with the mode on or off. No other product of an update was found to leave the
    /// normal range (activations, deltas, gradients and moments hold no subnormal value).
    pub(crate) square_floor: f32,
}

/// One parameter's Adam update; returns the new parameter.
#[inline(always)]
pub(crate) fn adam_one(p: f32, g: f32, m: &mut f32, v: &mut f32, k: AdamStep) -> f32 {
    let g = k.scale * (g + k.l2 * p);
    let mut mi = k.beta1 * *m + (1.0 - k.beta1) * g;
    // See `AdamStep::square_floor`: g below it adds exactly what flush-to-zero mode added, 0.
    let gs = if g.abs() < k.square_floor { 0.0 } else { g };
    let mut vi = k.beta2 * *v + (1.0 - k.beta2) * gs * gs;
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
    pub(crate) fn adam_plain(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) => adam_plain_generic
}

#[inline(always)]
fn adam_plain_generic(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *p = adam_one(*p, g, m, v, k);
    }
}

simd_dispatch! {
    pub(crate) fn adam_with_target(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: &mut [f32], k: AdamStep) => adam_with_target_generic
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
    use crate::seed;
    use proptest::prelude::*;

    /// `got` is within `tol` of `want`, or an error naming `what` and where.
    fn close(what: &str, i: usize, got: f32, want: f64, tol: f64) -> Result<(), String> {
        if (got as f64 - want).abs() <= tol {
            Ok(())
        } else {
            Err(format!(
                "{what}[{i}]: {got} vs reference {want} (tolerance {tol:e})"
            ))
        }
    }

    /// Each hand-written loop on random data of length `n` against a plain scalar reference
    /// (f64 where it rounds), with these tolerances:
    /// - `relu`, `relu_backward`: exact (a max and a select do not round);
    /// - `axpy_layer` (x · W over 5 rows) and `column_sums` (over 7 rows): 1e-5 · (1 + Σ|terms|),
    ///   some f32 ulps of the sum's magnitude;
    /// - `regularized_sq_norm`: relative 1e-5 (n ≤ ~1,000 squares, all positive);
    /// - Adam with and without the target: 1e-6 · (1 + |value|) for parameters, moments and
    ///   target (a few ulps of values of order 1; the step itself is lr-small).
    ///
    /// Returns every output, for comparing versions bit for bit.
    fn check_loops(seed: u64, n: usize) -> Result<Vec<f32>, String> {
        let mut data = Draws {
            rng: seed::stream(seed, seed::Stream::Init),
        };
        let mut seen = check_relu(&mut data, n)?;
        seen.extend(check_relu_backward(&mut data, n)?);
        seen.extend(check_axpy_layer(&mut data, n)?);
        seen.extend(check_column_sums(&mut data, n)?);
        let (g, p) = (data.draw(n, -1.0, 1.0), data.draw(n, -1.0, 1.0));
        seen.push(check_regularized_sq_norm(&g, &p)?);
        seen.extend(check_adam(&mut data, &g, &p)?);
        Ok(seen)
    }

    /// The random inputs of [`check_loops`], drawn in turn from one generator.
    struct Draws {
        rng: seed::Rng,
    }

    impl Draws {
        /// `len` values uniform in `lo..hi`, but an exact zero at every index ≡ 3 (mod 11).
        fn draw(&mut self, len: usize, lo: f32, hi: f32) -> Vec<f32> {
            (0..len)
                .map(|i| match i % 11 {
                    3 => 0.0, // exact zeros: ReLU's dead units, axpy's skipped rows
                    _ => self.rng.random_range(lo..hi),
                })
                .collect()
        }
    }

    /// `relu` on `n` values, exactly against max(x, 0). Returns its output.
    fn check_relu(data: &mut Draws, n: usize) -> Result<Vec<f32>, String> {
        let mut x = data.draw(n, -2.0, 2.0);
        let orig = x.clone();
        relu(&mut x);
        for (i, (&got, &o)) in x.iter().zip(&orig).enumerate() {
            let want = if o > 0.0 { o } else { 0.0 };
            if got != want {
                return Err(format!("relu[{i}] of {o}: {got}, expected {want}"));
            }
        }
        Ok(x)
    }

    /// `relu_backward` on `n` values, exactly against the gradient where the activation is
    /// positive and 0 elsewhere. Returns its output.
    fn check_relu_backward(data: &mut Draws, n: usize) -> Result<Vec<f32>, String> {
        let (mut d, a) = (data.draw(n, -1.0, 1.0), data.draw(n, -1.0, 1.0));
        let d0 = d.clone();
        relu_backward(&mut d, &a);
        for i in 0..n {
            let want = if a[i] > 0.0 { d0[i] } else { 0.0 };
            if d[i] != want {
                return Err(format!("relu_backward[{i}]: {}, expected {want}", d[i]));
            }
        }
        Ok(d)
    }

    /// `axpy_layer` (y += x · W over 5 rows of `n`) against the f64 sum. Returns y.
    fn check_axpy_layer(data: &mut Draws, n: usize) -> Result<Vec<f32>, String> {
        let rows = 5;
        let (w, xin, mut y) = (
            data.draw(rows * n, -1.0, 1.0),
            data.draw(rows, -2.0, 2.0),
            data.draw(n, -1.0, 1.0),
        );
        let y0 = y.clone();
        axpy_layer(&w, &xin, &mut y);
        for j in 0..n {
            let terms = (0..rows).map(|k| xin[k] as f64 * w[k * n + j] as f64);
            let want = y0[j] as f64 + terms.clone().sum::<f64>();
            let mag = y0[j].abs() as f64 + terms.map(f64::abs).sum::<f64>();
            close("axpy_layer", j, y[j], want, 1e-5 * (1.0 + mag))?;
        }
        Ok(y)
    }

    /// `column_sums` of 7 rows of `n` against the f64 sums. Returns the sums.
    fn check_column_sums(data: &mut Draws, n: usize) -> Result<Vec<f32>, String> {
        let rows = 7;
        let m = data.draw(rows * n, -3.0, 3.0);
        let mut sums = vec![f32::NAN; n];
        column_sums(&m, &mut sums);
        for j in 0..n {
            let col = (0..rows).map(|r| m[r * n + j] as f64);
            let mag = col.clone().map(f64::abs).sum::<f64>();
            close("column_sums", j, sums[j], col.sum(), 1e-5 * (1.0 + mag))?;
        }
        Ok(sums)
    }

    /// `regularized_sq_norm` of gradient `g` and parameters `p` (L2 0.01) against the f64 sum.
    /// Returns the norm.
    fn check_regularized_sq_norm(g: &[f32], p: &[f32]) -> Result<f32, String> {
        let l2 = 0.01f32;
        let got = regularized_sq_norm(g, p, l2);
        let want: f64 = (0..g.len())
            .map(|i| (g[i] as f64 + l2 as f64 * p[i] as f64).powi(2))
            .sum();
        close("regularized_sq_norm", 0, got, want, 1e-5 * want)?;
        Ok(got)
    }

    /// The Adam step [`check_adam`] takes: step 3, with clipping and L2.
    fn adam_at_step_3() -> AdamStep {
        let (b1, b2) = (0.9f32, 0.999f32);
        AdamStep {
            beta1: b1,
            beta2: b2,
            c1: 1.0 / (1.0 - b1.powi(3)),
            c2: 1.0 / (1.0 - b2.powi(3)),
            learn_rate: 1e-2,
            epsilon: 1e-8,
            l2: 1e-3,
            scale: 0.7,
            tau: 0.05,
            square_floor: (f32::MIN_POSITIVE / (1.0 - b2)).sqrt(),
        }
    }

    /// One element after an Adam step, in f64.
    struct AdamExpected {
        p: f64,
        m: f64,
        v: f64,
        target: f64,
    }

    /// The Adam step `k` on one element in f64: gradient `g`, parameter `p`, moments `m` and
    /// `v`, target `t`.
    fn adam_reference(k: AdamStep, g: f32, p: f32, m: f32, v: f32, t: f32) -> AdamExpected {
        let f = |v: f32| v as f64;
        let (b1, b2) = (f(k.beta1), f(k.beta2));
        let gi = f(k.scale) * (f(g) + f(k.l2) * f(p));
        let mut mi = b1 * f(m) + (1.0 - b1) * gi;
        let mut vi = b2 * f(v) + (1.0 - b2) * gi * gi;
        if mi.abs() < MOMENT_FLOOR as f64 {
            mi = 0.0;
        }
        if vi < MOMENT_FLOOR as f64 {
            vi = 0.0;
        }
        let pi = f(p) - f(k.learn_rate) * (mi * f(k.c1)) / ((vi * f(k.c2)).sqrt() + f(k.epsilon));
        let ti = f(k.tau) * pi + (1.0 - f(k.tau)) * f(t);
        AdamExpected {
            p: pi,
            m: mi,
            v: vi,
            target: ti,
        }
    }

    /// `adam_plain` and `adam_with_target` on gradient `g` and parameters `p`, from moments of
    /// the size a few steps leave, against [`adam_reference`]; `adam_plain` must leave the
    /// target alone. Returns the parameters, moments and target of each, plain first.
    fn check_adam(data: &mut Draws, g: &[f32], p: &[f32]) -> Result<Vec<f32>, String> {
        let n = g.len();
        let k = adam_at_step_3();
        let (m0, v0) = (data.draw(n, -0.1, 0.1), data.draw(n, 0.0, 0.01));
        let t0 = data.draw(n, -1.0, 1.0);
        let tol = |v: f64| 1e-6 * (1.0 + v.abs());
        let mut seen = Vec::new();
        for with_target in [false, true] {
            let (mut p1, mut m1, mut v1, mut t1) = (p.to_vec(), m0.clone(), v0.clone(), t0.clone());
            if with_target {
                adam_with_target(&mut p1, g, &mut m1, &mut v1, &mut t1, k);
            } else {
                adam_plain(&mut p1, g, &mut m1, &mut v1, k);
            }
            for i in 0..n {
                let want = adam_reference(k, g[i], p[i], m0[i], v0[i], t0[i]);
                close("adam p", i, p1[i], want.p, tol(want.p))?;
                close("adam m", i, m1[i], want.m, tol(want.m))?;
                close("adam v", i, v1[i], want.v, tol(want.v))?;
                if with_target {
                    close("adam target", i, t1[i], want.target, tol(want.target))?;
                } else if t1 != t0 {
                    return Err("adam_plain moved the target".into());
                }
            }
            seen.extend(p1.iter().chain(&m1).chain(&v1).chain(&t1));
        }
        Ok(seen)
    }

    proptest! {
        /// See [`check_loops`]; under the detected SIMD version.
        #[test]
        fn loops_match_the_scalar_reference(seed in any::<u64>(), n in 1usize..300) {
            check_loops(seed, n).map_err(TestCaseError::fail)?;
        }
    }

    /// Every version of the hand-written loops (AVX-512, AVX2 + FMA, generic), forced in turn on
    /// this thread, passes each loop's check against its scalar reference (tolerances stated at
    /// [`check_loops`]) on sizes that exercise full vectors and remainders, and the versions
    /// agree with each other bit for bit, as the module doc claims (no FMA contraction, exact
    /// sqrt and division). A version the CPU lacks is skipped with a message.
    #[test]
    fn every_simd_version_of_the_loops_passes_its_checks_and_agrees_bit_for_bit() {
        let mut results: Vec<(Simd, Vec<u32>)> = Vec::new();
        for simd in Simd::ALL {
            if let Err(e) = force_simd(Some(simd)) {
                println!("skipping the {simd:?} version: {e}");
                assert!(!simd.is_available() && active_simd() == Simd::detected());
                continue;
            }
            let mut seen = Vec::new();
            for n in [1, 7, 8, 15, 16, 17, 31, 33, 64, 100, 1031] {
                for seed in 0..3 {
                    let out = check_loops(seed, n).unwrap_or_else(|e| panic!("{simd:?}: {e}"));
                    seen.extend(out);
                }
            }
            results.push((simd, seen.iter().map(|v| v.to_bits()).collect()));
        }
        force_simd(None).unwrap();
        let generic = &results.last().expect("the generic version always runs").1;
        assert_eq!(results.last().unwrap().0, Simd::Generic);
        for (simd, bits) in &results {
            assert!(bits == generic, "{simd:?} differs from the generic version");
        }
    }

    /// By hand: a 2×3 times 3×2 product, once with B read transposed through its strides, and
    /// with beta = 1 adding onto C.
    #[test]
    fn gemm_multiplies_through_strides() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0]; // 3×2, row-major
        let bt = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]; // the same, stored as its 2×3 transpose
        let m = |data| Strided {
            data,
            rows: 2,
            cols: 3,
            row_stride: 3,
            col_stride: 1,
        };
        let mut c = [0.0; 4];
        gemm(
            m(&a),
            Strided {
                data: &b,
                rows: 3,
                cols: 2,
                row_stride: 2,
                col_stride: 1,
            },
            0.0,
            &mut c,
        );
        assert_eq!(c, [4.0, 5.0, 10.0, 11.0]);
        gemm(
            m(&a),
            Strided {
                data: &bt,
                rows: 3,
                cols: 2,
                row_stride: 1,
                col_stride: 3,
            },
            1.0,
            &mut c,
        );
        assert_eq!(c, [8.0, 10.0, 20.0, 22.0]);
    }

    #[test]
    #[should_panic(expected = "gemm: A 2×3 (in 5 values)")]
    fn gemm_refuses_a_matrix_past_its_slice() {
        let a = [1.0; 5];
        let b = [1.0; 6];
        let mut c = [0.0; 4];
        gemm(
            Strided {
                data: &a,
                rows: 2,
                cols: 3,
                row_stride: 3,
                col_stride: 1,
            },
            Strided {
                data: &b,
                rows: 3,
                cols: 2,
                row_stride: 2,
                col_stride: 1,
            },
            0.0,
            &mut c,
        );
    }

    #[test]
    fn forcing_a_version_is_per_thread_and_refuses_what_the_cpu_lacks() {
        force_simd(Some(Simd::Generic)).unwrap();
        assert_eq!(active_simd(), Simd::Generic);
        std::thread::spawn(|| assert_eq!(active_simd(), Simd::detected()))
            .join()
            .unwrap();
        for simd in Simd::ALL {
            assert_eq!(force_simd(Some(simd)).is_ok(), simd.is_available());
        }
        force_simd(None).unwrap();
        assert_eq!(active_simd(), Simd::detected());
        assert!(Simd::Generic.is_available() && Simd::detected().is_available());
    }
}
