//! Benchmarks of the entity critic (`learner::entity`) against today's MLP critic at (2,6),
//! (4,12) and (8,16): an update-equivalent — the forward and backward passes of a DQN update
//! at batch 64 with double DQN (online forward over s and s', 128 rows; target forward over
//! s', 64 rows; backward over s, 64 rows, one non-zero ∂loss/∂Q a row), without Adam and the
//! target arithmetic — and a decision (the Q-values of one state, its encoding included). The
//! MLP is the presets' (`fast-2obj` … `fast-5obj`): the relational encoding, 128-128. The
//! entity critic is 12-64-64 with one hidden layer of 64 in each head, both poolings.
//!
//! Run: `cargo bench --bench entity`. Divan reports medians; after them, a paired run times
//! entity and MLP update-equivalents in alternating blocks in one process and prints the median
//! of the per-pair ratios (entity / MLP), which shared-machine load affects far less than two
//! medians taken minutes apart.

use std::time::Instant;

use divan::{Bencher, black_box};
use pickplace_rl::env::pick_place::{Action, Encoding, State, Task, transition};
use pickplace_rl::learner::entity::{
    EntityBatch, EntityCritic, EntityScratch, EntitySizes, EntityWorkspace, Pooling,
};
use pickplace_rl::learner::qnet::{Mlp, Workspace};
use pickplace_rl::seed;
use rand::Rng as _;

fn main() {
    divan::main();
    paired();
}

/// Transitions a timed update-equivalent learns from.
const BATCH: usize = 64;
/// The sizes timed.
const SIZES: [(usize, usize); 3] = [(2, 6), (4, 12), (8, 16)];
/// The MLP's hidden widths (the presets').
const MLP_HIDDEN: usize = 128;
/// The entity critic's width.
const WIDTH: usize = 64;

/// A state of `task` some random steps from a start, so some are carrying and some objects are
/// on their targets.
fn random_state(task: Task, rng: &mut seed::Rng) -> State {
    let mut s = task.sample_start(rng);
    for _ in 0..rng.random_range(0..3 * task.objects() + 3) {
        s = transition(
            &s,
            Action::from_index(rng.random_range(0..task.num_actions())),
        );
    }
    s
}

/// The states of one timed batch (s then s', 2 · 64, replay stream of seed 3) and one action
/// per transition.
fn states(task: Task) -> (Vec<State>, Vec<usize>) {
    let mut rng = seed::stream(3, seed::Stream::Replay);
    let states = (0..2 * BATCH)
        .map(|_| random_state(task, &mut rng))
        .collect();
    let actions = (0..BATCH)
        .map(|_| rng.random_range(0..task.num_actions()))
        .collect();
    (states, actions)
}

/// ∂loss/∂Q with one value a row, at the transition's action (as `Dqn::update` sets it).
fn d_out(actions: &[usize], width: usize) -> Vec<f32> {
    let mut d = vec![0.0; actions.len() * width];
    for (k, &a) in actions.iter().enumerate() {
        d[k * width + a] = 0.01 * (k % 7) as f32 - 0.03;
    }
    d
}

/// An entity critic's update-equivalent on one batch.
struct EntityUpdate {
    online: EntityCritic,
    target: EntityCritic,
    batch: EntityBatch,
    ws_online: EntityWorkspace,
    ws_target: EntityWorkspace,
    d_q: Vec<f32>,
    grads: Vec<f32>,
}

impl EntityUpdate {
    fn new(task: Task, pooling: Pooling) -> EntityUpdate {
        let sizes = EntitySizes::with_width(WIDTH, pooling);
        let online = EntityCritic::new(&sizes, &mut seed::stream(0, seed::Stream::Init)).unwrap();
        let mut target = online.clone();
        for p in &mut target.params {
            *p *= 0.99;
        }
        let (states, actions) = states(task);
        let m = task.locations();
        let mut batch = EntityBatch::new(2 * BATCH, m).unwrap();
        for s in &states {
            batch.push(task, s).unwrap();
        }
        EntityUpdate {
            ws_online: EntityWorkspace::new(&online, 2 * BATCH, m),
            ws_target: EntityWorkspace::new(&online, BATCH, m),
            d_q: d_out(&actions, batch.outputs()),
            grads: vec![0.0; online.params.len()],
            online,
            target,
            batch,
        }
    }

    fn run(&mut self) -> f32 {
        let b = BATCH;
        self.online
            .forward(&self.batch, 0..2 * b, &mut self.ws_online)
            .unwrap();
        self.target
            .forward(&self.batch, b..2 * b, &mut self.ws_target)
            .unwrap();
        self.online
            .backward(&mut self.ws_online, b, &self.d_q, &mut self.grads)
            .unwrap();
        self.grads[0] + self.ws_target.output()[0]
    }
}

/// The MLP's update-equivalent on the same transitions, relationally encoded.
struct MlpUpdate {
    online: Mlp,
    target: Mlp,
    x: Vec<f32>,
    ws_online: Workspace,
    ws_target: Workspace,
    d_q: Vec<f32>,
    grads: Vec<f32>,
}

impl MlpUpdate {
    fn new(task: Task) -> MlpUpdate {
        let enc = Encoding::Relational;
        let d = enc.len(task);
        let sizes = [d, MLP_HIDDEN, MLP_HIDDEN, task.num_actions()];
        let online = Mlp::new(&sizes, &mut seed::stream(0, seed::Stream::Init));
        let mut target = online.clone();
        for p in &mut target.params {
            *p *= 0.99;
        }
        let (states, actions) = states(task);
        let mut x = vec![0.0; states.len() * d];
        for (s, row) in states.iter().zip(x.chunks_exact_mut(d)) {
            enc.encode(task, s, row);
        }
        MlpUpdate {
            ws_online: Workspace::new(&online, 2 * BATCH),
            ws_target: Workspace::new(&online, BATCH),
            d_q: d_out(&actions, task.num_actions()),
            grads: vec![0.0; online.params.len()],
            online,
            target,
            x,
        }
    }

    fn run(&mut self) -> f32 {
        let b = BATCH;
        let d = self.online.inputs();
        self.online.forward(&self.x, 2 * b, &mut self.ws_online);
        self.target
            .forward(&self.x[b * d..], b, &mut self.ws_target);
        self.online.backward(
            &self.x[..b * d],
            b,
            &mut self.ws_online,
            &self.d_q,
            &mut self.grads,
        );
        self.grads[0] + self.ws_target.output(b)[0]
    }
}

fn task(size: (usize, usize)) -> Task {
    Task::new(size.0, size.1).unwrap()
}

/// Entity critic (mean pooling), one update-equivalent at batch 64.
#[divan::bench(args = SIZES, sample_count = 200)]
fn update_entity_mean(bencher: Bencher, size: (usize, usize)) {
    let mut u = EntityUpdate::new(task(size), Pooling::Mean);
    bencher.bench_local(|| black_box(u.run()));
}

/// Entity critic (mean and sum pooling), one update-equivalent at batch 64.
#[divan::bench(args = SIZES, sample_count = 200)]
fn update_entity_mean_sum(bencher: Bencher, size: (usize, usize)) {
    let mut u = EntityUpdate::new(task(size), Pooling::MeanAndSum);
    bencher.bench_local(|| black_box(u.run()));
}

/// The presets' MLP (relational, 128-128), one update-equivalent at batch 64.
#[divan::bench(args = SIZES, sample_count = 200)]
fn update_mlp(bencher: Bencher, size: (usize, usize)) {
    let mut u = MlpUpdate::new(task(size));
    bencher.bench_local(|| black_box(u.run()));
}

/// Encoding the 128 states of an update's batch for the entity critic (what a replay memory
/// of states adds to each update; the MLP's memory stores encodings).
#[divan::bench(args = SIZES)]
fn encode_entity_batch128(bencher: Bencher, size: (usize, usize)) {
    let task = task(size);
    let (states, _) = states(task);
    let mut batch = EntityBatch::new(2 * BATCH, task.locations()).unwrap();
    bencher.bench_local(|| {
        batch.clear();
        for s in &states {
            batch.push(task, s).unwrap();
        }
        black_box(batch.rows())
    });
}

/// Entity critic (mean and sum): the Q-values of one state, encoding included.
#[divan::bench(args = SIZES)]
fn decide_entity(bencher: Bencher, size: (usize, usize)) {
    let task = task(size);
    let sizes = EntitySizes::with_width(WIDTH, Pooling::MeanAndSum);
    let net = EntityCritic::new(&sizes, &mut seed::stream(0, seed::Stream::Init)).unwrap();
    let (states, _) = states(task);
    let mut scratch = EntityScratch::default();
    let mut q = vec![0.0; task.num_actions()];
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % states.len();
        net.q_values(task, black_box(&states[i]), &mut scratch, &mut q)
            .unwrap();
        black_box(q[0])
    });
}

/// The presets' MLP: the Q-values of one state, relational encoding included.
#[divan::bench(args = SIZES)]
fn decide_mlp(bencher: Bencher, size: (usize, usize)) {
    let task = task(size);
    let enc = Encoding::Relational;
    let sizes = [enc.len(task), MLP_HIDDEN, MLP_HIDDEN, task.num_actions()];
    let net = Mlp::new(&sizes, &mut seed::stream(0, seed::Stream::Init));
    let (states, _) = states(task);
    let mut x = vec![0.0; enc.len(task)];
    let mut scratch = [Vec::new(), Vec::new()];
    let mut q = vec![0.0; task.num_actions()];
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % states.len();
        enc.encode(task, black_box(&states[i]), &mut x);
        net.forward_one(&x, &mut scratch, &mut q);
        black_box(q[0])
    });
}

/// Median of `v` (sorted in place).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// µs per call of `f`, over a block of `reps` calls.
fn block(reps: usize, mut f: impl FnMut() -> f32) -> f64 {
    let t = Instant::now();
    for _ in 0..reps {
        black_box(f());
    }
    t.elapsed().as_secs_f64() * 1e6 / reps as f64
}

/// Entity (mean and sum, then mean) against MLP update-equivalents in alternating blocks of 20
/// (101 pairs after 5 warm-up pairs, the order flipped every pair); prints each median and the
/// median of the per-pair ratios.
fn paired() {
    const PAIRS: usize = 101;
    const REPS: usize = 20;
    println!("\npaired update-equivalents, batch 64 (alternating blocks of {REPS}, {PAIRS} pairs)");
    println!("size     critic            entity µs   MLP µs   entity/MLP (median of pair ratios)");
    for size in SIZES {
        for pooling in [Pooling::MeanAndSum, Pooling::Mean] {
            let mut e = EntityUpdate::new(task(size), pooling);
            let mut m = MlpUpdate::new(task(size));
            let (mut te, mut tm, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
            for pair in 0..PAIRS + 5 {
                let (a, b) = if pair % 2 == 0 {
                    let a = block(REPS, || e.run());
                    (a, block(REPS, || m.run()))
                } else {
                    let b = block(REPS, || m.run());
                    (block(REPS, || e.run()), b)
                };
                if pair >= 5 {
                    te.push(a);
                    tm.push(b);
                    ratio.push(a / b);
                }
            }
            println!(
                "{:<8} {:<17} {:>9.1} {:>8.1}   {:.3}",
                format!("({},{})", size.0, size.1),
                format!("entity-64 {pooling:?}"),
                median(&mut te),
                median(&mut tm),
                median(&mut ratio)
            );
        }
    }
}
