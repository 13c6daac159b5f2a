//! Seeds derived from a base seed and a path of indices, so every rollout, candidate and
//! model has its own stream that does not depend on the order work is scheduled in.

/// Stream id of dataset collection rollouts.
pub const STREAM_COLLECT: u64 = 1;
/// Stream id of controller evaluation rollouts.
pub const STREAM_EVAL: u64 = 2;
/// Stream id of model initialisation and training.
pub const STREAM_MODEL: u64 = 3;
/// Stream id of soak episodes (`foldenv::soak`).
pub const STREAM_SOAK: u64 = 4;
/// Stream id of the episodes after a seeded reset ([`crate::vector::EpisodeSeeds`]).
pub const STREAM_EPISODE: u64 = 5;
/// Stream id of the CEM planner's samples ([`crate::cem`]).
pub const STREAM_PLAN: u64 = 6;

/// SplitMix64's finaliser: a bijective, well-mixing map on 64-bit integers.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed at `path` below `base`, e.g. `derive(run_seed, &[STREAM_EVAL, generation,
/// candidate, rollout])`. The base and the first index are mixed symmetrically, so
/// `derive(a, &[b, ..])` equals `derive(b, &[a, ..])`: streams are told apart below one base.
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

    /// SplitMix64's first outputs, as the reference `splitmix64.c` (Vigna) prints them: from
    /// state 0, and the first two from state 1 234 567.
    const SPLITMIX_FROM_0: u64 = 0xE220_A839_7B1D_CDAF;
    const SPLITMIX_FROM_1234567: [u64; 2] = [6_457_827_717_110_365_317, 3_203_168_211_198_807_973];

    #[test]
    fn mix_is_splitmix64() {
        assert_eq!(mix(0), SPLITMIX_FROM_0);
        assert_eq!(mix(1_234_567), SPLITMIX_FROM_1234567[0]);
        // The generator's second output mixes the state advanced once by the golden gamma.
        assert_eq!(
            mix(1_234_567u64.wrapping_add(0x9E37_79B9_7F4A_7C15)),
            SPLITMIX_FROM_1234567[1]
        );
    }

    #[test]
    fn derive_mixes_the_base_then_each_index() {
        // No index: the mixed base.
        assert_eq!(derive(0, &[]), SPLITMIX_FROM_0);
        assert_eq!(derive(1_234_567, &[]), SPLITMIX_FROM_1234567[0]);
        // Index 0 below base 0: mix(mix(0) ^ mix(0)) = mix(0).
        assert_eq!(derive(0, &[0]), SPLITMIX_FROM_0);
        assert_eq!(derive(0, &[0, 0]), SPLITMIX_FROM_0);
        // The base and the first index commute (both are mixed, then xor-ed).
        assert_eq!(derive(1, &[2, 5]), derive(2, &[1, 5]));
    }

    #[test]
    fn streams_give_distinct_seeds() {
        let streams = [STREAM_COLLECT, STREAM_EVAL, STREAM_MODEL, STREAM_SOAK];
        for base in [0, 7, 42, u64::MAX] {
            let mut seen = std::collections::HashSet::new();
            for stream in streams {
                for i in 0..64 {
                    assert!(
                        seen.insert(derive(base, &[stream, i])),
                        "collision at base {base} stream {stream} index {i}"
                    );
                }
            }
        }
    }
}
