//! learner › critic: the one interface to a Q-network that the DQN update, greedy policies,
//! checkpoints, evaluation and the monitor share (issue 20, §1). A [`Critic`] is either the
//! [`Mlp`] over a fixed-width encoding or the object-centric [`EntityCritic`] over the
//! [`crate::env::Encoding::Entity`] rows; both read rows of `inputs()` f32 and give
//! `outputs()` Q-values in the lesson's action order, so everything above this module is
//! written once for both.
//!
//! An entity row is `locations × FEATURES` values, location 1 first. A row may describe fewer
//! locations than the critic's width (a smaller task padded with zeros): its locations are the
//! leading ones with any of `ARM_HERE`, `LEFT_EXISTS` or `RIGHT_EXISTS` set (every real location
//! has one of them: the arm is somewhere, and with M ≥ 2 each location has a neighbour), and
//! Q-values past its `2 + M` are `−∞`.

use super::entity::{
    EntityBatch, EntityCritic, EntityScratch, EntitySizes, EntityWorkspace, FEATURES, feature,
};
use super::qnet::{Layer, Mlp, Workspace};
use crate::seed;

/// What a critic is made of: enough to build it with fresh or zero weights.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CriticSpec {
    /// An MLP of these layer widths: inputs, hidden…, actions.
    Mlp(Vec<usize>),
    /// The entity critic of these widths over rows of `locations` locations.
    Entity {
        /// φ's, ψ's and ρ's widths and the pooling.
        sizes: EntitySizes,
        /// Locations of a row (the critic's input is `locations × FEATURES`, its output
        /// `2 + locations`).
        locations: usize,
    },
}

impl CriticSpec {
    /// Number of inputs of a row.
    pub fn inputs(&self) -> usize {
        match self {
            CriticSpec::Mlp(sizes) => sizes[0],
            CriticSpec::Entity { locations, .. } => locations * FEATURES,
        }
    }

    /// Number of outputs (actions).
    pub fn outputs(&self) -> usize {
        match self {
            CriticSpec::Mlp(sizes) => *sizes.last().unwrap(),
            CriticSpec::Entity { locations, .. } => 2 + locations,
        }
    }

    /// The widths written into a checkpoint's `sizes`: the MLP's layer widths, or for the
    /// entity critic its row's inputs, φ's and the heads' widths, and its outputs.
    pub fn summary(&self) -> Vec<usize> {
        match self {
            CriticSpec::Mlp(sizes) => sizes.clone(),
            CriticSpec::Entity { sizes, .. } => {
                let mut v = vec![self.inputs()];
                v.extend(&sizes.embed);
                v.extend(&sizes.head);
                v.push(self.outputs());
                v
            }
        }
    }

    /// The critic's kind as configs and checkpoints name it: `"mlp"` or `"entity"`.
    pub fn kind(&self) -> &'static str {
        match self {
            CriticSpec::Mlp(_) => "mlp",
            CriticSpec::Entity { .. } => "entity",
        }
    }
}

/// The entity critic with the row width it reads.
#[derive(Clone, Debug, PartialEq)]
pub struct EntityQ {
    /// The network (its parameters do not depend on N or M).
    pub net: EntityCritic,
    /// Locations of a row.
    pub locations: usize,
}

/// A Q-network: see the module docs.
#[derive(Clone, Debug, PartialEq)]
pub enum Critic {
    /// The multilayer perceptron.
    Mlp(Mlp),
    /// The object-centric critic.
    Entity(EntityQ),
}

impl From<Mlp> for Critic {
    fn from(net: Mlp) -> Critic {
        Critic::Mlp(net)
    }
}

impl Critic {
    /// A critic of `spec` with Glorot-uniform weights and zero biases.
    ///
    /// # Panics
    /// If the spec has a width of 0 (config validation refuses it).
    pub fn new(spec: &CriticSpec, rng: &mut seed::Rng) -> Critic {
        match spec {
            CriticSpec::Mlp(sizes) => Critic::Mlp(Mlp::new(sizes, rng)),
            CriticSpec::Entity { sizes, locations } => Critic::Entity(EntityQ {
                net: EntityCritic::new(sizes, rng).expect("validated entity sizes"),
                locations: *locations,
            }),
        }
    }

    /// A critic of `spec` with every parameter 0 (to be filled from a checkpoint).
    ///
    /// # Panics
    /// As [`Critic::new`].
    pub fn zeros(spec: &CriticSpec) -> Critic {
        match spec {
            CriticSpec::Mlp(sizes) => Critic::Mlp(Mlp::zeros(sizes)),
            CriticSpec::Entity { sizes, locations } => Critic::Entity(EntityQ {
                net: EntityCritic::zeros(sizes).expect("validated entity sizes"),
                locations: *locations,
            }),
        }
    }

    /// What it is made of.
    pub fn spec(&self) -> CriticSpec {
        match self {
            Critic::Mlp(net) => CriticSpec::Mlp(net.sizes().to_vec()),
            Critic::Entity(q) => CriticSpec::Entity {
                sizes: q.net.sizes().clone(),
                locations: q.locations,
            },
        }
    }

    /// The same parameters reading rows of `locations` locations (an entity critic on another
    /// task size); `None` for an MLP, whose input is tied to its task.
    pub fn with_locations(&self, locations: usize) -> Option<Critic> {
        match self {
            Critic::Mlp(_) => None,
            Critic::Entity(q) => Some(Critic::Entity(EntityQ {
                net: q.net.clone(),
                locations,
            })),
        }
    }

    /// Number of inputs of a row.
    pub fn inputs(&self) -> usize {
        match self {
            Critic::Mlp(net) => net.inputs(),
            Critic::Entity(q) => q.locations * FEATURES,
        }
    }

    /// Number of outputs (actions).
    pub fn outputs(&self) -> usize {
        match self {
            Critic::Mlp(net) => net.outputs(),
            Critic::Entity(q) => 2 + q.locations,
        }
    }

    /// Every parameter, layer after layer ([`Critic::layers`]).
    pub fn params(&self) -> &[f32] {
        match self {
            Critic::Mlp(net) => &net.params,
            Critic::Entity(q) => &q.net.params,
        }
    }

    /// Every parameter, to change in place.
    pub fn params_mut(&mut self) -> &mut [f32] {
        match self {
            Critic::Mlp(net) => &mut net.params,
            Critic::Entity(q) => &mut q.net.params,
        }
    }

    /// Where each layer's parameters are (the entity critic's φ, then ψ, then ρ).
    pub fn layers(&self) -> &[Layer] {
        match self {
            Critic::Mlp(net) => net.layers(),
            Critic::Entity(q) => q.net.layers(),
        }
    }

    /// The name of each layer's tensors in a checkpoint, in [`Critic::layers`]' order:
    /// `layers.{l}` for an MLP, `phi.{l}`, `psi.{l}` and `rho.{l}` for the entity critic.
    pub fn layer_names(&self) -> Vec<String> {
        match self {
            Critic::Mlp(net) => (0..net.layers().len())
                .map(|l| format!("layers.{l}"))
                .collect(),
            Critic::Entity(q) => {
                let named =
                    |name: &'static str, n: usize| (0..n).map(move |l| format!("{name}.{l}"));
                named("phi", q.net.phi().len())
                    .chain(named("psi", q.net.psi().len()))
                    .chain(named("rho", q.net.rho().len()))
                    .collect()
            }
        }
    }

    /// Forward pass of `rows` rows of `x` (`rows × inputs`); the outputs are
    /// `ws.output(rows)`. Keeps what [`Critic::backward`] needs in `ws`.
    ///
    /// # Panics
    /// If `x` is not `rows × inputs` long or `ws` was made for another critic or fewer rows.
    pub fn forward(&self, x: &[f32], rows: usize, ws: &mut CriticWorkspace) {
        match (self, ws) {
            (Critic::Mlp(net), CriticWorkspace::Mlp(ws)) => net.forward(x, rows, ws),
            (Critic::Entity(q), CriticWorkspace::Entity { batch, ws }) => {
                let width = q.locations * FEATURES;
                assert!(
                    x.len() == rows * width,
                    "Critic::forward: x has {} values, expected {rows} row(s) × {width}",
                    x.len()
                );
                batch.clear();
                for row in x.chunks_exact(width) {
                    let (count, arm) = entity_row_shape(row);
                    batch
                        .push_features(&row[..count * FEATURES], arm)
                        .expect("a row of the critic's width fits its workspace's batch");
                }
                q.net
                    .forward(batch, 0..rows, ws)
                    .expect("a workspace made for this critic");
            }
            _ => panic!("Critic::forward: the workspace was made for another kind of critic"),
        }
    }

    /// Gradient of a loss with respect to every parameter, into `grads`, given
    /// `d_out = ∂loss/∂output` for the first `rows` rows of the last forward pass on `ws`
    /// (which may have run over more rows: a forward over s and s' then a backward over s),
    /// and the same `x`.
    ///
    /// # Panics
    /// If the lengths disagree with the critic or the workspace.
    pub fn backward(
        &self,
        x: &[f32],
        rows: usize,
        ws: &mut CriticWorkspace,
        d_out: &[f32],
        grads: &mut [f32],
    ) {
        match (self, ws) {
            (Critic::Mlp(net), CriticWorkspace::Mlp(ws)) => net.backward(x, rows, ws, d_out, grads),
            (Critic::Entity(q), CriticWorkspace::Entity { ws, .. }) => q
                .net
                .backward(ws, rows, d_out, grads)
                .unwrap_or_else(|e| panic!("Critic::backward: {e}")),
            _ => panic!("Critic::backward: the workspace was made for another kind of critic"),
        }
    }

    /// Q-values of one row into `out` (length `outputs`) without a workspace: the
    /// decision-time path. An entity row's Q-values past its own `2 + M` are `−∞`.
    ///
    /// # Panics
    /// If `x` is not `inputs` long or `out` not `outputs`.
    pub fn forward_one(&self, x: &[f32], scratch: &mut CriticScratch, out: &mut [f32]) {
        match self {
            Critic::Mlp(net) => net.forward_one(x, &mut scratch.mlp, out),
            Critic::Entity(q) => {
                let (width, outputs) = (q.locations * FEATURES, 2 + q.locations);
                assert!(
                    x.len() == width && out.len() == outputs,
                    "Critic::forward_one: {} inputs and {} outputs, expected {width} and \
                     {outputs}",
                    x.len(),
                    out.len()
                );
                let (count, arm) = entity_row_shape(x);
                let (own, past) = out.split_at_mut(2 + count);
                q.net
                    .forward_one(&x[..count * FEATURES], arm, &mut scratch.entity, own)
                    .expect("a row's own locations and arm");
                past.fill(f32::NEG_INFINITY);
            }
        }
    }
}

/// The locations of an entity row (at least 1) and its arm's 0-based location (the first with
/// `ARM_HERE` above ½; location 1 when none is, which no encoded state gives).
pub fn entity_row_shape(row: &[f32]) -> (usize, usize) {
    let present = |x: &[f32]| {
        x[feature::ARM_HERE] != 0.0
            || x[feature::LEFT_EXISTS] != 0.0
            || x[feature::RIGHT_EXISTS] != 0.0
    };
    let count = row
        .chunks_exact(FEATURES)
        .take_while(|x| present(x))
        .count()
        .max(1);
    let arm = row
        .chunks_exact(FEATURES)
        .take(count)
        .position(|x| x[feature::ARM_HERE] > 0.5)
        .unwrap_or(0);
    (count, arm)
}

/// Buffers for forward and backward passes of a critic, allocated once.
#[derive(Clone, Debug)]
pub enum CriticWorkspace {
    /// An MLP's.
    Mlp(Workspace),
    /// The entity critic's: the rows as an [`EntityBatch`] and the pass's buffers.
    Entity {
        /// The rows of the last forward pass.
        batch: Box<EntityBatch>,
        /// The pass's buffers.
        ws: Box<EntityWorkspace>,
    },
}

impl CriticWorkspace {
    /// Buffers for `critic` and up to `max_rows` rows.
    pub fn new(critic: &Critic, max_rows: usize) -> CriticWorkspace {
        match critic {
            Critic::Mlp(net) => CriticWorkspace::Mlp(Workspace::new(net, max_rows)),
            Critic::Entity(q) => CriticWorkspace::Entity {
                batch: Box::new(
                    EntityBatch::new(max_rows, q.locations)
                        .expect("an entity critic reads at least one location"),
                ),
                ws: Box::new(EntityWorkspace::new(&q.net, max_rows, q.locations)),
            },
        }
    }

    /// The outputs of the last forward pass over `rows` rows (`rows × outputs`).
    ///
    /// # Panics
    /// If `rows` is more than the last pass had.
    pub fn output(&self, rows: usize) -> &[f32] {
        match self {
            CriticWorkspace::Mlp(ws) => ws.output(rows),
            CriticWorkspace::Entity { ws, .. } => {
                let width = ws.outputs();
                &ws.output()[..rows * width]
            }
        }
    }
}

/// Buffers of [`Critic::forward_one`]; they grow on first use and are kept.
#[derive(Clone, Debug, Default)]
pub struct CriticScratch {
    mlp: [Vec<f32>; 2],
    entity: Box<EntityScratch>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::entities;
    use crate::env::pick_place::{State, Task};
    use crate::learner::entity::Pooling;

    fn spec(locations: usize) -> CriticSpec {
        CriticSpec::Entity {
            sizes: EntitySizes::with_width(8, Pooling::MeanAndSum),
            locations,
        }
    }

    fn state(task: Task, arm: u8, pos: &[u8], target: &[u8]) -> State {
        let mut v = vec![arm as i64, 0];
        v.extend(pos.iter().map(|&p| p as i64));
        v.extend(target.iter().map(|&t| t as i64));
        task.state_from_slice(&v).unwrap()
    }

    #[test]
    fn an_entity_rows_shape_is_read_from_its_features() {
        // (2,5) padded to 7 locations: the row's locations are the first five, the arm at 3.
        let task = Task::new(2, 5).unwrap();
        let s = state(task, 3, &[1, 4], &[2, 5]);
        let mut row = vec![0.0; 7 * FEATURES];
        entities::encode(task, &s, &mut row[..5 * FEATURES]);
        assert_eq!(entity_row_shape(&row), (5, 2));
        // Nothing present: one location, the arm at the first.
        assert_eq!(entity_row_shape(&[0.0; 3 * FEATURES]), (1, 0));
    }

    #[test]
    fn batched_and_single_row_passes_agree_and_padding_is_minus_infinity() {
        // A (2,5) row and a (2,7) row in one batch of a 7-location critic; each row's own
        // Q-values agree with forward_one on it to rounding (the two paths sum in other
        // orders), and the (2,5) row's moves to 6 and 7 are −∞ on both paths.
        let critic = Critic::new(&spec(7), &mut seed::stream(5, seed::Stream::Init));
        let small = Task::new(2, 5).unwrap();
        let large = Task::new(2, 7).unwrap();
        let mut x = vec![0.0; 2 * 7 * FEATURES];
        entities::encode(
            small,
            &state(small, 2, &[1, 4], &[4, 5]),
            &mut x[..5 * FEATURES],
        );
        entities::encode(
            large,
            &state(large, 7, &[6, 3], &[1, 2]),
            &mut x[7 * FEATURES..],
        );
        let mut ws = CriticWorkspace::new(&critic, 2);
        critic.forward(&x, 2, &mut ws);
        let batched = ws.output(2).to_vec();
        let mut scratch = CriticScratch::default();
        for r in 0..2 {
            let mut one = vec![0.0; 9];
            critic.forward_one(
                &x[r * 7 * FEATURES..(r + 1) * 7 * FEATURES],
                &mut scratch,
                &mut one,
            );
            for (a, (&b, &o)) in batched[r * 9..(r + 1) * 9].iter().zip(&one).enumerate() {
                if r == 0 && a >= 7 {
                    assert_eq!((b, o), (f32::NEG_INFINITY, f32::NEG_INFINITY));
                } else {
                    assert!(
                        (b - o).abs() <= 1e-5 * (1.0 + b.abs()),
                        "row {r} action {a}: {b} {o}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_mlp_critic_is_the_mlp() {
        let sizes = vec![5, 7, 3];
        let net = Mlp::new(&sizes, &mut seed::stream(1, seed::Stream::Init));
        let critic = Critic::from(net.clone());
        assert_eq!(critic.spec(), CriticSpec::Mlp(sizes));
        let x: Vec<f32> = (0..10).map(|i| i as f32 * 0.1 - 0.4).collect();
        let (mut ws, mut ws_mlp) = (CriticWorkspace::new(&critic, 2), Workspace::new(&net, 2));
        critic.forward(&x, 2, &mut ws);
        net.forward(&x, 2, &mut ws_mlp);
        assert_eq!(ws.output(2), ws_mlp.output(2));
        let (mut one, mut one_mlp) = ([0.0; 3], [0.0; 3]);
        critic.forward_one(&x[..5], &mut CriticScratch::default(), &mut one);
        net.forward_one(&x[..5], &mut [Vec::new(), Vec::new()], &mut one_mlp);
        assert_eq!(one, one_mlp);
        assert_eq!(critic.layer_names(), ["layers.0", "layers.1"]);
        assert!(critic.with_locations(4).is_none());
    }

    #[test]
    fn entity_layer_names_follow_phi_psi_rho() {
        let critic = Critic::zeros(&spec(4));
        assert_eq!(
            critic.layer_names(),
            ["phi.0", "phi.1", "psi.0", "psi.1", "rho.0", "rho.1"]
        );
        assert_eq!(critic.layers().len(), 6);
        assert_eq!((critic.inputs(), critic.outputs()), (48, 6));
        let wider = critic.with_locations(9).unwrap();
        assert_eq!((wider.inputs(), wider.outputs()), (108, 11));
        assert_eq!(wider.params(), critic.params());
        assert_eq!(spec(4).summary(), vec![48, 8, 8, 8, 6]);
    }
}
