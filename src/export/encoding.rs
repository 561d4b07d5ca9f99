//! export › encoding: the lesson's state vector turned into an agent's observation inside the
//! graph — `raw`, `one-hot`, `one-hot-sorted` and `relational`, as
//! [`Encoding::encode`](crate::env::Encoding::encode) writes them — and the agent's own
//! valid-action mask from the same vector, all of exact integer arithmetic ([`super::graph`]).
//!
//! The sorted encodings list the objects by (target, position). In the graph each object's
//! key is target · (M + 1) + position, its rank the number of objects of smaller key plus the
//! earlier objects of equal key (a stable sort; objects of equal key are equal in both fields,
//! which no state of the task has), and the permutation P\[k, i\] = \[rank_i = k\] moves
//! positions and targets into their slots by products and sums: no sorting operator, no
//! `Gather`, nothing but the linear maps, ReLUs and products the builder offers.

use super::graph::{Builder, Column, Value};
use crate::env::{Encoding, Task};

/// Where the fields of a state sit among the columns of a value: the arm's location, its
/// state (0 or the held object's slot), each object's position and each target.
struct Fields {
    arm_pos: usize,
    arm_state: usize,
    pos: Vec<usize>,
    target: Vec<usize>,
}

impl Fields {
    /// The lesson's vector `[arm_pos, arm_state, objects_pos(1..N), target_pos(1..N)]`.
    fn state_vector(n: usize) -> Fields {
        Fields {
            arm_pos: 0,
            arm_state: 1,
            pos: (2..2 + n).collect(),
            target: (2 + n..2 + 2 * n).collect(),
        }
    }
}

/// The observation of the state vector `state` (`[batch, 2 + 2N]`) in `encoding` of `task`.
pub fn observation(b: &mut Builder, task: Task, encoding: Encoding, state: &Value) -> Value {
    let n = task.objects();
    let fields = Fields::state_vector(n);
    let out = match encoding {
        Encoding::Raw => state.clone(),
        Encoding::OneHot => one_hot(b, task, state, &fields),
        Encoding::OneHotSorted => {
            let (sorted, fields) = sorted_state(b, task, state);
            one_hot(b, task, &sorted, &fields)
        }
        Encoding::Relational => {
            let (sorted, fields) = sorted_state(b, task, state);
            let hot = one_hot(b, task, &sorted, &fields);
            let relations = relations(b, n, &sorted, &fields);
            b.concat(&[&hot, &relations], None)
        }
        Encoding::Entity => unreachable!("export::check refuses the entity encoding's graph"),
    };
    debug_assert_eq!(out.width, encoding.len(task));
    out
}

/// Each field one-hot, in [`Encoding::OneHot`]'s layout: the arm over 1..M, its state over
/// 0..N, each object's position over 0..M, each target over 1..M.
fn one_hot(b: &mut Builder, task: Task, x: &Value, f: &Fields) -> Value {
    let (n, m) = (task.objects(), task.locations());
    let mut columns = Vec::with_capacity(Encoding::OneHot.len(task));
    columns.extend((1..=m).map(|k| Column::shift(f.arm_pos, -(k as f32))));
    columns.extend((0..=n).map(|s| Column::shift(f.arm_state, -(s as f32))));
    for &p in &f.pos {
        columns.extend((0..=m).map(|k| Column::shift(p, -(k as f32))));
    }
    for &t in &f.target {
        columns.extend((1..=m).map(|k| Column::shift(t, -(k as f32))));
    }
    b.is_zero(x, &columns)
}

/// The state with its objects in canonical order: `x` followed by the held object's slot
/// (0 for none) and the sorted positions and targets, and where those fields sit in it.
fn sorted_state(b: &mut Builder, task: Task, x: &Value) -> (Value, Fields) {
    let (n, m) = (task.objects(), task.locations());
    let f = Fields::state_vector(n);
    let pair = |i: usize, j: usize| i * n + j;
    // key_i − key_j for every (i, j): (M + 1)(target_i − target_j) + pos_i − pos_j.
    let scale = (m + 1) as f32;
    let key_diff: Vec<Column> = (0..n * n)
        .map(|ij| {
            let (i, j) = (ij / n, ij % n);
            Column {
                terms: vec![
                    (f.target[i], scale),
                    (f.target[j], -scale),
                    (f.pos[i], 1.0),
                    (f.pos[j], -1.0),
                ],
                offset: 0.0,
            }
        })
        .collect();
    let smaller = b.at_least_one(x, &key_diff); // [key_j < key_i] at (i, j)
    let equal = b.is_zero(x, &key_diff); // [key_j = key_i] at (i, j)
    let both = b.concat(&[&smaller, &equal], None);
    // rank_i = Σ_j [key_j < key_i] + Σ_{j<i} [key_j = key_i]
    let rank_columns: Vec<Column> = (0..n)
        .map(|i| {
            Column::sum(
                (0..n)
                    .map(|j| pair(i, j))
                    .chain((0..i).map(|j| n * n + pair(i, j))),
            )
        })
        .collect();
    let rank = b.linear(&both, &rank_columns, None);
    // P[k, i] = [rank_i = k] at column k·N + i.
    let perm_columns: Vec<Column> = (0..n * n)
        .map(|ki| Column::shift(ki % n, -((ki / n) as f32)))
        .collect();
    let perm = b.is_zero(&rank, &perm_columns);
    let perm2 = b.concat(&[&perm, &perm], None);
    // Each (k, i) column of the positions' and the targets' copies holds object i's value.
    let spread_columns: Vec<Column> = (0..2 * n * n)
        .map(|c| {
            let i = c % n;
            Column::shift(if c < n * n { f.pos[i] } else { f.target[i] }, 0.0)
        })
        .collect();
    let spread = b.linear(x, &spread_columns, None);
    let picked = b.mul(&perm2, &spread);
    // Slot k's position = Σ_i P[k, i] · pos_i, and its target likewise.
    let slot_columns: Vec<Column> = (0..2 * n)
        .map(|s| {
            let (half, k) = (s / n, s % n);
            Column::sum((0..n).map(|i| half * n * n + pair(k, i)))
        })
        .collect();
    let slots = b.linear(&picked, &slot_columns, None);
    // The held object's slot: Σ_i [arm_state = i + 1] · (rank_i + 1), 0 with the arm empty.
    let held_columns: Vec<Column> = (0..n)
        .map(|i| Column::shift(f.arm_state, -((i + 1) as f32)))
        .collect();
    let held = b.is_zero(x, &held_columns);
    let held_rank = b.mul(&held, &rank);
    let held_both = b.concat(&[&held_rank, &held], None);
    let carried = b.linear(&held_both, &[Column::sum(0..2 * n)], None);
    let w = x.width;
    let sorted = b.concat(&[x, &carried, &slots], None);
    let fields = Fields {
        arm_pos: f.arm_pos,
        arm_state: w,
        pos: (w + 1..w + 1 + n).collect(),
        target: (w + 1 + n..w + 1 + 2 * n).collect(),
    };
    (sorted, fields)
}

/// The four relations of each sorted slot, in [`Encoding::Relational`]'s layout: its object
/// lies on its target, the arm is at it, the arm is at its target, another object lies on its
/// target.
fn relations(b: &mut Builder, n: usize, x: &Value, f: &Fields) -> Value {
    let mut columns = Vec::with_capacity(3 * n + n * n);
    for k in 0..n {
        columns.push(Column::diff(f.pos[k], f.target[k], 0.0));
        columns.push(Column::diff(f.pos[k], f.arm_pos, 0.0));
        columns.push(Column::diff(f.target[k], f.arm_pos, 0.0));
    }
    // Column 3N + k·(N − 1) + r: [pos_l = target_k] for the r-th slot l ≠ k.
    for k in 0..n {
        for l in (0..n).filter(|&l| l != k) {
            columns.push(Column::diff(f.pos[l], f.target[k], 0.0));
        }
    }
    let equal = b.is_zero(x, &columns);
    let others: Vec<Column> = (0..n)
        .map(|k| Column::sum((0..n - 1).map(|r| 3 * n + k * (n - 1) + r)))
        .collect();
    let taken = b.at_least_one(&equal, &others);
    let all = b.concat(&[&equal, &taken], None);
    let layout: Vec<Column> = (0..4 * n)
        .map(|c| {
            let (k, r) = (c / 4, c % 4);
            let source = if r < 3 { 3 * k + r } else { equal.width + k };
            Column::shift(source, 0.0)
        })
        .collect();
    b.linear(&all, &layout, None)
}

/// The actions the agent may take in the state vector `x`, as 0/1 floats in action order
/// (pick, place, a move to each location): a pick with the arm empty over an object, a place
/// with the arm holding one over an empty location, a move elsewhere — and with `keep_wait`
/// the move to the arm's own location too ([`crate::env::policy::AgentView::mask`]).
pub fn agent_mask(b: &mut Builder, task: Task, x: &Value, keep_wait: bool) -> Value {
    let (n, m) = (task.objects(), task.locations());
    let f = Fields::state_vector(n);
    // [pos_i = arm_pos] for each object, then [arm_state = 0].
    let mut columns: Vec<Column> = (0..n)
        .map(|i| Column::diff(f.pos[i], f.arm_pos, 0.0))
        .collect();
    columns.push(Column::shift(f.arm_state, 0.0));
    let flags = b.is_zero(x, &columns);
    let occupied = b.linear(&flags, &[Column::sum(0..n)], None);
    let empty = b.linear(&flags, &[Column::sum([n])], None);
    let pick = b.mul(&occupied, &empty);
    let parts = b.concat(&[&occupied, &empty, &pick], None);
    // (1 − occupied)(1 − empty) = 1 − occupied − empty + occupied · empty
    let place = b.linear(
        &parts,
        &[Column {
            terms: vec![(0, -1.0), (1, -1.0), (2, 1.0)],
            offset: 1.0,
        }],
        None,
    );
    let moves = if keep_wait {
        let ones: Vec<Column> = (0..m)
            .map(|_| Column {
                terms: Vec::new(),
                offset: 1.0,
            })
            .collect();
        b.linear(x, &ones, None)
    } else {
        let here: Vec<Column> = (1..=m)
            .map(|k| Column::shift(f.arm_pos, -(k as f32)))
            .collect();
        let here = b.is_zero(x, &here);
        let elsewhere: Vec<Column> = (0..m)
            .map(|k| Column {
                terms: vec![(k, -1.0)],
                offset: 1.0,
            })
            .collect();
        b.linear(&here, &elsewhere, None)
    };
    b.concat(&[&pick, &place, &moves], None)
}
