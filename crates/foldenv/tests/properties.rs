//! Property tests: the simulation is deterministic whatever the thread count and however a
//! vector env's envs are split: a `VecEnv` of N envs stepped on k threads gives, bit for
//! bit, what vector envs of a split of those N envs give on one thread each (a split into
//! ones: N single envs), across autoresets, and env 0 gives what a lone env gives.

use foldenv::config::ObservationMode;
use foldenv::{Action, Batch, ClothFoldEnv, EnvConfig, VecEnv};
use proptest::prelude::*;

/// A coarse cloth (9 × 6 particles), 2 frames a step, 2-step episodes (autoresets within a
/// few steps), keypoint observations, four variations.
fn config() -> EnvConfig {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.075;
    c.horizon = 2;
    c.action_repeat = 2;
    c.variations.count = 4;
    c.observation.mode = ObservationMode::Keypoints;
    c
}

/// What every env gave after each call: keypoint bits, reward bits, whether it reset, its
/// step, its non-finite positions.
type Trace = Vec<Vec<(Vec<u32>, u32, bool, usize, u64)>>;

/// Resets `seeds.len()` envs with `seeds` and steps them with `actions`, on a pool of `threads`.
fn trace(seeds: &[Option<u64>], actions: &[Vec<Action>], threads: usize) -> Trace {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let n = seeds.len();
        let mut vec = VecEnv::new(&config(), n).unwrap();
        let k = vec.env(0).keypoint_len();
        let mut kp = vec![0.0; n * k];
        let mut out: Trace = vec![Vec::new(); n];
        let mut record = |vec: &VecEnv, kp: &[f32]| {
            for (i, o) in vec.outcomes().iter().enumerate() {
                let bits = kp[i * k..(i + 1) * k].iter().map(|x| x.to_bits()).collect();
                out[i].push((
                    bits,
                    o.reward.to_bits(),
                    o.reset,
                    o.info.step,
                    o.info.non_finite_positions,
                ));
            }
        };
        vec.reset(
            seeds,
            Batch {
                keypoints: &mut kp,
                rgb: None,
            },
        )
        .unwrap();
        record(&vec, &kp);
        for a in actions {
            vec.step(
                a,
                Batch {
                    keypoints: &mut kp,
                    rgb: None,
                },
            )
            .unwrap();
            record(&vec, &kp);
        }
        out
    })
}

fn action() -> impl Strategy<Value = Action> {
    prop::array::uniform8(-1.0f32..=1.0)
}

/// N envs' seeds, `steps` rounds of their actions, and a split of the N into parts.
fn scenario() -> impl Strategy<Value = (Vec<Option<u64>>, Vec<Vec<Action>>, Vec<usize>)> {
    (1usize..5, 1usize..6).prop_flat_map(|(n, steps)| {
        (
            prop::collection::vec(prop::option::of(0u64..1000), n),
            prop::collection::vec(prop::collection::vec(action(), n), steps),
            prop::collection::vec(1usize..=n, 1..=n).prop_map(move |cuts| split(n, &cuts)),
        )
    })
}

/// Part sizes summing to `n`, taken from `cuts` while they fit (the rest in ones).
fn split(n: usize, cuts: &[usize]) -> Vec<usize> {
    let mut parts = Vec::new();
    let mut left = n;
    for &c in cuts {
        if left == 0 {
            break;
        }
        let c = c.min(left);
        parts.push(c);
        left -= c;
    }
    parts.extend(std::iter::repeat_n(1, left));
    parts
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    #[test]
    fn a_vector_env_on_any_threads_equals_any_split_of_it(
        (seeds, actions, parts) in scenario(),
        threads in 1usize..4,
    ) {
        let whole = trace(&seeds, &actions, threads);
        let mut start = 0;
        let mut pieces: Trace = Vec::new();
        for &len in &parts {
            let part_actions: Vec<Vec<Action>> =
                actions.iter().map(|a| a[start..start + len].to_vec()).collect();
            pieces.extend(trace(&seeds[start..start + len], &part_actions, 1));
            start += len;
        }
        prop_assert_eq!(&whole, &pieces, "split {:?} on {} threads", parts, threads);

        // Env 0 against a lone env, up to the end of its first episode.
        let mut lone = ClothFoldEnv::new(config()).unwrap();
        let (obs, _) = lone.reset(seeds[0].unwrap_or(0)).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(&whole[0][0].0, &bits(&obs.keypoints));
        for (t, a) in actions.iter().take(config().horizon).enumerate() {
            let s = lone.step(&a[0]).unwrap();
            prop_assert_eq!(&whole[0][t + 1].0, &bits(&s.obs.keypoints), "step {}", t);
            prop_assert_eq!(whole[0][t + 1].1, s.reward.to_bits());
        }
    }
}
