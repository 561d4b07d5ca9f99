//! seed: the first stop of the flow's randomness. One run seed → named, independent random
//! streams (env, explore, replay, init, eval, policy); nothing in the crate uses `thread_rng`.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The random generator used everywhere: ChaCha8, portable and reproducible bit for bit.
pub type Rng = ChaCha8Rng;

/// A named stream of a run seed. Each stream is ChaCha8 with the run seed as key and its own
/// stream id, so drawing more numbers from one never shifts another.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Starting states of training episodes.
    Env = 1,
    /// ε-greedy exploration.
    Explore = 2,
    /// Replay-buffer sampling and hindsight goal choice.
    Replay = 3,
    /// Network initialisation.
    Init = 4,
    /// Evaluation (where its starts are not given by explicit seeds).
    Eval = 5,
    /// Actions of a random or stochastic policy (e.g. `pickplace sim` without an agent).
    Policy = 6,
    /// Hindsight goal choice.
    Hindsight = 7,
    /// Start prioritisation: which episodes replay a start, and which.
    Starts = 8,
}

/// The generator of stream `stream` of run seed `seed`.
pub fn stream(seed: u64, stream: Stream) -> Rng {
    let mut rng = Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

/// The generator a Gymnasium-style `reset(Some(seed))` starts from (stream 0 of `seed`).
pub fn episode(seed: u64) -> Rng {
    Rng::seed_from_u64(seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;

    #[test]
    fn streams_of_one_seed_differ_and_repeat() {
        let a = stream(7, Stream::Env).next_u64();
        let b = stream(7, Stream::Explore).next_u64();
        assert_ne!(a, b);
        assert_eq!(a, stream(7, Stream::Env).next_u64());
        assert_ne!(a, episode(7).next_u64());
    }
}
