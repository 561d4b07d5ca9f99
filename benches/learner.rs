//! Benchmarks of the learner stage: one DQN update at batch 32 (6-64-64-8 and 6-256-256-8, the
//! lesson's (2,6) raw observation and actions), and a greedy action at batch 1.
//! Run: `cargo bench --bench learner`. Divan reports medians.

use divan::{Bencher, black_box};
use pickplace_rl::config::TrainConfig;
use pickplace_rl::learner::bench::{ACTIONS, BATCH, GREEDY_OBS, OBS, UpdateFixture, filled_buffer};
use pickplace_rl::learner::qnet::Mlp;
use pickplace_rl::replay::Batch;
use pickplace_rl::seed;

fn main() {
    divan::main();
}

/// One `Dqn::update` (double DQN, L2 1e-4, soft target update every step) on a pre-sampled
/// batch of 32, after 2,000 warm-up updates so Adam's moments are in their steady state: the
/// shared fixture `learner::bench::UpdateFixture`, as `pickplace bench` times it. Its
/// throughput counts FLOPs as items (`UpdateFixture::flops`: the matrix products' multiplies
/// and adds): "Gitem/s" is GFLOP/s.
#[divan::bench(args = [64, 256], sample_count = 300)]
fn dqn_update_batch32(bencher: Bencher, width: usize) {
    let mut config = TrainConfig::default();
    config.agent.hidden = vec![width, width];
    config.agent.optimizer.learn_rate = 5e-4;
    let mut fixture = UpdateFixture::new(config.dqn_settings(OBS, ACTIONS));
    let flops = fixture.flops();
    bencher
        .counter(divan::counter::ItemsCount::new(flops))
        .bench_local(|| black_box(fixture.update()));
}

/// Sampling a batch of 32 from a full buffer of 10,000.
#[divan::bench]
fn replay_sample_batch32(bencher: Bencher) {
    let buf = filled_buffer();
    let mut rng = seed::stream(2, seed::Stream::Replay);
    let mut batch = Batch::default();
    bencher.bench_local(|| {
        buf.sample(BATCH, &mut rng, &mut batch);
        black_box(batch.rewards[0])
    });
}

/// Q-values of one observation (the greedy-action path, `Mlp::forward_one`).
#[divan::bench(args = [64, 256])]
fn greedy_q_values(bencher: Bencher, width: usize) {
    let net = Mlp::new(
        &[OBS, width, width, ACTIONS],
        &mut seed::stream(0, seed::Stream::Init),
    );
    let obs = GREEDY_OBS;
    let mut scratch = [Vec::new(), Vec::new()];
    let mut q = [0.0f32; ACTIONS];
    bencher.bench_local(|| {
        net.forward_one(black_box(&obs), &mut scratch, &mut q);
        black_box(q[0])
    });
}

/// The fused Adam + target-smoothing loop alone, over the parameters of the 6-W-W-8 critic.
#[divan::bench(args = [64, 256])]
fn adam_step(bencher: Bencher, width: usize) {
    use pickplace_rl::learner::qnet::Adam;
    let mut net = Mlp::new(
        &[OBS, width, width, ACTIONS],
        &mut seed::stream(0, seed::Stream::Init),
    );
    let mut target = net.params.clone();
    let grads: Vec<f32> = net.params.iter().map(|p| p * 0.01).collect();
    let mut adam = Adam::new(net.params.len(), 5e-4, 0.9, 0.999, 1e-8);
    bencher.bench_local(|| {
        adam.step_all(&mut net.params, &grads, Some((&mut target, 1e-3)));
    });
}

/// Forward (64 rows: s and s') plus backward (32 rows) of the 6-W-W-8 critic.
#[divan::bench(args = [64, 256])]
fn forward_backward(bencher: Bencher, width: usize) {
    use pickplace_rl::learner::qnet::Workspace;
    let net = Mlp::new(
        &[OBS, width, width, ACTIONS],
        &mut seed::stream(0, seed::Stream::Init),
    );
    let mut ws = Workspace::new(&net, 64);
    let x: Vec<f32> = (0..64 * OBS).map(|i| (i % 7) as f32).collect();
    let d_out = vec![0.01f32; 32 * ACTIONS];
    let mut grads = vec![0.0; net.params.len()];
    bencher.bench_local(|| {
        net.forward(&x, 64, &mut ws);
        net.backward(&x[..32 * OBS], 32, &mut ws, &d_out, &mut grads);
    });
}
