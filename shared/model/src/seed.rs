//! Rollout seeds derived from (run seed, iteration, condition, sample), never from the worker, so
//! results do not depend on how work is spread over processes.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a bijective avalanche mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of one rollout.
pub fn rollout_seed(run_seed: u64, iteration: u64, condition: u64, sample: u64) -> u64 {
    mix(mix(mix(mix(run_seed) ^ iteration) ^ condition) ^ sample)
}

/// Distinguishes the perturbation seed from the rollout seed it derives from ("perturb").
const PERTURBATION_STREAM: u64 = 0x0070_6572_7475_7262;

/// The seed of the randomized robot of a rollout (or of an emulated robot) whose own seed is
/// `seed`: a separate stream, so drawing the robot never shifts the rollout's noise draws.
pub fn perturbation_seed(seed: u64) -> u64 {
    mix(seed ^ PERTURBATION_STREAM)
}

/// The random stream of one rollout (portable: ChaCha8).
pub fn rollout_rng(run_seed: u64, iteration: u64, condition: u64, sample: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(rollout_seed(run_seed, iteration, condition, sample))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_in_every_coordinate() {
        let base = rollout_seed(1, 2, 3, 4);
        assert_ne!(base, rollout_seed(0, 2, 3, 4));
        assert_ne!(base, rollout_seed(1, 0, 3, 4));
        assert_ne!(base, rollout_seed(1, 2, 0, 4));
        assert_ne!(base, rollout_seed(1, 2, 3, 0));
        assert_ne!(rollout_seed(0, 1, 0, 0), rollout_seed(0, 0, 1, 0));
        assert_eq!(base, rollout_seed(1, 2, 3, 4));
        assert_ne!(perturbation_seed(base), base);
        assert_ne!(
            perturbation_seed(base),
            perturbation_seed(rollout_seed(1, 2, 3, 5))
        );
    }
}
