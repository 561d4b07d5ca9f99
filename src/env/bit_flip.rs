//! env › bit_flip: the bit-flipping task of the HER paper (Andrychowicz et al. 2017, §4.1),
//! which validates hindsight replay against a published result: n bits, action i flips bit i,
//! reward −1 until the bits equal the goal, then 0; random start and goal; episodes of n steps.

use rand::Rng as _;

use super::{Env, GoalEnv, Step};
use crate::seed;

/// Bits and goal, bit i of each `u64`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Bits {
    /// The current bits.
    pub bits: u64,
    /// The goal bits.
    pub goal: u64,
}

/// The environment: `n` bits (1..=64).
#[derive(Clone, Debug)]
pub struct BitFlip {
    n: u32,
    state: Bits,
    rng: seed::Rng,
}

impl BitFlip {
    /// `n` bits; `None` unless 1 ≤ n ≤ 64.
    pub fn new(n: u32) -> Option<BitFlip> {
        (1..=64).contains(&n).then(|| {
            let mut env = BitFlip {
                n,
                state: Bits { bits: 0, goal: 1 },
                rng: seed::episode(0),
            };
            env.reset(Some(0));
            env
        })
    }

    /// Number of bits.
    pub fn bits(&self) -> u32 {
        self.n
    }

    fn mask(&self) -> u64 {
        if self.n == 64 {
            u64::MAX
        } else {
            (1u64 << self.n) - 1
        }
    }
}

impl Env for BitFlip {
    type State = Bits;

    fn num_actions(&self) -> usize {
        self.n as usize
    }

    fn obs_len(&self) -> usize {
        2 * self.n as usize
    }

    /// A uniformly random start and a uniformly random goal different from it.
    fn reset(&mut self, seed: Option<u64>) -> Bits {
        if let Some(seed) = seed {
            self.rng = seed::episode(seed);
        }
        let bits = self.rng.random::<u64>() & self.mask();
        let goal = loop {
            let g = self.rng.random::<u64>() & self.mask();
            if g != bits {
                break g;
            }
        };
        self.state = Bits { bits, goal };
        self.state
    }

    fn step(&mut self, action: usize) -> Step<Bits> {
        assert!(
            action < self.n as usize,
            "action index {action} out of range"
        );
        let state = self.state;
        let next = Bits {
            bits: state.bits ^ (1 << action),
            ..state
        };
        self.state = next;
        Step {
            state: next,
            reward: self.reward(&state, action, &next),
            terminated: next.bits == next.goal,
            truncated: false,
        }
    }

    fn state(&self) -> Bits {
        self.state
    }

    fn valid_actions(&self, _state: &Bits, mask: &mut [bool]) {
        mask.fill(true);
    }

    /// Bits then goal, each as 0.0 / 1.0.
    fn encode(&self, state: &Bits, out: &mut [f32]) {
        let n = self.n as usize;
        for i in 0..n {
            out[i] = ((state.bits >> i) & 1) as f32;
            out[n + i] = ((state.goal >> i) & 1) as f32;
        }
    }

    fn generator(&mut self) -> Option<&mut seed::Rng> {
        Some(&mut self.rng)
    }
}

impl GoalEnv for BitFlip {
    type Goal = u64;

    fn achieved_goal(&self, state: &Bits) -> u64 {
        state.bits
    }

    fn desired_goal(&self, state: &Bits) -> u64 {
        state.goal
    }

    fn with_desired_goal(&self, state: &Bits, goal: u64) -> Bits {
        Bits { goal, ..*state }
    }

    fn reward(&self, _state: &Bits, _action: usize, next: &Bits) -> f64 {
        if next.bits == next.goal { 0.0 } else { -1.0 }
    }

    fn is_done(&self, _state: &Bits, _action: usize, next: &Bits) -> bool {
        next.bits == next.goal
    }

    fn goal_distance(&self, state: &Bits) -> u32 {
        (state.bits ^ state.goal).count_ones()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::check::{CheckOptions, check_env};

    #[test]
    fn passes_the_env_checker() {
        for n in [1, 5, 40, 64] {
            let mut env = BitFlip::new(n).unwrap();
            check_env(
                &mut env,
                CheckOptions {
                    episodes: 20,
                    steps: 80,
                },
            )
            .unwrap();
        }
        assert!(BitFlip::new(0).is_none() && BitFlip::new(65).is_none());
    }

    #[test]
    fn flipping_the_differing_bits_reaches_the_goal() {
        let mut env = BitFlip::new(8).unwrap();
        let s = env.reset(Some(3));
        assert_ne!(s.bits, s.goal);
        let diff = s.bits ^ s.goal;
        let flips: Vec<usize> = (0..8).filter(|i| diff >> i & 1 == 1).collect();
        for (k, &i) in flips.iter().enumerate() {
            let step = env.step(i);
            let last = k + 1 == flips.len();
            assert_eq!(step.terminated, last);
            assert_eq!(step.reward, if last { 0.0 } else { -1.0 });
        }
        let mut obs = vec![0.0; 16];
        env.encode(
            &Bits {
                bits: 0b101,
                goal: 0b110,
            },
            &mut obs,
        );
        assert_eq!(&obs[..3], &[1.0, 0.0, 1.0]);
        assert_eq!(&obs[8..11], &[0.0, 1.0, 1.0]);
    }
}
