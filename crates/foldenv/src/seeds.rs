//! Seeds derived from a base seed and a path of indices, so every rollout, candidate and
//! model has its own stream that does not depend on the order work is scheduled in.

/// Stream id of dataset collection rollouts.
pub const STREAM_COLLECT: u64 = 1;
/// Stream id of controller evaluation rollouts.
pub const STREAM_EVAL: u64 = 2;
/// Stream id of model initialisation and training.
pub const STREAM_MODEL: u64 = 3;

/// SplitMix64's finaliser: a bijective, well-mixing map on 64-bit integers.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed at `path` below `base`, e.g. `derive(run_seed, &[STREAM_EVAL, generation,
/// candidate, rollout])`.
pub fn derive(base: u64, path: &[u64]) -> u64 {
    path.iter().fold(mix(base), |acc, &i| mix(acc ^ mix(i)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distinct_paths_give_distinct_seeds() {
        let mut seen = std::collections::HashSet::new();
        for g in 0..20 {
            for c in 0..20 {
                for r in 0..4 {
                    assert!(
                        seen.insert(derive(1, &[g, c, r])),
                        "collision at {g} {c} {r}"
                    );
                }
            }
        }
        assert_ne!(derive(1, &[0, 1]), derive(1, &[1, 0]), "order matters");
        assert_ne!(derive(1, &[2]), derive(2, &[2]), "base matters");
    }

    #[test]
    fn is_a_pure_function() {
        assert_eq!(derive(42, &[3, 1, 4]), derive(42, &[3, 1, 4]));
    }
}
