//! env › entities: the local facts of each location of a PickPlace state — the entity
//! features the object-centric critic (`learner::entity`) reads and [`super::Encoding::Entity`]
//! observes. Each location gets [`FEATURES`] values, 0 or 1, that never depend on N or M
//! beyond the location's own neighbourhood (no one-hot over M).

use super::pick_place::{MAX_LOCATIONS, State, Task};

/// Length of one location's feature vector.
pub const FEATURES: usize = 12;

/// The index of each feature in a location's vector: 1.0 when the fact holds, else 0.0.
pub mod feature {
    /// The arm is at this location.
    pub const ARM_HERE: usize = 0;
    /// The arm holds an object (the same at every location).
    pub const HOLDING: usize = 1;
    /// An object lies here.
    pub const OCCUPIED: usize = 2;
    /// The object lying here is on its own target (this location is the target of the object
    /// at it).
    pub const ON_TARGET: usize = 3;
    /// This location is the target of the held object.
    pub const HELD_TARGET: usize = 4;
    /// This location is the target of an object that lies on the row (not held) off its target.
    pub const PENDING_TARGET: usize = 5;
    /// This location is the target of some object.
    pub const IS_TARGET: usize = 6;
    /// The object lying here is off its target and another object lies on that target (it
    /// cannot go straight there: a swap or a chain).
    pub const BLOCKED: usize = 7;
    /// Location k − 1 exists.
    pub const LEFT_EXISTS: usize = 8;
    /// Location k + 1 exists.
    pub const RIGHT_EXISTS: usize = 9;
    /// An object lies at k − 1 (a push from here to the left is blocked).
    pub const LEFT_OCCUPIED: usize = 10;
    /// An object lies at k + 1.
    pub const RIGHT_OCCUPIED: usize = 11;
}

/// Writes the features of state `s` of `task` into `out` (M × [`FEATURES`], location 1 first;
/// see [`feature`] for each entry). A target 0 (a hindsight relabel's) matches no location.
/// The state must be the task's (positions and targets in 0..=M, the arm in 1..=M).
pub fn encode(task: Task, s: &State, out: &mut [f32]) {
    let (n, m) = (task.objects(), task.locations());
    debug_assert_eq!(out.len(), m * FEATURES);
    // by_loc[k]: 1 + the first object lying at location k (0: none); k = 0 is "carried".
    let mut by_loc = [0u8; MAX_LOCATIONS + 1];
    for i in (0..n).rev() {
        by_loc[s.objects_pos[i] as usize] = i as u8 + 1;
    }
    by_loc[0] = 0;
    let occupied = |loc: usize| loc >= 1 && loc <= m && by_loc[loc] > 0;
    out.fill(0.0);
    let bit = |b: bool| if b { 1.0 } else { 0.0 };
    for (k0, x) in out.chunks_exact_mut(FEATURES).enumerate() {
        let k = k0 + 1;
        x[feature::ARM_HERE] = bit(s.arm_pos as usize == k);
        x[feature::HOLDING] = bit(s.arm_state > 0);
        x[feature::OCCUPIED] = bit(occupied(k));
        x[feature::LEFT_EXISTS] = bit(k > 1);
        x[feature::RIGHT_EXISTS] = bit(k < m);
        x[feature::LEFT_OCCUPIED] = bit(occupied(k - 1));
        x[feature::RIGHT_OCCUPIED] = bit(occupied(k + 1));
    }
    for i in 0..n {
        let (pos, target) = (s.objects_pos[i] as usize, s.target_pos[i] as usize);
        let held = s.arm_state as usize == i + 1;
        if target >= 1 {
            let x = &mut out[(target - 1) * FEATURES..target * FEATURES];
            x[feature::IS_TARGET] = 1.0;
            if held {
                x[feature::HELD_TARGET] = 1.0;
            }
            if pos >= 1 && pos != target {
                x[feature::PENDING_TARGET] = 1.0;
            }
        }
        if pos >= 1 {
            let x = &mut out[(pos - 1) * FEATURES..pos * FEATURES];
            if pos == target {
                x[feature::ON_TARGET] = 1.0;
            } else if (0..n).any(|j| j != i && target >= 1 && s.objects_pos[j] as usize == target) {
                x[feature::BLOCKED] = 1.0;
            }
        }
    }
}
