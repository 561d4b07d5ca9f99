//! learner › entity: an object-centric critic for PickPlace whose parameters do not depend on
//! the number of objects N or of locations M (issue 20, §2). The entities are the M locations:
//! each is described by a few local facts ([`FEATURES`] of them, never a one-hot over M), one
//! shared network φ embeds every location, a masked pooling over the row's locations gives a
//! context, and two shared heads read the Q-values off the embeddings — Deep Sets (Zaheer et al.
//! 2017) with the move actions read from their own location's embedding.
//!
//! # The network
//! For a state with M locations, features `x_k` (k = 1..M) and the arm at location a:
//! - `h_k = φ(x_k)`, an MLP with ReLU on every layer (its last width is the embedding width H);
//! - `g` = the mean of the row's `h_k` ([`Pooling::Mean`]), or that mean followed by the sum
//!   over the row's locations divided by 8 ([`Pooling::MeanAndSum`]);
//! - `Q(move to k) = ψ([h_k ; g])`, one scalar, for every k;
//! - `[Q(pick), Q(place)] = ρ([h_a ; g])`: pick and place act at the arm's location, so ρ reads
//!   that location's embedding beside the context.
//!
//! The output row is `2 + M` values in the lesson's action order (index 0 pick, 1 place,
//! 2 + (k − 1) move to location k). ψ and ρ are MLPs with ReLU hidden layers and a linear
//! output. The parameters are φ's, ψ's and ρ's, in one flat `f32` vector laid out as
//! [`super::qnet::Mlp`]'s (layer after layer, `W` of shape `[in, out]` row-major then `b`): φ's
//! layers, then ψ's, then ρ's ([`EntityCritic::layers`]).
//!
//! # Batches of mixed sizes
//! [`EntityBatch`] holds rows of encoded states padded to a common `max_locations`, with each
//! row's location count and arm location, so rows of different (N, M) mix in one batch. The
//! forward pass reads only the rows' real locations (padding is never read, so it cannot
//! change any output, bit for bit) and numbers their distinct feature vectors — most locations
//! of a batch are alike, and the encoder's features are 0/1 — so φ runs once per distinct
//! vector, one matrix product per layer; it pools row by row in a fixed order, and computes
//! ψ's first layer as `(h_k · W_h) + (g · W_g + b)` with `h · W_h` done once per distinct
//! vector and `g · W_g` once per row. The backward pass sums the gradients of a distinct
//! vector's locations before φ. Outputs past a row's `2 + M` are `−∞`. Everything runs on the
//! calling thread in a fixed summation order.

use std::ops::Range;

use rand::Rng as _;

use super::qnet::Layer;
use crate::env::entities;
use crate::env::pick_place::{State, Task};
use crate::kernels::{Strided, axpy_layer, column_sums, gemm, relu, relu_backward};
use crate::seed;

pub use crate::env::entities::{FEATURES, feature};

/// The pooled sum of [`Pooling::MeanAndSum`] is scaled by this (1/8, exact in binary).
pub const SUM_SCALE: f32 = 0.125;

/// Errors at the entity critic's edges: bad sizes, states, or buffers of the wrong shape.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EntityError {
    /// A network width is 0, or φ has no layer.
    #[error("entity critic sizes: {0}")]
    Sizes(String),
    /// The batch already holds its capacity of rows.
    #[error("the entity batch is full ({capacity} rows)")]
    BatchFull {
        /// Rows the batch holds at most.
        capacity: usize,
    },
    /// A row with more locations than the batch pads to, or with none.
    #[error("a row of {locations} locations does not fit a batch padded to 1..={max} locations")]
    Locations {
        /// Locations of the row.
        locations: usize,
        /// The batch's padded width.
        max: usize,
    },
    /// A state that is not one of the task's (a position past M, an arm at 0, …).
    #[error(
        "state out of range for the task of {objects} objects on {locations} locations: {what}"
    )]
    State {
        /// N.
        objects: usize,
        /// M.
        locations: usize,
        /// The offending field and value.
        what: String,
    },
    /// The arm's location of a row of raw features is not one of its locations.
    #[error("arm at location index {arm} of a row of {locations} locations")]
    Arm {
        /// The 0-based arm index given.
        arm: usize,
        /// Locations of the row.
        locations: usize,
    },
    /// A buffer of the wrong length.
    #[error("{what} has {got} values, expected {expected}")]
    Length {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length expected.
        expected: usize,
    },
    /// A batch (or row range) larger than the workspace, or a workspace of another critic.
    #[error("workspace: {0}")]
    Workspace(String),
}

/// How the embeddings of a row's locations are pooled into the context `g`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pooling {
    /// `g` = the mean over the row's locations (width H): the design's pooling. Counts reach the
    /// heads only as fractions of M.
    Mean,
    /// `g` = [mean ; sum · 1/8] (width 2H): the heads also see counts (misplaced objects, valid
    /// picks under the arm) that do not shrink as M grows.
    MeanAndSum,
}

/// The widths of an entity critic: φ's layers, the heads' hidden layers and the pooling.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct EntitySizes {
    /// Output widths of φ's layers, all ReLU; the last is the embedding width H.
    pub embed: Vec<usize>,
    /// Hidden widths of ψ and of ρ (ReLU); ψ then outputs 1 value, ρ 2.
    pub head: Vec<usize>,
    /// The pooling.
    pub pooling: Pooling,
}

impl EntitySizes {
    /// The standard shape at width `width`: φ = F → W → W, ψ and ρ with one hidden layer of W.
    pub fn with_width(width: usize, pooling: Pooling) -> EntitySizes {
        EntitySizes {
            embed: vec![width, width],
            head: vec![width],
            pooling,
        }
    }

    /// H, the embedding width (φ's last width; 0 when φ has no layer).
    pub fn embedding(&self) -> usize {
        self.embed.last().copied().unwrap_or(0)
    }

    /// Width of the context `g`: H, or 2H with the sum.
    pub fn context(&self) -> usize {
        match self.pooling {
            Pooling::Mean => self.embedding(),
            Pooling::MeanAndSum => 2 * self.embedding(),
        }
    }

    /// Checks that φ has a layer and that no width is 0.
    pub fn validate(&self) -> Result<(), EntityError> {
        if self.embed.is_empty() {
            return Err(EntityError::Sizes("φ needs at least one layer".into()));
        }
        if self.embed.iter().chain(&self.head).any(|&w| w == 0) {
            return Err(EntityError::Sizes(format!(
                "every width must be at least 1 (embed {:?}, head {:?})",
                self.embed, self.head
            )));
        }
        Ok(())
    }
}

/// Writes the features of state `s` of `task` into `out` (M × [`FEATURES`], location 1 first;
/// see [`feature`] for each entry). A target 0 (a hindsight relabel's) matches no location.
///
/// Returns an error, writing nothing, if `out` is not M × F long or `s` has a position past M,
/// an arm outside 1..=M or an arm state past N.
pub fn encode_state(task: Task, s: &State, out: &mut [f32]) -> Result<(), EntityError> {
    let m = task.locations();
    if out.len() != m * FEATURES {
        return Err(EntityError::Length {
            what: "the feature buffer",
            got: out.len(),
            expected: m * FEATURES,
        });
    }
    check_state(task, s)?;
    entities::encode(task, s, out);
    Ok(())
}

/// The ranges [`encode_state`] needs: positions and targets 0..=M, the arm 1..=M, its load
/// 0..=N.
fn check_state(task: Task, s: &State) -> Result<(), EntityError> {
    let (n, m) = (task.objects(), task.locations());
    let bad = |what: String| EntityError::State {
        objects: n,
        locations: m,
        what,
    };
    if !(1..=m).contains(&(s.arm_pos as usize)) {
        return Err(bad(format!("arm_pos = {}", s.arm_pos)));
    }
    if s.arm_state as usize > n {
        return Err(bad(format!("arm_state = {}", s.arm_state)));
    }
    for i in 0..n {
        if s.objects_pos[i] as usize > m {
            return Err(bad(format!("objects_pos[{i}] = {}", s.objects_pos[i])));
        }
        if s.target_pos[i] as usize > m {
            return Err(bad(format!("target_pos[{i}] = {}", s.target_pos[i])));
        }
    }
    Ok(())
}

/// Rows of encoded states padded to `max_locations` locations: a `capacity × max_locations ×
/// FEATURES` tensor with each row's location count and arm location. Allocated once; `clear`
/// and refill it for every batch.
#[derive(Clone, Debug)]
pub struct EntityBatch {
    capacity: usize,
    max_locations: usize,
    features: Vec<f32>,
    counts: Vec<usize>,
    arms: Vec<usize>,
}

impl EntityBatch {
    /// An empty batch of up to `capacity` rows of at most `max_locations` locations.
    pub fn new(capacity: usize, max_locations: usize) -> Result<EntityBatch, EntityError> {
        if max_locations == 0 {
            return Err(EntityError::Locations {
                locations: 0,
                max: 0,
            });
        }
        Ok(EntityBatch {
            capacity,
            max_locations,
            features: vec![0.0; capacity * max_locations * FEATURES],
            counts: Vec::with_capacity(capacity),
            arms: Vec::with_capacity(capacity),
        })
    }

    /// Forgets every row (the buffers stay).
    pub fn clear(&mut self) {
        self.counts.clear();
        self.arms.clear();
    }

    /// Appends state `s` of `task`, encoded by [`encode_state`] (padding locations are zeros).
    pub fn push(&mut self, task: Task, s: &State) -> Result<(), EntityError> {
        let m = task.locations();
        let row = self.next_row(m)?;
        let stride = self.max_locations * FEATURES;
        let x = &mut self.features[row * stride..(row + 1) * stride];
        encode_state(task, s, &mut x[..m * FEATURES])?;
        x[m * FEATURES..].fill(0.0);
        self.counts.push(m);
        self.arms.push(s.arm_pos as usize - 1);
        Ok(())
    }

    /// Appends a row given as features (`locations × FEATURES`, e.g. a belief's expected
    /// features) with the arm at 0-based location index `arm`.
    pub fn push_features(&mut self, features: &[f32], arm: usize) -> Result<(), EntityError> {
        let m = features.len() / FEATURES;
        if features.len() != m * FEATURES {
            return Err(EntityError::Length {
                what: "the row's features",
                got: features.len(),
                expected: m.max(1) * FEATURES,
            });
        }
        if arm >= m {
            return Err(EntityError::Arm { arm, locations: m });
        }
        let row = self.next_row(m)?;
        let stride = self.max_locations * FEATURES;
        let x = &mut self.features[row * stride..(row + 1) * stride];
        x[..features.len()].copy_from_slice(features);
        x[features.len()..].fill(0.0);
        self.counts.push(m);
        self.arms.push(arm);
        Ok(())
    }

    /// The index of the next row, if a row of `m` locations fits.
    fn next_row(&self, m: usize) -> Result<usize, EntityError> {
        if self.counts.len() == self.capacity {
            return Err(EntityError::BatchFull {
                capacity: self.capacity,
            });
        }
        if m == 0 || m > self.max_locations {
            return Err(EntityError::Locations {
                locations: m,
                max: self.max_locations,
            });
        }
        Ok(self.counts.len())
    }

    /// Rows held.
    pub fn rows(&self) -> usize {
        self.counts.len()
    }

    /// Rows it can hold.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The padded number of locations of every row.
    pub fn max_locations(&self) -> usize {
        self.max_locations
    }

    /// Width of an output row of a forward pass on this batch: 2 + `max_locations`.
    pub fn outputs(&self) -> usize {
        2 + self.max_locations
    }

    /// Location count of each row.
    pub fn counts(&self) -> &[usize] {
        &self.counts
    }

    /// 0-based arm location of each row.
    pub fn arms(&self) -> &[usize] {
        &self.arms
    }

    /// The padded features of row `row` (`max_locations × FEATURES`), or `None` past the rows.
    pub fn row(&self, row: usize) -> Option<&[f32]> {
        let stride = self.max_locations * FEATURES;
        (row < self.rows()).then(|| &self.features[row * stride..(row + 1) * stride])
    }
}

/// The entity critic: φ, ψ and ρ with all parameters in one flat buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct EntityCritic {
    sizes: EntitySizes,
    /// φ's layers, then ψ's, then ρ's.
    layers: Vec<Layer>,
    /// How many of `layers` are φ's and ψ's (ρ's are the rest).
    phi_len: usize,
    psi_len: usize,
    /// All weights and biases, layer after layer.
    pub params: Vec<f32>,
}

impl EntityCritic {
    /// A critic of widths `sizes` with Glorot-uniform weights (U(−a, a), a = √(6 / (fan_in +
    /// fan_out)), as [`super::qnet::Mlp::new`]) and zero biases.
    pub fn new(sizes: &EntitySizes, rng: &mut seed::Rng) -> Result<EntityCritic, EntityError> {
        let mut net = EntityCritic::zeros(sizes)?;
        for layer in net.layers.clone() {
            let a = (6.0 / (layer.fan_in + layer.fan_out) as f64).sqrt() as f32;
            for w in &mut net.params[layer.weight] {
                *w = rng.random_range(-a..a);
            }
        }
        Ok(net)
    }

    /// A critic of widths `sizes` with every parameter 0 (to be filled from a checkpoint).
    pub fn zeros(sizes: &EntitySizes) -> Result<EntityCritic, EntityError> {
        sizes.validate()?;
        let (h, c) = (sizes.embedding(), sizes.context());
        let chain = |input: usize, widths: &[usize], output: Option<usize>| {
            let mut v = vec![input];
            v.extend(widths);
            v.extend(output);
            v
        };
        let stacks = [
            chain(FEATURES, &sizes.embed, None),
            chain(h + c, &sizes.head, Some(1)),
            chain(h + c, &sizes.head, Some(2)),
        ];
        let mut layers = Vec::new();
        let mut offset = 0;
        for widths in &stacks {
            Layer::chain(widths, &mut offset, &mut layers);
        }
        Ok(EntityCritic {
            sizes: sizes.clone(),
            phi_len: stacks[0].len() - 1,
            psi_len: stacks[1].len() - 1,
            layers,
            params: vec![0.0; offset],
        })
    }

    /// The widths it was made with.
    pub fn sizes(&self) -> &EntitySizes {
        &self.sizes
    }

    /// Every layer's place in the flat buffer: φ's (input first), then ψ's, then ρ's. ψ's and
    /// ρ's first layers read `[h ; g]`: their first H rows of `W` multiply the embedding, the
    /// rest the context.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// φ's layers.
    pub fn phi(&self) -> &[Layer] {
        &self.layers[..self.phi_len]
    }

    /// ψ's layers (the move head).
    pub fn psi(&self) -> &[Layer] {
        &self.layers[self.phi_len..self.phi_len + self.psi_len]
    }

    /// ρ's layers (the pick/place head).
    pub fn rho(&self) -> &[Layer] {
        &self.layers[self.phi_len + self.psi_len..]
    }

    /// Replaces every parameter (e.g. from a checkpoint or the target network).
    pub fn set_params(&mut self, params: &[f32]) -> Result<(), EntityError> {
        if params.len() != self.params.len() {
            return Err(EntityError::Length {
                what: "the parameters",
                got: params.len(),
                expected: self.params.len(),
            });
        }
        self.params.copy_from_slice(params);
        Ok(())
    }

    /// Q-values of rows `rows` of `batch` (all rows of up to the workspace's size); the
    /// outputs, `rows.len() × batch.outputs()` with `−∞` past each row's `2 + M`, are
    /// `ws.output()`. Keeps what [`EntityCritic::backward`] needs in `ws`.
    ///
    /// φ runs once per distinct feature vector of the rows (bit for bit the same vector, the
    /// same embedding), and so does ψ's `h · W_h`: most locations of a batch are alike (an
    /// empty location off every target, its neighbours empty).
    pub fn forward(
        &self,
        batch: &EntityBatch,
        rows: Range<usize>,
        ws: &mut EntityWorkspace,
    ) -> Result<(), EntityError> {
        if rows.start > rows.end || rows.end > batch.rows() {
            return Err(EntityError::Workspace(format!(
                "rows {rows:?} of a batch of {} rows",
                batch.rows()
            )));
        }
        ws.check(self, rows.len(), batch.max_locations)?;
        let n_rows = rows.len();
        let stride = batch.max_locations;
        let (h, c) = (self.sizes.embedding(), self.sizes.context());
        ws.rows = n_rows;
        ws.stride = stride;

        // The rows' real locations (padding is never read), each mapped to its distinct vector.
        ws.dedup.clear();
        ws.start[0] = 0;
        for (b, r) in rows.clone().enumerate() {
            let count = batch.counts[r];
            let (from, to) = (ws.start[b], ws.start[b] + count);
            ws.start[b + 1] = to;
            ws.arm[b] = from + batch.arms[r];
            let src = &batch.features[r * stride * FEATURES..][..count * FEATURES];
            for (e, x) in (from..to).zip(src.chunks_exact(FEATURES)) {
                let (u, new) = ws.dedup.index(x);
                if new {
                    ws.x[u * FEATURES..(u + 1) * FEATURES].copy_from_slice(x);
                }
                ws.unique[e] = u;
            }
        }
        let (e, u_len) = (ws.start[n_rows], ws.dedup.len);

        // φ over the distinct vectors.
        for (l, layer) in self.phi().iter().enumerate() {
            let (before, after) = ws.phi_acts.split_at_mut(l);
            let input: &[f32] = if l == 0 {
                &ws.x[..u_len * FEATURES]
            } else {
                &before[l - 1][..u_len * layer.fan_in]
            };
            let out = &mut after[0][..u_len * layer.fan_out];
            affine(&self.params, layer, input, u_len, out);
            relu(out);
        }
        let emb = &ws.phi_acts[self.phi_len - 1][..u_len * h];
        let unique = &ws.unique[..e];

        // Pool row by row, locations in order.
        let g = &mut ws.g[..n_rows * c];
        for b in 0..n_rows {
            let gb = &mut g[b * c..(b + 1) * c];
            let (mean, rest) = gb.split_at_mut(h);
            mean.fill(0.0);
            for &u in &unique[ws.start[b]..ws.start[b + 1]] {
                for (s, &v) in mean.iter_mut().zip(&emb[u * h..(u + 1) * h]) {
                    *s += v;
                }
            }
            if self.sizes.pooling == Pooling::MeanAndSum {
                for (s, &v) in rest.iter_mut().zip(mean.iter()) {
                    *s = v * SUM_SCALE;
                }
            }
            let n = (ws.start[b + 1] - ws.start[b]) as f32;
            for v in mean.iter_mut() {
                *v /= n;
            }
        }

        // ψ: the first layer as (h · W_h) + (g · W_g + b), h's part once per distinct vector
        // and g's once per row.
        let psi = self.psi();
        let first = &psi[0];
        let out0 = first.fan_out;
        let (w_h, w_g) = self.params[first.weight.clone()].split_at(h * out0);
        let ctx = &mut ws.psi_ctx[..n_rows * out0];
        for row in ctx.chunks_exact_mut(out0) {
            row.copy_from_slice(&self.params[first.bias.clone()]);
        }
        gemm(row_major(g, n_rows, c), row_major(w_g, c, out0), 1.0, ctx);
        let proj = &mut ws.psi_proj[..u_len * out0];
        gemm(row_major(emb, u_len, h), row_major(w_h, h, out0), 0.0, proj);
        {
            let z = &mut ws.psi_acts[0][..e * out0];
            for b in 0..n_rows {
                let cb = &ctx[b * out0..(b + 1) * out0];
                for k in ws.start[b]..ws.start[b + 1] {
                    let p = &proj[unique[k] * out0..(unique[k] + 1) * out0];
                    for ((z, &p), &cv) in z[k * out0..(k + 1) * out0].iter_mut().zip(p).zip(cb) {
                        *z = p + cv;
                    }
                }
            }
            if psi.len() > 1 {
                relu(z);
            }
        }
        for (l, layer) in psi.iter().enumerate().skip(1) {
            let (before, after) = ws.psi_acts.split_at_mut(l);
            let out = &mut after[0][..e * layer.fan_out];
            let input = &before[l - 1][..e * layer.fan_in];
            if layer.fan_out == 1 {
                // The output layer, one value a location: dot products, not a thin sgemm.
                let bias = self.params[layer.bias.start];
                dot_rows(input, &self.params[layer.weight.clone()], bias, out);
            } else {
                affine(&self.params, layer, input, e, out);
            }
            if l + 1 < psi.len() {
                relu(out);
            }
        }

        // ρ on [h_arm ; g], row by row.
        let rho = self.rho();
        let rho_in = &mut ws.rho_in[..n_rows * (h + c)];
        for b in 0..n_rows {
            let dst = &mut rho_in[b * (h + c)..(b + 1) * (h + c)];
            let a = unique[ws.arm[b]];
            dst[..h].copy_from_slice(&emb[a * h..(a + 1) * h]);
            dst[h..].copy_from_slice(&g[b * c..(b + 1) * c]);
        }
        for (l, layer) in rho.iter().enumerate() {
            let (before, after) = ws.rho_acts.split_at_mut(l);
            let input: &[f32] = if l == 0 {
                rho_in
            } else {
                &before[l - 1][..n_rows * layer.fan_in]
            };
            let out = &mut after[0][..n_rows * layer.fan_out];
            affine(&self.params, layer, input, n_rows, out);
            if l + 1 < rho.len() {
                relu(out);
            }
        }

        // Assemble the output rows.
        let width = 2 + stride;
        let q = &mut ws.q[..n_rows * width];
        q.fill(f32::NEG_INFINITY);
        let moves = &ws.psi_acts[psi.len() - 1];
        let picks = &ws.rho_acts[rho.len() - 1];
        for b in 0..n_rows {
            let row = &mut q[b * width..(b + 1) * width];
            row[..2].copy_from_slice(&picks[2 * b..2 * b + 2]);
            let (from, to) = (ws.start[b], ws.start[b + 1]);
            row[2..2 + to - from].copy_from_slice(&moves[from..to]);
        }
        Ok(())
    }

    /// Gradient of a loss with respect to every parameter, written into `grads` (length
    /// `params.len()`, laid out as the parameters), given `d_q = ∂loss/∂Q` for the first
    /// `rows` rows of the last [`EntityCritic::forward`] on `ws` (`rows × outputs`, the
    /// forward's output layout; entries past a row's `2 + M` are ignored). As
    /// [`super::qnet::Mlp::backward`], a forward over s and s' followed by a backward over the
    /// first half gives the gradient of the loss on s alone.
    pub fn backward(
        &self,
        ws: &mut EntityWorkspace,
        rows: usize,
        d_q: &[f32],
        grads: &mut [f32],
    ) -> Result<(), EntityError> {
        if ws.sizes != self.sizes {
            return Err(EntityError::Workspace(
                "made for a critic of other sizes".into(),
            ));
        }
        if rows > ws.rows {
            return Err(EntityError::Workspace(format!(
                "backward over {rows} rows after a forward over {}",
                ws.rows
            )));
        }
        let width = 2 + ws.stride;
        if d_q.len() != rows * width {
            return Err(EntityError::Length {
                what: "d_q",
                got: d_q.len(),
                expected: rows * width,
            });
        }
        if grads.len() != self.params.len() {
            return Err(EntityError::Length {
                what: "grads",
                got: grads.len(),
                expected: self.params.len(),
            });
        }
        let (h, c) = (self.sizes.embedding(), self.sizes.context());
        let e = ws.start[rows];
        // The distinct vectors of the forward pass (some may belong to rows past `rows` only:
        // their gradients are 0).
        let u_len = ws.dedup.len;
        let EntityWorkspace {
            start,
            arm,
            unique,
            x,
            phi_acts,
            phi_deltas,
            g,
            psi_acts,
            psi_deltas,
            psi_row_sums,
            psi_unique_sums,
            rho_in,
            rho_acts,
            rho_deltas,
            rho_d_in,
            d_g,
            ..
        } = ws;
        let unique = &unique[..e];
        let emb = &phi_acts[self.phi_len - 1][..u_len * h];
        let g = &g[..rows * c];

        // ψ, from ∂loss/∂Q(move to k) down to its first layer.
        let psi = self.psi();
        let top = psi.len() - 1;
        {
            let d = &mut psi_deltas[top][..e];
            for b in 0..rows {
                let (from, to) = (start[b], start[b + 1]);
                d[from..to].copy_from_slice(&d_q[b * width + 2..b * width + 2 + to - from]);
            }
        }
        for l in (1..=top).rev() {
            let layer = &psi[l];
            let (lower, upper) = psi_deltas.split_at_mut(l);
            let delta = &upper[0][..e * layer.fan_out];
            let input = &psi_acts[l - 1][..e * layer.fan_in];
            let next = &mut lower[l - 1][..e * layer.fan_in];
            if layer.fan_out == 1 {
                single_output_backward(&self.params, layer, input, delta, grads, next);
            } else {
                layer_backward(&self.params, layer, input, delta, e, grads, Some(next));
            }
            relu_backward(next, input);
        }
        let first = &psi[0];
        let out0 = first.fan_out;
        let delta0 = &psi_deltas[0][..e * out0];
        // Sums of the first layer's deltas by row (for W_g, g) and by distinct vector (W_h, h).
        let row_sums = &mut psi_row_sums[..rows * out0];
        let u_sums = &mut psi_unique_sums[..u_len * out0];
        u_sums.fill(0.0);
        for b in 0..rows {
            let s = &mut row_sums[b * out0..(b + 1) * out0];
            s.fill(0.0);
            for k in start[b]..start[b + 1] {
                let d = &delta0[k * out0..(k + 1) * out0];
                let su = &mut u_sums[unique[k] * out0..(unique[k] + 1) * out0];
                for ((s, su), &d) in s.iter_mut().zip(su.iter_mut()).zip(d) {
                    *s += d;
                    *su += d;
                }
            }
        }
        column_sums(delta0, &mut grads[first.bias.clone()]);
        let (dw_h, dw_g) = grads[first.weight.clone()].split_at_mut(h * out0);
        gemm(
            transposed(emb, u_len, h),
            row_major(u_sums, u_len, out0),
            0.0,
            dw_h,
        );
        gemm(
            transposed(g, rows, c),
            row_major(row_sums, rows, out0),
            0.0,
            dw_g,
        );
        let (w_h, w_g) = self.params[first.weight.clone()].split_at(h * out0);
        // d_h: ∂loss/∂h summed over the locations of each distinct vector.
        let d_h = &mut phi_deltas[self.phi_len - 1][..u_len * h];
        gemm(
            row_major(u_sums, u_len, out0),
            transposed(w_h, h, out0),
            0.0,
            d_h,
        );
        let d_g = &mut d_g[..rows * c];
        gemm(
            row_major(row_sums, rows, out0),
            transposed(w_g, c, out0),
            0.0,
            d_g,
        );

        // ρ, from ∂loss/∂Q(pick), ∂loss/∂Q(place) down to its input [h_arm ; g].
        let rho = self.rho();
        let top = rho.len() - 1;
        {
            let d = &mut rho_deltas[top][..2 * rows];
            for b in 0..rows {
                d[2 * b..2 * b + 2].copy_from_slice(&d_q[b * width..b * width + 2]);
            }
        }
        for l in (0..=top).rev() {
            let layer = &rho[l];
            let (lower, upper) = rho_deltas.split_at_mut(l);
            let delta = &upper[0][..rows * layer.fan_out];
            if l == 0 {
                let d_in = &mut rho_d_in[..rows * layer.fan_in];
                let input = &rho_in[..rows * layer.fan_in];
                layer_backward(&self.params, layer, input, delta, rows, grads, Some(d_in));
            } else {
                let input = &rho_acts[l - 1][..rows * layer.fan_in];
                let next = &mut lower[l - 1][..rows * layer.fan_in];
                layer_backward(&self.params, layer, input, delta, rows, grads, Some(next));
                relu_backward(next, input);
            }
        }
        for b in 0..rows {
            let d_in = &rho_d_in[b * (h + c)..(b + 1) * (h + c)];
            let a = unique[arm[b]];
            for (t, &v) in d_h[a * h..(a + 1) * h].iter_mut().zip(&d_in[..h]) {
                *t += v;
            }
            for (t, &v) in d_g[b * c..(b + 1) * c].iter_mut().zip(&d_in[h..]) {
                *t += v;
            }
        }

        // The pooling: ∂g_mean/∂h_k = 1/n, ∂g_sum/∂h_k = 1/8.
        for b in 0..rows {
            let (from, to) = (start[b], start[b + 1]);
            let n = (to - from) as f32;
            let dg = &d_g[b * c..(b + 1) * c];
            for &u in &unique[from..to] {
                let dh = &mut d_h[u * h..(u + 1) * h];
                for (t, &v) in dh.iter_mut().zip(&dg[..h]) {
                    *t += v / n;
                }
                if self.sizes.pooling == Pooling::MeanAndSum {
                    for (t, &v) in dh.iter_mut().zip(&dg[h..]) {
                        *t += v * SUM_SCALE;
                    }
                }
            }
        }

        // φ over the distinct vectors, through the ReLU of its embedding down to its first
        // layer.
        relu_backward(d_h, emb);
        for l in (0..self.phi_len).rev() {
            let layer = &self.phi()[l];
            let (lower, upper) = phi_deltas.split_at_mut(l);
            let delta = &upper[0][..u_len * layer.fan_out];
            if l == 0 {
                let input = &x[..u_len * FEATURES];
                layer_backward(&self.params, layer, input, delta, u_len, grads, None);
            } else {
                let input = &phi_acts[l - 1][..u_len * layer.fan_in];
                let next = &mut lower[l - 1][..u_len * layer.fan_in];
                layer_backward(&self.params, layer, input, delta, u_len, grads, Some(next));
                relu_backward(next, input);
            }
        }
        Ok(())
    }

    /// Q-values of one row of features (`M × FEATURES`, M ≥ 1) with the arm at 0-based location
    /// `arm`, into `out` (`2 + M`), without a workspace: the decision-time path, batch-1 loops
    /// (the kernels' `axpy_layer`, skipping zero inputs) instead of matrix products, φ and
    /// `h · W_h` once per distinct feature vector. Agrees with [`EntityCritic::forward`] to
    /// rounding, not bit for bit (the sums run in another order).
    pub fn forward_one(
        &self,
        features: &[f32],
        arm: usize,
        scratch: &mut EntityScratch,
        out: &mut [f32],
    ) -> Result<(), EntityError> {
        let m = features.len() / FEATURES;
        if m == 0 || features.len() != m * FEATURES {
            return Err(EntityError::Length {
                what: "the features",
                got: features.len(),
                expected: m.max(1) * FEATURES,
            });
        }
        if arm >= m {
            return Err(EntityError::Arm { arm, locations: m });
        }
        if out.len() != 2 + m {
            return Err(EntityError::Length {
                what: "the Q-values",
                got: out.len(),
                expected: 2 + m,
            });
        }
        let (h, c) = (self.sizes.embedding(), self.sizes.context());
        let psi = self.psi();
        let first = &psi[0];
        let out0 = first.fan_out;
        let (w_h, w_g) = self.params[first.weight.clone()].split_at(h * out0);
        let EntityScratch {
            dedup,
            unique,
            emb,
            proj,
            g,
            ctx,
            a,
            b,
            ..
        } = scratch;
        dedup.clear();
        unique.clear();
        emb.clear();
        proj.clear();
        for x in features.chunks_exact(FEATURES) {
            let (u, new) = dedup.index(x);
            unique.push(u);
            if new {
                a.clear();
                a.extend_from_slice(x);
                for layer in self.phi() {
                    self.layer_one(layer, a, b, true);
                }
                emb.extend_from_slice(a);
                let start = proj.len();
                proj.resize(start + out0, 0.0);
                axpy_layer(w_h, a, &mut proj[start..]);
            }
        }
        g.clear();
        g.resize(c, 0.0);
        for &u in unique.iter() {
            for (s, &v) in g[..h].iter_mut().zip(&emb[u * h..(u + 1) * h]) {
                *s += v;
            }
        }
        if self.sizes.pooling == Pooling::MeanAndSum {
            for j in 0..h {
                g[h + j] = g[j] * SUM_SCALE;
            }
        }
        for v in &mut g[..h] {
            *v /= m as f32;
        }

        ctx.clear();
        ctx.extend_from_slice(&self.params[first.bias.clone()]);
        axpy_layer(w_g, g, ctx);
        for (k, &u) in unique.iter().enumerate() {
            a.clear();
            a.extend(
                proj[u * out0..(u + 1) * out0]
                    .iter()
                    .zip(ctx.iter())
                    .map(|(&p, &cv)| p + cv),
            );
            if psi.len() > 1 {
                relu(a);
            }
            for (l, layer) in psi.iter().enumerate().skip(1) {
                if l + 1 == psi.len() {
                    // The one-output layer: a dot product, as the batched pass.
                    let w = &self.params[layer.weight.clone()];
                    dot_rows(a, w, self.params[layer.bias.start], &mut out[2 + k..3 + k]);
                } else {
                    self.layer_one(layer, a, b, true);
                }
            }
            if psi.len() == 1 {
                out[2 + k] = a[0];
            }
        }

        let rho = self.rho();
        let ua = unique[arm];
        a.clear();
        a.extend_from_slice(&emb[ua * h..(ua + 1) * h]);
        a.extend_from_slice(g);
        for (l, layer) in rho.iter().enumerate() {
            self.layer_one(layer, a, b, l + 1 < rho.len());
        }
        out[..2].copy_from_slice(a);
        Ok(())
    }

    /// Q-values of state `s` of `task` into `out` (`2 + M`): [`encode_state`] then
    /// [`EntityCritic::forward_one`].
    pub fn q_values(
        &self,
        task: Task,
        s: &State,
        scratch: &mut EntityScratch,
        out: &mut [f32],
    ) -> Result<(), EntityError> {
        let mut features = std::mem::take(&mut scratch.features);
        features.clear();
        features.resize(task.locations() * FEATURES, 0.0);
        let result = encode_state(task, s, &mut features)
            .and_then(|()| self.forward_one(&features, s.arm_pos as usize - 1, scratch, out));
        scratch.features = features;
        result
    }

    /// `a ← layer(a)` for one row, through `b`; ReLU when `relu_out`.
    #[inline]
    fn layer_one(&self, layer: &Layer, a: &mut Vec<f32>, b: &mut Vec<f32>, relu_out: bool) {
        b.clear();
        b.extend_from_slice(&self.params[layer.bias.clone()]);
        axpy_layer(&self.params[layer.weight.clone()], a, b);
        if relu_out {
            relu(b);
        }
        std::mem::swap(a, b);
    }
}

/// A row-major `rows × cols` matrix over `data`.
fn row_major(data: &[f32], rows: usize, cols: usize) -> Strided<'_> {
    Strided {
        data,
        rows,
        cols,
        row_stride: cols,
        col_stride: 1,
    }
}

/// The transpose (`cols × rows`) of the row-major `rows × cols` matrix over `data`.
fn transposed(data: &[f32], rows: usize, cols: usize) -> Strided<'_> {
    Strided {
        data,
        rows: cols,
        cols: rows,
        row_stride: 1,
        col_stride: cols,
    }
}

/// out = input · W + b for `rows` rows.
fn affine(params: &[f32], layer: &Layer, input: &[f32], rows: usize, out: &mut [f32]) {
    for row in out.chunks_exact_mut(layer.fan_out) {
        row.copy_from_slice(&params[layer.bias.clone()]);
    }
    gemm(
        row_major(input, rows, layer.fan_in),
        row_major(&params[layer.weight.clone()], layer.fan_in, layer.fan_out),
        1.0,
        out,
    );
}

/// `out[r] = bias + a_r · w` for every row `a_r` of `a` (rows of `w.len()`): sixteen
/// partial sums a row in a fixed order, so the reduction vectorises.
fn dot_rows(a: &[f32], w: &[f32], bias: f32, out: &mut [f32]) {
    for (row, o) in a.chunks_exact(w.len()).zip(out.iter_mut()) {
        let mut acc = [0.0f32; 16];
        let (rc, wc) = (row.chunks_exact(16), w.chunks_exact(16));
        let (rr, wr) = (rc.remainder(), wc.remainder());
        for (r, w) in rc.zip(wc) {
            for i in 0..16 {
                acc[i] += r[i] * w[i];
            }
        }
        let mut total = bias;
        for (r, w) in rr.iter().zip(wr) {
            total += r * w;
        }
        *o = total + acc.iter().sum::<f32>();
    }
}

/// The backward pass of a layer with one output (ψ's last) over the rows of `input`:
/// `dW = Σ_r δ_r · input_r`, `db = Σ_r δ_r`, `d_input_r = δ_r · w`, rows in order.
fn single_output_backward(
    params: &[f32],
    layer: &Layer,
    input: &[f32],
    delta: &[f32],
    grads: &mut [f32],
    d_input: &mut [f32],
) {
    let w = &params[layer.weight.clone()];
    let dw = &mut grads[layer.weight.clone()];
    dw.fill(0.0);
    let mut db = 0.0f32;
    let rows = input
        .chunks_exact(layer.fan_in)
        .zip(d_input.chunks_exact_mut(layer.fan_in));
    for ((x, dx), &d) in rows.zip(delta) {
        db += d;
        for ((g, dx), (&x, &w)) in dw.iter_mut().zip(dx.iter_mut()).zip(x.iter().zip(w)) {
            *g += d * x;
            *dx = d * w;
        }
    }
    grads[layer.bias.start] = db;
}

/// The weight and bias gradients of `layer` from its input and `delta` (∂loss/∂pre-activation)
/// over `rows` rows, written into `grads`; with `d_input`, also `delta · Wᵀ` into it.
fn layer_backward(
    params: &[f32],
    layer: &Layer,
    input: &[f32],
    delta: &[f32],
    rows: usize,
    grads: &mut [f32],
    d_input: Option<&mut [f32]>,
) {
    let (fan_in, fan_out) = (layer.fan_in, layer.fan_out);
    gemm(
        transposed(input, rows, fan_in),
        row_major(delta, rows, fan_out),
        0.0,
        &mut grads[layer.weight.clone()],
    );
    column_sums(delta, &mut grads[layer.bias.clone()]);
    if let Some(d_input) = d_input {
        gemm(
            row_major(delta, rows, fan_out),
            transposed(&params[layer.weight.clone()], fan_in, fan_out),
            0.0,
            d_input,
        );
    }
}

/// Buffers for forward and backward passes of up to `max_rows` rows of up to `max_locations`
/// locations, allocated once.
#[derive(Clone, Debug)]
pub struct EntityWorkspace {
    sizes: EntitySizes,
    max_rows: usize,
    max_locations: usize,
    /// Rows and padded width of the last forward pass.
    rows: usize,
    stride: usize,
    /// Row b's locations are entities `start[b]..start[b + 1]`.
    start: Vec<usize>,
    /// The entity index of each row's arm location.
    arm: Vec<usize>,
    /// The distinct feature vectors of the last forward pass.
    dedup: Dedup,
    /// The distinct vector of each entity.
    unique: Vec<usize>,
    /// The distinct feature vectors, in order of first appearance × F.
    x: Vec<f32>,
    phi_acts: Vec<Vec<f32>>,
    phi_deltas: Vec<Vec<f32>>,
    g: Vec<f32>,
    psi_ctx: Vec<f32>,
    psi_proj: Vec<f32>,
    psi_acts: Vec<Vec<f32>>,
    psi_deltas: Vec<Vec<f32>>,
    psi_row_sums: Vec<f32>,
    psi_unique_sums: Vec<f32>,
    rho_in: Vec<f32>,
    rho_acts: Vec<Vec<f32>>,
    rho_deltas: Vec<Vec<f32>>,
    rho_d_in: Vec<f32>,
    d_g: Vec<f32>,
    q: Vec<f32>,
}

impl EntityWorkspace {
    /// Buffers for `net` and up to `max_rows` rows of up to `max_locations` locations.
    pub fn new(net: &EntityCritic, max_rows: usize, max_locations: usize) -> EntityWorkspace {
        let e = max_rows * max_locations;
        let per = |layers: &[Layer], n: usize| -> Vec<Vec<f32>> {
            layers.iter().map(|l| vec![0.0; l.fan_out * n]).collect()
        };
        let (h, c) = (net.sizes.embedding(), net.sizes.context());
        EntityWorkspace {
            sizes: net.sizes.clone(),
            max_rows,
            max_locations,
            rows: 0,
            stride: max_locations,
            start: vec![0; max_rows + 1],
            arm: vec![0; max_rows],
            dedup: Dedup::default(),
            unique: vec![0; e],
            x: vec![0.0; e * FEATURES],
            phi_acts: per(net.phi(), e),
            phi_deltas: per(net.phi(), e),
            g: vec![0.0; max_rows * c],
            psi_ctx: vec![0.0; max_rows * net.psi()[0].fan_out],
            psi_proj: vec![0.0; e * net.psi()[0].fan_out],
            psi_acts: per(net.psi(), e),
            psi_deltas: per(net.psi(), e),
            psi_row_sums: vec![0.0; max_rows * net.psi()[0].fan_out],
            psi_unique_sums: vec![0.0; e * net.psi()[0].fan_out],
            rho_in: vec![0.0; max_rows * (h + c)],
            rho_acts: per(net.rho(), max_rows),
            rho_deltas: per(net.rho(), max_rows),
            rho_d_in: vec![0.0; max_rows * (h + c)],
            d_g: vec![0.0; max_rows * c],
            q: vec![0.0; max_rows * (2 + max_locations)],
        }
    }

    /// The Q-values of the last forward pass: its rows × (2 + the batch's `max_locations`).
    pub fn output(&self) -> &[f32] {
        &self.q[..self.rows * (2 + self.stride)]
    }

    /// Width of an output row of the last forward pass.
    pub fn outputs(&self) -> usize {
        2 + self.stride
    }

    /// An error unless this workspace is `net`'s and holds `rows` rows of `locations`.
    fn check(&self, net: &EntityCritic, rows: usize, locations: usize) -> Result<(), EntityError> {
        if self.sizes != net.sizes {
            return Err(EntityError::Workspace(
                "made for a critic of other sizes".into(),
            ));
        }
        if rows > self.max_rows || locations > self.max_locations {
            return Err(EntityError::Workspace(format!(
                "{rows} rows of {locations} locations, but it holds at most {} rows of {}",
                self.max_rows, self.max_locations
            )));
        }
        Ok(())
    }
}

/// Buffers of [`EntityCritic::forward_one`]; they grow on first use and are kept.
#[derive(Clone, Debug, Default)]
pub struct EntityScratch {
    features: Vec<f32>,
    dedup: Dedup,
    unique: Vec<usize>,
    emb: Vec<f32>,
    proj: Vec<f32>,
    g: Vec<f32>,
    ctx: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

/// Codes of the binary feature vectors (every entry exactly 0.0 or 1.0): one bit a feature.
const BINARY_CODES: usize = 1 << FEATURES;

/// Numbers the distinct feature vectors of a pass in order of first appearance, by their
/// bits: a binary vector (the encoder's) through a table indexed by its 12-bit code, any other
/// (a belief's expected features) through a hash map.
#[derive(Clone, Debug, Default)]
struct Dedup {
    /// `BINARY_CODES` entries (allocated on first use): the index of the binary vector of each
    /// code, `u32::MAX` when not seen in this pass.
    table: Vec<u32>,
    /// The codes set in `table` this pass.
    touched: Vec<u16>,
    /// The other vectors, by their bits.
    others: rustc_hash::FxHashMap<[u32; FEATURES], u32>,
    /// Distinct vectors seen this pass.
    len: usize,
}

impl Dedup {
    /// Forgets every vector.
    fn clear(&mut self) {
        if self.table.is_empty() {
            self.table = vec![u32::MAX; BINARY_CODES];
        }
        for &code in &self.touched {
            self.table[code as usize] = u32::MAX;
        }
        self.touched.clear();
        self.others.clear();
        self.len = 0;
    }

    /// The index of vector `x` (`FEATURES` long), and whether it is new in this pass.
    #[inline]
    fn index(&mut self, x: &[f32]) -> (usize, bool) {
        let (one, zero) = (1.0f32.to_bits(), 0.0f32.to_bits());
        let mut code = 0usize;
        let mut binary = true;
        for (i, v) in x.iter().enumerate() {
            let bits = v.to_bits();
            binary &= bits == zero || bits == one;
            code |= usize::from(bits == one) << i;
        }
        let next = self.len as u32;
        let slot = if binary {
            let slot = &mut self.table[code];
            if *slot == u32::MAX {
                *slot = next;
                self.touched.push(code as u16);
            }
            *slot
        } else {
            let key: [u32; FEATURES] = std::array::from_fn(|i| x[i].to_bits());
            *self.others.entry(key).or_insert(next)
        };
        let new = slot == next;
        if new {
            self.len += 1;
        }
        (slot as usize, new)
    }
}

#[cfg(test)]
mod tests;
