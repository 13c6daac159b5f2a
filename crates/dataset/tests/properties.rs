//! Property tests: any rollout that satisfies the layout written as `.npz` reads back bit
//! for bit (floats compared by their bits: NaNs, infinities, -0.0 and subnormals included).

use dataset::Rollout;
use proptest::prelude::*;

/// `n` floats of any bit pattern.
fn floats(n: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(any::<u32>().prop_map(f32::from_bits), n)
}

/// `n` floats, or none when `present` is false.
fn maybe_floats(present: bool, n: usize) -> impl Strategy<Value = Vec<f32>> {
    floats(if present { n } else { 0 })
}

/// A rollout of 1 to 5 steps: images present or not (and the initial one), keypoints
/// present or not, the performance columns present or not, particles present or not.
fn rollout() -> impl Strategy<Value = Rollout> {
    (
        1usize..6,
        prop_oneof![
            Just([0, 0]),
            (1usize..5, 1usize..5).prop_map(|(h, w)| [h, w])
        ],
        1usize..5,
        prop_oneof![Just(0usize), 1usize..7],
        any::<[bool; 3]>(),
        prop_oneof![Just(0usize), 1usize..5],
    )
        .prop_flat_map(
            |(t, hw, a, k, [initial_image, initial_keypoints, performance], n)| {
                let frame = hw[0] * hw[1] * 3;
                (
                    (
                        prop::collection::vec(any::<u8>(), t * frame),
                        prop::collection::vec(any::<u8>(), if initial_image { frame } else { 0 }),
                        floats(t * a),
                        floats(t),
                        prop::collection::vec(any::<bool>(), t),
                    ),
                    (
                        floats(t * k),
                        maybe_floats(initial_keypoints, k),
                        maybe_floats(performance, t),
                        maybe_floats(performance, t),
                    ),
                    (
                        floats(if n > 0 { (t + 1) * n * 3 } else { 0 }),
                        floats(if n > 0 {
                            (t + 1) * dataset::PICKERS * 3
                        } else {
                            0
                        }),
                        prop::collection::vec(
                            -1..n.max(1) as i32,
                            if n > 0 { t * dataset::PICKERS } else { 0 },
                        ),
                    ),
                )
                    .prop_map(
                        move |(
                            (observations, initial_observation, actions, rewards, terminals),
                            (keypoints, initial_keypoints, performance, normalized_performance),
                            (particles, pickers, held),
                        )| Rollout {
                            observations,
                            image_hw: hw,
                            initial_observation,
                            actions,
                            action_dim: a,
                            rewards,
                            terminals,
                            keypoints,
                            initial_keypoints,
                            keypoint_dim: k,
                            performance,
                            normalized_performance,
                            particles,
                            num_particles: n,
                            held,
                            pickers,
                        },
                    )
            },
        )
}

/// The rollout with every float replaced by its bits, for an exact comparison.
fn bits(r: &Rollout) -> impl PartialEq + std::fmt::Debug {
    let b = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    (
        (&r.observations, r.image_hw, &r.initial_observation),
        (b(&r.actions), r.action_dim, b(&r.rewards), &r.terminals),
        (b(&r.keypoints), b(&r.initial_keypoints), r.keypoint_dim),
        (b(&r.performance), b(&r.normalized_performance)),
        (b(&r.particles), r.num_particles, &r.held, b(&r.pickers)),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn a_rollout_written_as_npz_reads_back_bit_for_bit(rollout in rollout()) {
        prop_assert_eq!(rollout.layout_problem(), None);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.npz");
        rollout.write_npz(&path).unwrap();
        let back = Rollout::read_npz(&path).unwrap();
        prop_assert_eq!(bits(&back), bits(&rollout));
    }
}
