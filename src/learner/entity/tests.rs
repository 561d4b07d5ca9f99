//! learner › entity › tests: the entity critic against an f64 reference and finite
//! differences, padding and mixed sizes bit for bit, and hand-derived features.

use super::*;
use crate::env::pick_place::{Action, transition};
use crate::kernels::{Simd, active_simd, force_simd};
use proptest::prelude::*;

/// One layer of the f64 reference: `x · W + b`, ReLU'd (recording `z > 0`) when `relu_out`.
fn ref_layer(p: &[f64], layer: &Layer, x: &[f64], relu_out: bool, pat: &mut Vec<bool>) -> Vec<f64> {
    (0..layer.fan_out)
        .map(|j| {
            let mut z = p[layer.bias.start + j];
            for (k, &xk) in x.iter().enumerate() {
                z += p[layer.weight.start + k * layer.fan_out + j] * xk;
            }
            if relu_out {
                pat.push(z > 0.0);
                z.max(0.0)
            } else {
                z
            }
        })
        .collect()
}

/// A stack of layers in f64, ReLU on all but the last unless `relu_last`.
fn ref_stack(
    p: &[f64],
    layers: &[Layer],
    x: &[f64],
    relu_last: bool,
    pat: &mut Vec<bool>,
) -> Vec<f64> {
    let mut a = x.to_vec();
    for (l, layer) in layers.iter().enumerate() {
        a = ref_layer(p, layer, &a, relu_last || l + 1 < layers.len(), pat);
    }
    a
}

/// The critic in f64 with plain loops, from the definition in the module doc (ψ's first layer
/// on the concatenation [h_k ; g], not split): Q of one row of features (`m × F`) with the arm
/// at `arm`, and the ReLU pattern — φ's units location by location, ψ's hidden units location
/// by location, then ρ's hidden units.
fn reference(net: &EntityCritic, p: &[f64], x: &[f64], arm: usize) -> (Vec<f64>, Vec<bool>) {
    let m = x.len() / FEATURES;
    let (h, c) = (net.sizes.embedding(), net.sizes.context());
    let mut pat = Vec::new();
    let emb: Vec<Vec<f64>> = x
        .chunks_exact(FEATURES)
        .map(|xk| ref_stack(p, net.phi(), xk, true, &mut pat))
        .collect();
    let mut g = vec![0.0; c];
    for hk in &emb {
        for j in 0..h {
            g[j] += hk[j];
        }
    }
    if net.sizes.pooling == Pooling::MeanAndSum {
        for j in 0..h {
            g[h + j] = g[j] / 8.0;
        }
    }
    for v in &mut g[..h] {
        *v /= m as f64;
    }
    let cat = |hk: &[f64]| [hk, &g[..]].concat();
    let mut q = vec![0.0; 2 + m];
    for k in 0..m {
        q[2 + k] = ref_stack(p, net.psi(), &cat(&emb[k]), false, &mut pat)[0];
    }
    let pr = ref_stack(p, net.rho(), &cat(&emb[arm]), false, &mut pat);
    q[..2].copy_from_slice(&pr);
    (q, pat)
}

/// The ReLU pattern the fast forward pass left in `ws` for row `b`, in [`reference`]'s order
/// (φ's through each location's distinct vector).
fn fast_pattern(net: &EntityCritic, ws: &EntityWorkspace, b: usize) -> Vec<bool> {
    let mut pat = Vec::new();
    let (from, to) = (ws.start[b], ws.start[b + 1]);
    for k in from..to {
        let u = ws.unique[k];
        for (l, layer) in net.phi().iter().enumerate() {
            let w = layer.fan_out;
            pat.extend(ws.phi_acts[l][u * w..(u + 1) * w].iter().map(|&a| a > 0.0));
        }
    }
    for k in from..to {
        for (l, layer) in net.psi().iter().enumerate().take(net.psi().len() - 1) {
            let w = layer.fan_out;
            pat.extend(ws.psi_acts[l][k * w..(k + 1) * w].iter().map(|&a| a > 0.0));
        }
    }
    for (l, layer) in net.rho().iter().enumerate().take(net.rho().len() - 1) {
        let w = layer.fan_out;
        pat.extend(ws.rho_acts[l][b * w..(b + 1) * w].iter().map(|&a| a > 0.0));
    }
    pat
}

/// A critic of `sizes` with every parameter (biases too) uniform in −1..1: with zero biases a
/// dead unit feeds an exact 0 into the next layer, putting its pre-activation on the kink.
fn random_critic(sizes: &EntitySizes, rng: &mut seed::Rng) -> EntityCritic {
    let mut net = EntityCritic::zeros(sizes).unwrap();
    for p in &mut net.params {
        *p = rng.random_range(-1.0..1.0);
    }
    net
}

/// What a gradient check found.
#[derive(Debug)]
struct GradientCheck {
    /// The fast gradient.
    grads: Vec<f32>,
    /// Parameters not compared: their ±h step crosses a ReLU kink.
    kinks: Vec<usize>,
}

/// Backward's gradient of loss = Σ c ⊙ Q over the first `rows` rows of a forward pass over
/// `2 · rows` rows (DQN's s then s'), of random features (1–5 locations a row, padded to 6,
/// arms anywhere; distinct vectors repeating), against central finite differences (step 1e-6)
/// of the f64 [`reference`], within 1e-3 + 1e-3 · |numeric| — the tolerance and kink method of
/// the MLP's check (`qnet::tests::check_gradients`). `c` is random on the padding outputs too,
/// which backward must ignore. Also checks [`EntityCritic::forward_one`] on every row against
/// the batched outputs, within 1e-4 · (1 + |Q|).
///
/// Kinks: with the ReLU pattern fixed, each pre-activation is affine in any one parameter — a
/// parameter lies on every input-to-output path at most once, even a shared one of φ, which
/// reaches Q(move to k) through h_k and through the pooled g, both affine in it — so the loss is
/// too and the central difference is exact up to rounding. A parameter whose step changes the
/// pattern is skipped (`kinks`); when f32 and f64 disagree on the pattern at the point itself
/// the case is skipped (`Ok(None)`).
fn check_gradients(
    seed: u64,
    sizes: &EntitySizes,
    rows: usize,
) -> Result<Option<GradientCheck>, String> {
    let mut rng = seed::stream(seed, seed::Stream::Init);
    let net = random_critic(sizes, &mut rng);
    let stride = 6;
    let mut batch = EntityBatch::new(2 * rows, stride).unwrap();
    // Locations of three kinds, so that distinct vectors repeat within and across rows: a real
    // vector drawn afresh, a copy of one of two real vectors (the hash map's path), one of four
    // binary vectors (the code table's).
    let real: Vec<Vec<f32>> = (0..2)
        .map(|_| (0..FEATURES).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let binary: Vec<Vec<f32>> = (0..4)
        .map(|_| {
            (0..FEATURES)
                .map(|_| rng.random_range(0..2) as f32)
                .collect()
        })
        .collect();
    for _ in 0..2 * rows {
        let m = rng.random_range(1..=5);
        let mut x = Vec::new();
        for _ in 0..m {
            match rng.random_range(0..3) {
                0 => x.extend((0..FEATURES).map(|_| rng.random_range(-1.0f32..1.0))),
                1 => x.extend(&real[rng.random_range(0..2)]),
                _ => x.extend(&binary[rng.random_range(0..4)]),
            }
        }
        batch.push_features(&x, rng.random_range(0..m)).unwrap();
    }
    let width = batch.outputs();
    let c: Vec<f32> = (0..rows * width)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut ws = EntityWorkspace::new(&net, 2 * rows, stride);
    net.forward(&batch, 0..2 * rows, &mut ws).unwrap();
    let mut grads = vec![f32::NAN; net.params.len()];
    net.backward(&mut ws, rows, &c, &mut grads).unwrap();
    // The batch-1 path on every row of this shape agrees with the batched one to rounding.
    let mut scratch = EntityScratch::default();
    for r in 0..2 * rows {
        let m = batch.counts()[r];
        let mut q = vec![0.0; 2 + m];
        let x = &batch.row(r).unwrap()[..m * FEATURES];
        net.forward_one(x, batch.arms()[r], &mut scratch, &mut q)
            .unwrap();
        for (j, (&one, &fast)) in q.iter().zip(&ws.output()[r * width..]).enumerate() {
            if (one - fast).abs() >= 1e-4 * (1.0 + fast.abs()) {
                return Err(format!(
                    "seed {seed}, {sizes:?}, row {r}, output {j}: batch-1 {one}, batched {fast}"
                ));
            }
        }
    }

    let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
    let rows64: Vec<(Vec<f64>, usize)> = (0..rows)
        .map(|b| {
            let m = batch.counts()[b];
            let x = &batch.row(b).unwrap()[..m * FEATURES];
            (x.iter().map(|&v| v as f64).collect(), batch.arms()[b])
        })
        .collect();
    let loss = |p: &[f64]| -> (f64, Vec<bool>) {
        let mut total = 0.0;
        let mut pattern = Vec::new();
        for (b, (x, arm)) in rows64.iter().enumerate() {
            let (q, pat) = reference(&net, p, x, *arm);
            total += q
                .iter()
                .zip(&c[b * width..])
                .map(|(q, &c)| q * c as f64)
                .sum::<f64>();
            pattern.extend(pat);
        }
        (total, pattern)
    };
    let (_, base) = loss(&p64);
    let fast: Vec<bool> = (0..rows).flat_map(|b| fast_pattern(&net, &ws, b)).collect();
    if fast != base {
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
            let layer = net
                .layers()
                .iter()
                .position(|l| l.weight.contains(&i) || l.bias.contains(&i));
            return Err(format!(
                "seed {seed}, {sizes:?}, {rows} rows, param {i} (layer {layer:?}): backward {} vs \
                 numeric {numeric}",
                grads[i]
            ));
        }
    }
    Ok(Some(GradientCheck { grads, kinks }))
}

fn pooling_strategy() -> impl Strategy<Value = Pooling> {
    prop_oneof![Just(Pooling::Mean), Just(Pooling::MeanAndSum)]
}

proptest! {
    /// See [`check_gradients`]: every parameter of φ (one to three layers), ψ and ρ (zero to two
    /// hidden layers), under both poolings.
    #[test]
    fn gradients_match_finite_differences(
        seed in any::<u64>(),
        embed in proptest::collection::vec(1usize..6, 1..4),
        head in proptest::collection::vec(1usize..6, 0..3),
        pooling in pooling_strategy(),
        rows in 1usize..4,
    ) {
        let sizes = EntitySizes { embed, head, pooling };
        check_gradients(seed, &sizes, rows).map_err(TestCaseError::fail)?;
    }

    /// Padding never changes a Q-value, bit for bit: each state's row evaluated alone (a batch
    /// of one row, padded to exactly its M) equals its row in a batch of states of other sizes,
    /// padded to 16 locations with NaN in every padding entry, behind a row the forward pass
    /// skips; padded outputs are −∞. Its gradient alone is the same, bit for bit, with NaN
    /// padding and NaN ∂loss/∂Q on the padded outputs.
    #[test]
    fn padding_never_changes_a_q_value(
        seed in any::<u64>(),
        tasks in proptest::collection::vec((1usize..5, 0usize..6), 1..6),
        pooling in pooling_strategy(),
    ) {
        let mut rng = seed::stream(seed, seed::Stream::Env);
        let net = EntityCritic::new(&EntitySizes::with_width(8, pooling), &mut rng).unwrap();
        let stride = 16;
        let mut mixed = EntityBatch::new(tasks.len() + 1, stride).unwrap();
        let filler = Task::new(2, 3).unwrap();
        mixed.push(filler, &filler.sample_start(&mut rng)).unwrap();
        let mut alone = Vec::new();
        for &(n, extra) in &tasks {
            let task = Task::new(n, n + 1 + extra).unwrap();
            let s = random_state(task, &mut rng);
            mixed.push(task, &s).unwrap();
            alone.push((task, s));
        }
        let padded: Vec<usize> = (0..mixed.rows())
            .flat_map(|r| (mixed.counts[r] * FEATURES..stride * FEATURES).map(move |i| r * stride * FEATURES + i))
            .collect();
        for i in padded {
            mixed.features[i] = f32::NAN;
        }
        let mut ws = EntityWorkspace::new(&net, mixed.rows(), stride);
        net.forward(&mixed, 1..mixed.rows(), &mut ws).unwrap();
        let width = ws.outputs();
        prop_assert_eq!(width, 2 + stride);
        for (b, (task, s)) in alone.iter().enumerate() {
            let m = task.locations();
            let mut one = EntityBatch::new(1, m).unwrap();
            one.push(*task, s).unwrap();
            let mut ws1 = EntityWorkspace::new(&net, 1, m);
            net.forward(&one, 0..1, &mut ws1).unwrap();
            let row = &ws.output()[b * width..(b + 1) * width];
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&row[..2 + m]), bits(ws1.output()));
            // The batch-1 path agrees to rounding (see the sizes test for the tolerance).
            let mut q1 = vec![0.0; 2 + m];
            net.q_values(*task, s, &mut EntityScratch::default(), &mut q1).unwrap();
            for (j, (&fast, &one)) in row.iter().zip(&q1).enumerate() {
                prop_assert!((fast - one).abs() < 1e-4 * (1.0 + fast.abs()), "output {}: {} vs {}", j, fast, one);
            }
            prop_assert!(row[2 + m..].iter().all(|&q| q == f32::NEG_INFINITY));

            // The gradient of one row: unpadded, and padded to 16 with NaN everywhere padding is.
            let d: Vec<f32> = (0..2 + m).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut g1 = vec![0.0; net.params.len()];
            net.backward(&mut ws1, 1, &d, &mut g1).unwrap();
            let mut wide = EntityBatch::new(1, stride).unwrap();
            wide.push(*task, s).unwrap();
            for v in &mut wide.features[m * FEATURES..] {
                *v = f32::NAN;
            }
            let mut ws2 = EntityWorkspace::new(&net, 1, stride);
            net.forward(&wide, 0..1, &mut ws2).unwrap();
            let mut d2 = vec![f32::NAN; 2 + stride];
            d2[..2 + m].copy_from_slice(&d);
            let mut g2 = vec![0.0; net.params.len()];
            net.backward(&mut ws2, 1, &d2, &mut g2).unwrap();
            prop_assert_eq!(bits(&g1), bits(&g2));
        }
    }
}

/// A state of `task` some random steps from a start (so the arm may hold an object and some
/// objects may be on their targets).
fn random_state(task: Task, rng: &mut seed::Rng) -> State {
    let mut s = task.sample_start(rng);
    for _ in 0..rng.random_range(0..12) {
        s = transition(
            &s,
            Action::from_index(rng.random_range(0..task.num_actions())),
        );
    }
    s
}

/// The draw proptest once found failing, kept as a fixed case (none yet: the kink method was
/// ported with the check). A fixed spread of shapes instead, under both poolings: the check runs
/// and skips fewer than a quarter of the parameters as kinks.
#[test]
fn gradient_check_runs_on_fixed_shapes() {
    for pooling in [Pooling::Mean, Pooling::MeanAndSum] {
        for (embed, head) in [
            (vec![3], vec![]),
            (vec![4, 5], vec![3]),
            (vec![2, 3, 4], vec![4, 2]),
        ] {
            let sizes = EntitySizes {
                embed,
                head,
                pooling,
            };
            for seed in 0..3 {
                let check = check_gradients(seed, &sizes, 3)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .expect("f32 and f64 agree on the ReLU pattern");
                assert!(
                    check.kinks.len() < check.grads.len() / 4,
                    "{:?}",
                    check.kinks
                );
                assert!(check.grads.iter().all(|g| g.is_finite()));
            }
        }
    }
}

/// One parameter set evaluates (2,6), (4,12) and (8,16) in one batch: rows of 8, 14 and 18
/// Q-values, −∞ past them; the batched pass, the batch-1 path and the f64 reference agree
/// within 1e-4 · (1 + |reference|) (f32 against f64 sums of a few hundred terms of order 1).
#[test]
fn the_same_parameters_evaluate_tasks_of_different_sizes() {
    for pooling in [Pooling::Mean, Pooling::MeanAndSum] {
        let mut rng = seed::stream(5, seed::Stream::Init);
        let net = EntityCritic::new(&EntitySizes::with_width(32, pooling), &mut rng).unwrap();
        let tasks = [(2, 6), (4, 12), (8, 16)].map(|(n, m)| Task::new(n, m).unwrap());
        let mut batch = EntityBatch::new(6, 16).unwrap();
        let mut states = Vec::new();
        for task in tasks.iter().chain(&tasks) {
            let s = random_state(*task, &mut rng);
            batch.push(*task, &s).unwrap();
            states.push((*task, s));
        }
        let mut ws = EntityWorkspace::new(&net, 6, 16);
        net.forward(&batch, 0..6, &mut ws).unwrap();
        // Locations repeat: φ ran on fewer distinct vectors than three quarters of the
        // 2 · (6 + 12 + 16) = 68 locations.
        assert!(
            ws.dedup.len < ws.start[6] * 3 / 4,
            "{} of {}",
            ws.dedup.len,
            ws.start[6]
        );
        let p64: Vec<f64> = net.params.iter().map(|&p| p as f64).collect();
        let mut scratch = EntityScratch::default();
        for (b, (task, s)) in states.iter().enumerate() {
            let m = task.locations();
            let row = &ws.output()[b * 18..(b + 1) * 18];
            assert!(row[..2 + m].iter().all(|q| q.is_finite()));
            assert!(row[2 + m..].iter().all(|&q| q == f32::NEG_INFINITY));
            let mut one = vec![0.0; 2 + m];
            net.q_values(*task, s, &mut scratch, &mut one).unwrap();
            let x: Vec<f64> = batch.row(b).unwrap()[..m * FEATURES]
                .iter()
                .map(|&v| v as f64)
                .collect();
            let (want, _) = reference(&net, &p64, &x, s.arm_pos as usize - 1);
            for j in 0..2 + m {
                let tol = 1e-4 * (1.0 + want[j].abs());
                assert!(
                    (row[j] as f64 - want[j]).abs() < tol && (one[j] as f64 - want[j]).abs() < tol,
                    "{pooling:?}, {task:?}, output {j}: batched {}, batch-1 {}, reference {}",
                    row[j],
                    one[j],
                    want[j]
                );
            }
        }
    }
}

/// The features of one location as the list of [`feature`] indices set to 1.
fn set_features(x: &[f32]) -> Vec<usize> {
    assert!(x.iter().all(|&v| v == 0.0 || v == 1.0));
    (0..FEATURES).filter(|&i| x[i] == 1.0).collect()
}

/// Hand-built states and the features derived by hand, location by location.
#[test]
fn hand_built_states_encode_to_hand_derived_features() {
    use feature::*;
    let encode = |n: usize, m: usize, v: &[i64]| -> Vec<Vec<usize>> {
        let task = Task::new(n, m).unwrap();
        let s = task.state_from_slice(v).unwrap();
        let mut out = vec![f32::NAN; m * FEATURES];
        encode_state(task, &s, &mut out).unwrap();
        out.chunks_exact(FEATURES).map(set_features).collect()
    };
    // (2,6): arm at 3 holding object 1 (target 2); object 2 at 2 (target 5).
    //  L1: holding; right neighbour L2 occupied by object 2.
    //  L2: object 2 lies here (occupied) but its target is 5 (not on target); the held object's
    //      target (held target, a target); object 2's target 5 is free, so not blocked; L1 empty,
    //      L3 empty (the arm does not occupy).
    //  L3: the arm; left neighbour L2 occupied.
    //  L4: nothing but the neighbours' existence.
    //  L5: target of object 2, which lies on the row off its target (pending, a target).
    //  L6: the last location: no right neighbour.
    let got = encode(2, 6, &[3, 1, 0, 2, 2, 5]);
    let mid = [HOLDING, LEFT_EXISTS, RIGHT_EXISTS];
    assert_eq!(got[0], vec![HOLDING, RIGHT_EXISTS, RIGHT_OCCUPIED]);
    assert_eq!(
        got[1],
        vec![
            HOLDING,
            OCCUPIED,
            HELD_TARGET,
            IS_TARGET,
            LEFT_EXISTS,
            RIGHT_EXISTS
        ]
    );
    assert_eq!(
        got[2],
        vec![ARM_HERE, HOLDING, LEFT_EXISTS, RIGHT_EXISTS, LEFT_OCCUPIED]
    );
    assert_eq!(got[3], mid.to_vec());
    assert_eq!(
        got[4],
        vec![
            HOLDING,
            PENDING_TARGET,
            IS_TARGET,
            LEFT_EXISTS,
            RIGHT_EXISTS
        ]
    );
    assert_eq!(got[5], vec![HOLDING, LEFT_EXISTS]);

    // (2,4), a swap: arm at 1, empty; object 1 at 2 (target 3), object 2 at 3 (target 2).
    //  L1: the arm; L2 to its right occupied.
    //  L2: object 1 (off target; its target L3 holds object 2: blocked); object 2's target, and
    //      object 2 lies off its target (pending); L3 occupied.
    //  L3: the mirror image: object 2 blocked by object 1 at its target L2; object 1's target.
    //  L4: the end of the row; L3 occupied.
    let got = encode(2, 4, &[1, 0, 2, 3, 3, 2]);
    assert_eq!(got[0], vec![ARM_HERE, RIGHT_EXISTS, RIGHT_OCCUPIED]);
    let swap = vec![
        OCCUPIED,
        PENDING_TARGET,
        IS_TARGET,
        BLOCKED,
        LEFT_EXISTS,
        RIGHT_EXISTS,
    ];
    assert_eq!(got[1], [swap.clone(), vec![RIGHT_OCCUPIED]].concat());
    assert_eq!(got[2], [swap, vec![LEFT_OCCUPIED]].concat());
    assert_eq!(got[3], vec![LEFT_EXISTS, LEFT_OCCUPIED]);

    // (3,5): arm at 5, empty; object 1 at 1 on its target 1; object 2 at 2 (target 4, where
    // object 3 lies: blocked); object 3 at 4 (target 3, free: not blocked).
    //  L1: object 1 on its target (a target, not pending); L2 occupied.
    //  L2: object 2, blocked; both neighbours L1 occupied, L3 empty.
    //  L3: empty; object 3's target (pending); L2 and L4 occupied.
    //  L4: object 3; object 2's target (pending); L3 and L5 empty.
    //  L5: the arm; L4 occupied; no right neighbour.
    let got = encode(3, 5, &[5, 0, 1, 2, 4, 1, 4, 3]);
    assert_eq!(
        got[0],
        vec![OCCUPIED, ON_TARGET, IS_TARGET, RIGHT_EXISTS, RIGHT_OCCUPIED]
    );
    assert_eq!(
        got[1],
        vec![OCCUPIED, BLOCKED, LEFT_EXISTS, RIGHT_EXISTS, LEFT_OCCUPIED]
    );
    assert_eq!(
        got[2],
        vec![
            PENDING_TARGET,
            IS_TARGET,
            LEFT_EXISTS,
            RIGHT_EXISTS,
            LEFT_OCCUPIED,
            RIGHT_OCCUPIED
        ]
    );
    assert_eq!(
        got[3],
        vec![
            OCCUPIED,
            PENDING_TARGET,
            IS_TARGET,
            LEFT_EXISTS,
            RIGHT_EXISTS
        ]
    );
    assert_eq!(got[4], vec![ARM_HERE, LEFT_EXISTS, LEFT_OCCUPIED]);

    // (1,3) relabelled by hindsight to target 0 while carried: a target 0 matches no location,
    // so only the arm, the load and the neighbours' existence show.
    let task = Task::new(1, 3).unwrap();
    let s = State {
        arm_pos: 2,
        arm_state: 1,
        ..State::default()
    };
    let mut out = vec![0.0; 3 * FEATURES];
    encode_state(task, &s, &mut out).unwrap();
    let got: Vec<Vec<usize>> = out.chunks_exact(FEATURES).map(set_features).collect();
    assert_eq!(got[0], vec![HOLDING, RIGHT_EXISTS]);
    assert_eq!(got[1], vec![ARM_HERE, HOLDING, LEFT_EXISTS, RIGHT_EXISTS]);
    assert_eq!(got[2], vec![HOLDING, LEFT_EXISTS]);
}

/// Parameter counts by hand at width 64 (φ = 12-64-64, ψ = [h;g]-64-1, ρ = [h;g]-64-2):
/// φ 12·64 + 64 + 64·64 + 64 = 4,992; with the mean (g of 64) ψ 128·64 + 64 + 64 + 1 = 8,321
/// and ρ 128·64 + 64 + 128 + 2 = 8,386, 21,699 in all; with mean and sum (g of 128) ψ 192·64 +
/// 64 + 64 + 1 = 12,417 and ρ 192·64 + 64 + 128 + 2 = 12,482, 29,891 in all — for every N and M.
#[test]
fn parameter_counts_by_hand() {
    let count = |pooling| {
        EntityCritic::zeros(&EntitySizes::with_width(64, pooling))
            .unwrap()
            .params
            .len()
    };
    assert_eq!(count(Pooling::Mean), 21_699);
    assert_eq!(count(Pooling::MeanAndSum), 29_891);
    let net = EntityCritic::zeros(&EntitySizes::with_width(64, Pooling::Mean)).unwrap();
    assert_eq!(net.layers().len(), 6);
    assert_eq!(
        (net.phi().len(), net.psi().len(), net.rho().len()),
        (2, 2, 2)
    );
    assert_eq!(net.layers().last().unwrap().bias.end, 21_699);
}

/// Under every SIMD version of the hand-written loops the batched outputs, the gradient and the
/// batch-1 outputs agree bit for bit with the generic version's (the loops add in one order in
/// every width; the matrix products are matrixmultiply's own in every case).
#[test]
fn every_simd_version_gives_the_same_bits() {
    let mut rng = seed::stream(11, seed::Stream::Init);
    let net =
        EntityCritic::new(&EntitySizes::with_width(24, Pooling::MeanAndSum), &mut rng).unwrap();
    let tasks = [(2, 6), (4, 12), (8, 16)].map(|(n, m)| Task::new(n, m).unwrap());
    let mut batch = EntityBatch::new(6, 16).unwrap();
    let mut states = Vec::new();
    for task in tasks.iter().chain(&tasks) {
        let s = random_state(*task, &mut rng);
        batch.push(*task, &s).unwrap();
        states.push((*task, s));
    }
    let d: Vec<f32> = (0..3 * 18).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut results: Vec<(Simd, Vec<u32>)> = Vec::new();
    for simd in Simd::ALL {
        if let Err(e) = force_simd(Some(simd)) {
            println!("skipping the {simd:?} version: {e}");
            continue;
        }
        assert_eq!(active_simd(), simd);
        let mut ws = EntityWorkspace::new(&net, 6, 16);
        net.forward(&batch, 0..6, &mut ws).unwrap();
        let mut seen = ws.output().to_vec();
        let mut grads = vec![0.0; net.params.len()];
        net.backward(&mut ws, 3, &d, &mut grads).unwrap();
        seen.extend(&grads);
        let mut scratch = EntityScratch::default();
        for (task, s) in &states {
            let mut q = vec![0.0; task.num_actions()];
            net.q_values(*task, s, &mut scratch, &mut q).unwrap();
            seen.extend(q);
        }
        results.push((simd, seen.iter().map(|v| v.to_bits()).collect()));
    }
    force_simd(None).unwrap();
    let generic = &results.last().expect("the generic version always runs").1;
    for (simd, bits) in &results {
        assert!(bits == generic, "{simd:?} differs from the generic version");
    }
}

/// Bad input at the edges is an error naming it, never a panic.
#[test]
fn bad_input_is_an_error() {
    let sizes = EntitySizes::with_width(4, Pooling::Mean);
    let net = EntityCritic::zeros(&sizes).unwrap();
    let task = Task::new(2, 6).unwrap();
    let s = task.state_from_slice(&[3, 0, 1, 2, 2, 5]).unwrap();

    let bad_sizes = EntitySizes {
        embed: vec![],
        ..sizes.clone()
    };
    assert!(matches!(
        EntityCritic::zeros(&bad_sizes),
        Err(EntityError::Sizes(_))
    ));
    let zero_width = EntitySizes {
        head: vec![0],
        ..sizes.clone()
    };
    assert!(matches!(
        EntityCritic::zeros(&zero_width),
        Err(EntityError::Sizes(_))
    ));

    let mut out = vec![0.0; 5 * FEATURES];
    assert!(matches!(
        encode_state(task, &s, &mut out),
        Err(EntityError::Length { .. })
    ));
    let mut out = vec![0.0; 6 * FEATURES];
    let arm0 = State { arm_pos: 0, ..s };
    let err = encode_state(task, &arm0, &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "state out of range for the task of 2 objects on 6 locations: arm_pos = 0"
    );
    let far = State {
        objects_pos: [7, 2, 0, 0, 0, 0, 0, 0],
        ..s
    };
    assert!(encode_state(task, &far, &mut out).is_err());

    let mut batch = EntityBatch::new(1, 5).unwrap();
    assert_eq!(
        batch.push(task, &s).unwrap_err(),
        EntityError::Locations {
            locations: 6,
            max: 5
        }
    );
    assert_eq!(batch.rows(), 0);
    batch.push_features(&[0.0; 2 * FEATURES], 1).unwrap();
    assert_eq!(
        batch.push_features(&[0.0; FEATURES], 0).unwrap_err(),
        EntityError::BatchFull { capacity: 1 }
    );
    let mut other = EntityBatch::new(2, 5).unwrap();
    assert!(matches!(
        other.push_features(&[0.0; 2 * FEATURES], 2),
        Err(EntityError::Arm {
            arm: 2,
            locations: 2
        })
    ));
    assert!(matches!(
        other.push_features(&[0.0; FEATURES + 1], 0),
        Err(EntityError::Length { .. })
    ));
    assert!(EntityBatch::new(1, 0).is_err());

    let mut ws = EntityWorkspace::new(&net, 1, 4);
    assert!(matches!(
        net.forward(&batch, 0..1, &mut ws),
        Err(EntityError::Workspace(_))
    ));
    let mut ws = EntityWorkspace::new(&net, 1, 5);
    assert!(net.forward(&batch, 0..2, &mut ws).is_err());
    net.forward(&batch, 0..1, &mut ws).unwrap();
    let mut grads = vec![0.0; net.params.len()];
    assert!(matches!(
        net.backward(&mut ws, 1, &[0.0; 6], &mut grads),
        Err(EntityError::Length { what: "d_q", .. })
    ));
    assert!(net.backward(&mut ws, 2, &[0.0; 14], &mut grads).is_err());
    assert!(
        net.backward(&mut ws, 1, &[0.0; 7], &mut grads[1..])
            .is_err()
    );
    net.backward(&mut ws, 1, &[0.0; 7], &mut grads).unwrap();
    let wide = EntityCritic::zeros(&EntitySizes::with_width(5, Pooling::Mean)).unwrap();
    assert!(wide.forward(&batch, 0..1, &mut ws).is_err());

    let mut scratch = EntityScratch::default();
    assert!(
        net.forward_one(&[0.0; 2 * FEATURES], 2, &mut scratch, &mut [0.0; 4])
            .is_err()
    );
    assert!(
        net.forward_one(&[0.0; 2 * FEATURES], 0, &mut scratch, &mut [0.0; 3])
            .is_err()
    );
    assert!(
        net.forward_one(&[], 0, &mut scratch, &mut [0.0; 2])
            .is_err()
    );
    assert!(
        net.q_values(task, &arm0, &mut scratch, &mut [0.0; 8])
            .is_err()
    );
    let mut net2 = net.clone();
    assert!(net2.set_params(&[0.0; 3]).is_err());
    net2.set_params(&vec![1.0; net.params.len()]).unwrap();
    assert!(net2.params.iter().all(|&p| p == 1.0));
}

/// With every parameter 0 but ρ's and ψ's output biases, every Q(pick), Q(place) and
/// Q(move to k) is that bias, and the gradient of Σ Q with respect to those biases counts the
/// rows (ρ) and the locations (ψ): a check of the output layout by hand.
#[test]
fn output_layout_by_hand() {
    let mut net = EntityCritic::zeros(&EntitySizes::with_width(4, Pooling::Mean)).unwrap();
    let psi_b = net.psi().last().unwrap().bias.clone();
    let rho_b = net.rho().last().unwrap().bias.clone();
    net.params[psi_b.start] = 3.0;
    net.params[rho_b.start] = 1.0;
    net.params[rho_b.start + 1] = 2.0;
    let mut batch = EntityBatch::new(2, 4).unwrap();
    let (t1, t2) = (Task::new(1, 3).unwrap(), Task::new(2, 4).unwrap());
    batch
        .push(
            t1,
            &t1.sample_start(&mut seed::stream(0, seed::Stream::Env)),
        )
        .unwrap();
    batch
        .push(
            t2,
            &t2.sample_start(&mut seed::stream(0, seed::Stream::Env)),
        )
        .unwrap();
    let mut ws = EntityWorkspace::new(&net, 2, 4);
    net.forward(&batch, 0..2, &mut ws).unwrap();
    let ninf = f32::NEG_INFINITY;
    assert_eq!(
        ws.output(),
        &[1.0, 2.0, 3.0, 3.0, 3.0, ninf, 1.0, 2.0, 3.0, 3.0, 3.0, 3.0]
    );
    let mut grads = vec![0.0; net.params.len()];
    net.backward(&mut ws, 2, &[1.0; 12], &mut grads).unwrap();
    assert_eq!(grads[psi_b.start], 7.0); // 3 + 4 locations
    assert_eq!(&grads[rho_b], &[2.0, 2.0]); // 2 rows
}
