//! env › curriculum: one training environment that moves through PickPlace tasks of growing
//! size (issue 20, §3), for a critic whose parameters do not depend on N or M. Each stage is a
//! [`PickPlace`] of its own (N, M) with the entity encoding; the curriculum pads every
//! observation to the widest stage's locations (zeros past a stage's M, which the entity critic
//! reads as absent locations) and every action mask with `false` past a stage's `2 + M`, so the
//! replay memory and the critic see one width while the sizes mix.
//!
//! A stage's episodes draw from its own generator. When the curriculum moves on, the next
//! stage's generator is seeded from the current one's next draw, so every start of a run still
//! derives from the run's seed, and only the current stage's generator is state to save.

use super::entities::FEATURES;
use super::pick_place::{MAX_OBJECTS, PickPlace, State};
use super::{Env, GoalEnv, Outcome, Step};
use rand::RngCore as _;

/// One stage: its environment and step limit.
#[derive(Clone, Debug)]
pub struct Stage {
    /// The stage's task, with the entity encoding.
    pub env: PickPlace,
    /// Its episodes' step limit T.
    pub max_steps: u32,
}

/// The curriculum environment: see the module docs.
#[derive(Clone, Debug)]
pub struct Curriculum {
    stages: Vec<Stage>,
    stage: usize,
    max_locations: usize,
}

impl Curriculum {
    /// The curriculum of `stages`, smallest first, at its first stage.
    ///
    /// # Panics
    /// If there is no stage (config validation requires one).
    pub fn new(stages: Vec<Stage>) -> Curriculum {
        assert!(!stages.is_empty(), "a curriculum needs a stage");
        let max_locations = stages.iter().map(|s| s.env.task.locations()).max().unwrap();
        Curriculum {
            stages,
            stage: 0,
            max_locations,
        }
    }

    /// The current stage's index (0 first).
    pub fn stage(&self) -> usize {
        self.stage
    }

    /// Number of stages.
    pub fn stages(&self) -> usize {
        self.stages.len()
    }

    /// The current stage.
    pub fn current(&self) -> &Stage {
        &self.stages[self.stage]
    }

    /// Whether the current stage is the last.
    pub fn at_last(&self) -> bool {
        self.stage + 1 == self.stages.len()
    }

    /// Moves to the next stage, seeding its generator from the current one's next draw; its
    /// index, or `None` at the last stage.
    pub fn advance(&mut self) -> Option<usize> {
        if self.at_last() {
            return None;
        }
        let seed = self.env_mut().generator().map(|g| g.next_u64());
        self.stage += 1;
        self.env_mut().reset(seed);
        Some(self.stage)
    }

    /// Puts the curriculum at stage `stage` (a restored run), drawing nothing; `false` if
    /// there is no such stage.
    pub fn set_stage(&mut self, stage: usize) -> bool {
        if stage >= self.stages.len() {
            return false;
        }
        self.stage = stage;
        true
    }

    fn env(&self) -> &PickPlace {
        &self.stages[self.stage].env
    }

    fn env_mut(&mut self) -> &mut PickPlace {
        &mut self.stages[self.stage].env
    }
}

impl Env for Curriculum {
    type State = State;

    fn num_actions(&self) -> usize {
        2 + self.max_locations
    }

    fn obs_len(&self) -> usize {
        self.max_locations * FEATURES
    }

    fn reset(&mut self, seed: Option<u64>) -> State {
        self.env_mut().reset(seed)
    }

    /// # Panics
    /// If `action` is past the current stage's actions (a move to a location it does not have:
    /// curricula require action masking, which never chooses one).
    fn step(&mut self, action: usize) -> Step<State> {
        self.env_mut().step(action)
    }

    fn state(&self) -> State {
        self.env().state()
    }

    fn true_state(&self) -> State {
        self.env().true_state()
    }

    fn outcomes(&self, state: &State, action: usize) -> Option<Vec<Outcome<State>>> {
        self.env().outcomes(state, action)
    }

    fn valid_actions(&self, state: &State, mask: &mut [bool]) {
        let own = self.env().num_actions();
        self.env().valid_actions(state, &mut mask[..own]);
        mask[own..].fill(false);
    }

    fn wait_action(&self, state: &State) -> Option<usize> {
        self.env().wait_action(state)
    }

    fn encode(&self, state: &State, out: &mut [f32]) {
        let own = self.env().obs_len();
        self.env().encode(state, &mut out[..own]);
        out[own..].fill(0.0);
    }

    fn generator(&mut self) -> Option<&mut crate::seed::Rng> {
        self.env_mut().generator()
    }

    fn reset_to(&mut self, start: &State) -> Option<State> {
        self.env_mut().reset_to(start)
    }

    fn as_curriculum(&mut self) -> Option<&mut Curriculum> {
        Some(self)
    }
}

impl GoalEnv for Curriculum {
    type Goal = [u8; MAX_OBJECTS];

    fn achieved_goal(&self, state: &State) -> Self::Goal {
        self.env().achieved_goal(state)
    }

    fn desired_goal(&self, state: &State) -> Self::Goal {
        self.env().desired_goal(state)
    }

    fn with_desired_goal(&self, state: &State, goal: Self::Goal) -> State {
        self.env().with_desired_goal(state, goal)
    }

    fn reward(&self, state: &State, action: usize, next: &State) -> f64 {
        self.env().reward(state, action, next)
    }

    fn is_done(&self, state: &State, action: usize, next: &State) -> bool {
        self.env().is_done(state, action, next)
    }

    fn goal_distance(&self, state: &State) -> u32 {
        self.env().goal_distance(state)
    }

    fn is_valid_goal(&self, goal: &Self::Goal) -> bool {
        self.env().is_valid_goal(goal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::pick_place::{Encoding, RewardKind, Task};

    fn stage(n: usize, m: usize) -> Stage {
        Stage {
            env: PickPlace::new(
                Task::new(n, m).unwrap(),
                RewardKind::Shaped,
                Encoding::Entity,
            ),
            max_steps: 15 * n as u32,
        }
    }

    /// Observations are padded to the widest stage with zeros and masks with `false`; the
    /// stage's own part is the stage env's own, bit for bit.
    #[test]
    fn observations_and_masks_are_padded_to_the_widest_stage() {
        let mut c = Curriculum::new(vec![stage(1, 3), stage(2, 5)]);
        assert_eq!((c.obs_len(), c.num_actions()), (60, 7));
        let s = c.reset(Some(4));
        let mut out = vec![9.0; 60];
        c.encode(&s, &mut out);
        let mut own = vec![0.0; 36];
        c.current().env.encode(&s, &mut own);
        assert_eq!(&out[..36], &own[..]);
        assert!(out[36..].iter().all(|&v| v == 0.0));
        let mut mask = vec![true; 7];
        c.valid_actions(&s, &mut mask);
        assert_eq!(&mask[5..], [false, false]);
    }

    /// Moving on seeds the next stage from the current generator: two curricula advanced at the
    /// same point draw the same next starts, and a different history draws different ones.
    #[test]
    fn advancing_seeds_the_next_stage_from_the_current_generator() {
        let run = |draws: usize| {
            let mut c = Curriculum::new(vec![stage(1, 3), stage(2, 5)]);
            c.reset(Some(7));
            for _ in 0..draws {
                c.reset(None);
            }
            assert_eq!(c.advance(), Some(1));
            assert_eq!(c.advance(), None);
            (0..5).map(|_| c.reset(None)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
