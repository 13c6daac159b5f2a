//! Behaviour of the ClothFold environment as a user of the library sees it.

use foldenv::config::ObservationMode;
use foldenv::{
    Action, ClothFoldEnv, EnvConfig, EnvError, KeypointLayout, KeypointOrigin, PickPlaceMotion,
    PolicyConfig, PolicyKind, Recorder, Step, layout, make_policy, run_episode,
};
use glam::Vec3A;
use rayon::prelude::*;

/// A coarse cloth that still folds: 16 × 10 particles.
fn coarse() -> EnvConfig {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.04;
    c
}

fn scripted(config: EnvConfig, seed: u64) -> foldenv::EpisodeSummary {
    let mut env = ClothFoldEnv::new(config).unwrap();
    let mut policy = make_policy(PolicyKind::Scripted, &PolicyConfig::default());
    let summary = run_episode(&mut env, policy.as_mut(), seed, &mut ()).unwrap();
    assert_eq!(summary.non_finite_positions, 0, "seed {seed}");
    summary
}

#[test]
fn scripted_policy_folds_the_default_cloth() {
    let s = scripted(EnvConfig::default(), 0);
    assert!(
        s.final_normalized_performance >= 0.8,
        "normalized performance {}",
        s.final_normalized_performance
    );
}

#[test]
fn scripted_policy_folds_a_coarse_cloth() {
    let s = scripted(coarse(), 0);
    assert!(
        s.final_normalized_performance >= 0.8,
        "normalized performance {}",
        s.final_normalized_performance
    );
}

/// Tracks the closest non-neighbouring pair of an episode, frame by frame, as a fraction
/// of the collision distance.
struct ClosestPair(f32);

impl Recorder for ClosestPair {
    fn wants_frames(&self) -> bool {
        true
    }
    fn on_frame(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        let sim = env.sim();
        self.0 = self
            .0
            .min(sim.closest_colliding_pair_m() / sim.collision_distance_m());
        Ok(())
    }
}

#[test]
fn scripted_policy_folds_softgyms_96_by_58_cloth_keeping_its_layers_apart() {
    let mut config = EnvConfig::default();
    config.sim.cloth.grid = Some([96, 58]);
    let mut env = ClothFoldEnv::new(config).unwrap();
    assert_eq!(env.sim().positions().len(), 96 * 58);
    let mut policy = make_policy(PolicyKind::Scripted, &PolicyConfig::default());
    let mut closest = ClosestPair(f32::INFINITY);
    let s = run_episode(&mut env, policy.as_mut(), 0, &mut closest).unwrap();
    assert!(
        s.final_normalized_performance >= 0.8,
        "normalized performance {}",
        s.final_normalized_performance
    );
    assert!(
        closest.0 >= 0.8,
        "a pair came to {} of the collision distance",
        closest.0
    );
}

#[test]
fn scripted_policy_folds_rotated_and_resized_variations() {
    let mut config = coarse();
    config.variations.count = 6;
    config.variations.seed = 11;
    let scores: Vec<f32> = (0..6)
        .into_par_iter()
        .map(|seed| scripted(config.clone(), seed).final_normalized_performance)
        .collect();
    let min = scores.iter().copied().fold(f32::INFINITY, f32::min);
    assert!(min >= 0.7, "scores {scores:?}");
}

#[test]
fn a_pick_and_place_toward_the_corners_is_the_scripted_fold() {
    let mut config = coarse();
    config.variations.count = 4;
    config.variations.seed = 3;
    for seed in 0..2 {
        let mut env = ClothFoldEnv::new(config.clone()).unwrap();
        let (obs, _) = env.reset(seed).unwrap();
        let sim = env.sim();
        let [a0, a1, b0, b1] = layout::corners(sim.grid());
        let offsets = |i: usize, particle: usize| {
            let d = sim.positions()[particle] - sim.pickers()[i].pos;
            [d.x, d.z]
        };
        let mut motion = PickPlaceMotion::toward(
            Default::default(),
            sim,
            [
                [offsets(0, a0), offsets(0, b0)],
                [offsets(1, a1), offsets(1, b1)],
            ],
        );
        let mut twin = ClothFoldEnv::new(config.clone()).unwrap();
        twin.reset(seed).unwrap();
        let mut policy = make_policy(PolicyKind::Scripted, &PolicyConfig::default());
        policy.reset(seed);
        let mut obs = obs;
        for t in 0..config.horizon {
            let expected = policy.act(&obs, &twin);
            assert_eq!(motion.act(&env), expected, "seed {seed} step {t}");
            obs = env.step(&expected).unwrap().obs;
            twin.step(&expected).unwrap();
        }
        assert!(
            motion.done(),
            "seed {seed}: the fold ends within the episode"
        );
        assert!(env.info().normalized_performance >= 0.7, "seed {seed}");
    }
}

#[test]
fn idle_cloth_scores_zero_and_random_does_not_fold() {
    let mut env = ClothFoldEnv::new(coarse()).unwrap();
    let mut zero = make_policy(PolicyKind::Zero, &PolicyConfig::default());
    let s = run_episode(&mut env, zero.as_mut(), 0, &mut ()).unwrap();
    assert!(s.final_normalized_performance.abs() < 0.02, "{s:?}");
    let mut random = make_policy(PolicyKind::Random, &PolicyConfig::default());
    let s = run_episode(&mut env, random.as_mut(), 0, &mut ()).unwrap();
    assert!(s.final_normalized_performance < 0.5, "{s:?}");
}

#[test]
fn same_seed_same_state_whatever_the_thread_count() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut env = ClothFoldEnv::new(EnvConfig::default()).unwrap();
            let mut policy = make_policy(PolicyKind::Random, &PolicyConfig::default());
            run_episode(&mut env, policy.as_mut(), 7, &mut ()).unwrap()
        })
    };
    let a = run(1);
    assert_eq!(a, run(1));
    assert_eq!(a, run(2));
}

#[test]
fn non_finite_actions_are_refused_with_a_clear_error() {
    let mut env = ClothFoldEnv::new(coarse()).unwrap();
    let mut action = [0.0f32; 8];
    action[6] = f32::NAN;
    let err = env.step(&action).unwrap_err();
    assert!(matches!(
        err,
        EnvError::NonFiniteAction {
            index: 6,
            picker: 1,
            ..
        }
    ));
    assert!(err.to_string().contains("dz"), "{err}");
    action[6] = f32::INFINITY;
    assert!(env.step(&action).is_err());
    // The refused steps did not count.
    assert_eq!(env.steps(), 0);
}

#[test]
fn out_of_range_actions_are_clipped() {
    let run = |scale: f32| {
        let mut env = ClothFoldEnv::new(coarse()).unwrap();
        for _ in 0..5 {
            env.step(&[scale, -scale, 0.5, scale, 0.0, scale, -scale, -scale])
                .unwrap();
        }
        env.sim().state_hash()
    };
    assert_eq!(run(1.0), run(7.5));
}

#[test]
fn pickers_move_by_the_mapped_displacement_and_stay_in_their_box() {
    let config = coarse();
    let mut env = ClothFoldEnv::new(config.clone()).unwrap();
    let start = env.sim().pickers()[0].pos;
    env.step(&[0.5, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0])
        .unwrap();
    let moved = env.sim().pickers()[0].pos - start;
    // 8 frames × 0.5 × 0.01 m.
    assert!((moved.x - 0.04).abs() < 1e-5, "{moved}");
    for _ in 0..60 {
        env.step(&[1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, -1.0])
            .unwrap();
    }
    let f = env.cloth_frame();
    let r = config.sim.picker.radius_m;
    for p in env.sim().pickers() {
        let rel = p.pos - f.a_edge_mid;
        assert!(rel.dot(f.x_axis).abs() <= 0.7 - r + 1e-4, "{}", p.pos);
        assert!(rel.dot(f.z_axis).abs() <= 0.4 - r + 1e-4, "{}", p.pos);
        assert!(
            p.pos.y <= 0.5 - r + 1e-4 && p.pos.y >= r - 1e-4,
            "{}",
            p.pos
        );
    }
}

#[test]
fn keypoint_observation_has_78_floats_or_18_with_corners() {
    let mut env = ClothFoldEnv::new(coarse()).unwrap();
    let (obs, info) = env.reset(3).unwrap();
    assert_eq!(obs.keypoints.len(), 78);
    assert_eq!(
        env.observation_space().keypoints().map(|k| k.dim()),
        Some(78)
    );
    assert_eq!(info.step, 0);
    assert_eq!(info.normalized_performance, 0.0);
    // The last six floats are the pickers' centres.
    let p0 = env.sim().pickers()[0].pos;
    assert_eq!(&obs.keypoints[72..75], &[p0.x, p0.y, p0.z]);
    let mut config = coarse();
    config.observation.keypoints = KeypointLayout::Corners;
    let mut env = ClothFoldEnv::new(config).unwrap();
    assert_eq!(env.reset(0).unwrap().0.keypoints.len(), 18);
}

#[test]
fn keypoints_measured_from_the_cloth_or_the_pickers_are_the_world_ones_shifted() {
    // The same episode (a rotated, resized variation, with the pickers moved) observed
    // with each origin.
    let observe = |origin: KeypointOrigin| {
        let mut config = coarse();
        config.variations.count = 3;
        config.observation.mode = ObservationMode::Keypoints;
        config.observation.keypoint_origin = origin;
        let mut env = ClothFoldEnv::new(config).unwrap();
        env.reset(2).unwrap();
        let action: Action = [0.5, -0.3, 0.2, 1.0, -0.4, -0.2, 0.6, 1.0];
        let mut obs = None;
        for _ in 0..6 {
            obs = Some(env.step(&action).unwrap().obs);
        }
        let space = env.observation_space().keypoints().map(|k| k.dim());
        (obs.unwrap().keypoints, space)
    };
    let (world, _) = observe(KeypointOrigin::World);
    let (cloth, _) = observe(KeypointOrigin::Cloth);
    let (pickers, dim) = observe(KeypointOrigin::Pickers);
    let at = |v: &[f32], i: usize| Vec3A::from_slice(&v[3 * i..3 * i + 3]);
    let k = 24;
    let points: Vec<Vec3A> = (0..k).map(|i| at(&world, i)).collect();
    let picker = [at(&world, k), at(&world, k + 1)];
    let mean = points.iter().fold(Vec3A::ZERO, |s, &p| s + p) / k as f32;
    let centre = Vec3A::new(mean.x, 0.0, mean.z);
    assert!(centre.length() > 1e-3, "the cloth is not at the origin");
    let near = |a: Vec3A, b: Vec3A| (a - b).abs().max_element() < 1e-5;
    assert_eq!(cloth.len(), 78);
    for (i, &p) in points.iter().chain(&picker).enumerate() {
        assert!(near(at(&cloth, i), p - centre), "cloth origin, value {i}");
    }
    assert_eq!(
        (pickers.len(), dim),
        (3 * (2 * k + 2), Some(3 * (2 * k + 2)))
    );
    for (j, &from) in picker.iter().enumerate() {
        for (i, &p) in points.iter().enumerate() {
            assert!(
                near(at(&pickers, j * k + i), p - from),
                "picker {j}, keypoint {i}"
            );
        }
        assert!(near(at(&pickers, 2 * k + j), from - centre), "picker {j}");
    }
    // Read back, each vector gives the same positions from the cloth's centre.
    let from_cloth = layout::keypoint_positions(&cloth, k, KeypointOrigin::Cloth).unwrap();
    let from_pickers = layout::keypoint_positions(&pickers, k, KeypointOrigin::Pickers).unwrap();
    for (i, (a, b)) in from_cloth.iter().zip(&from_pickers).enumerate() {
        assert!(near(*a, *b), "position {i}");
    }
    assert_eq!(from_pickers.len(), k + 2);
    assert!(layout::keypoint_positions(&cloth, k, KeypointOrigin::Pickers).is_none());
}

#[test]
fn observations_lie_in_the_declared_space_of_every_mode() {
    for mode in [
        ObservationMode::Keypoints,
        ObservationMode::Rgb,
        ObservationMode::Both,
    ] {
        let mut config = coarse();
        config.observation.mode = mode;
        config.render.width = 24;
        config.render.height = 16;
        let mut env = ClothFoldEnv::new(config).unwrap();
        let space = env.observation_space();
        assert_eq!(space.keypoints().is_some(), mode != ObservationMode::Rgb);
        assert_eq!(
            space.rgb().map(|r| r.shape()),
            (mode != ObservationMode::Keypoints).then_some([16, 24, 3])
        );
        let (obs, _) = env.reset(1).unwrap();
        assert!(space.contains(&obs), "{mode:?}: reset observation");
        let step = env
            .step(&[0.3, 0.2, -0.1, 1.0, -0.4, 0.5, 0.0, 1.0])
            .unwrap();
        assert!(space.contains(&step.obs), "{mode:?}: step observation");
    }
    let env = ClothFoldEnv::new(coarse()).unwrap();
    let actions = env.action_space();
    assert_eq!(actions.dim(), foldenv::ACTION_DIM);
    assert!(actions.contains(&[1.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0]));
    assert!(!actions.contains(&[1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
}

#[test]
fn pickers_start_above_the_a_edge_midpoint() {
    let env = ClothFoldEnv::new(coarse()).unwrap();
    let f = env.cloth_frame();
    let [p0, p1] = [env.sim().pickers()[0].pos, env.sim().pickers()[1].pos];
    let mid = (p0 + p1) * 0.5;
    assert!(
        (mid - (f.a_edge_mid + Vec3A::Y * 0.1)).length() < 1e-5,
        "{mid}"
    );
    assert!(((p1 - p0).length() - 0.2).abs() < 1e-5);
}

#[test]
fn episode_truncates_at_the_horizon_and_then_refuses_steps() {
    let mut config = coarse();
    config.horizon = 3;
    let mut env = ClothFoldEnv::new(config).unwrap();
    let a = [0.0; 8];
    assert!(!env.step(&a).unwrap().truncated);
    assert!(!env.step(&a).unwrap().truncated);
    assert!(env.step(&a).unwrap().truncated);
    assert!(matches!(env.step(&a), Err(EnvError::EpisodeOver { .. })));
    env.reset(0).unwrap();
    assert!(env.step(&a).is_ok());
}

#[test]
fn bad_configs_are_errors_not_panics() {
    let mut c = coarse();
    c.action_repeat = 0;
    assert!(ClothFoldEnv::new(c).is_err());
    let mut c = coarse();
    c.sim.cloth.mass_kg = f32::NAN;
    assert!(ClothFoldEnv::new(c).is_err());
    let mut c = coarse();
    c.variations.count = 3;
    c.variations.size_range_m = [0.5, 0.2];
    assert!(ClothFoldEnv::new(c).is_err());
    let mut c = coarse();
    c.pickers.box_half_extent_m = [0.01, 0.4];
    assert!(ClothFoldEnv::new(c).is_err());
}

/// Records the first non-finite value or out-of-scene particle of an episode.
#[derive(Default)]
struct SceneCheck {
    problem: Option<String>,
}

impl Recorder for SceneCheck {
    fn on_step(
        &mut self,
        env: &mut ClothFoldEnv,
        _a: &Action,
        step: &Step,
    ) -> Result<(), EnvError> {
        if self.problem.is_some() {
            return Ok(());
        }
        if step.obs.keypoints.iter().any(|v| !v.is_finite()) || !step.reward.is_finite() {
            self.problem = Some("non-finite observation or reward".into());
        }
        if step.info.non_finite_positions != 0 {
            let n = step.info.non_finite_positions;
            self.problem = Some(format!("{n} non-finite positions put back"));
            return Ok(());
        }
        // A particle can be carried anywhere in the picker box, and the rest of the cloth
        // hangs within the cloth's diagonal of it.
        let [sx, sz] = env.config().sim.cloth.size_m;
        let diag = (sx * sx + sz * sz).sqrt();
        let [hx, hz] = env.config().pickers.box_half_extent_m;
        let top = env.config().pickers.box_height_m[1] + diag;
        let mid = env.cloth_frame().a_edge_mid;
        for p in env.sim().positions() {
            let rel = *p - mid;
            let inside = p.is_finite()
                && p.y >= -1e-4
                && p.y <= top
                && rel.x.abs() <= hx + diag
                && rel.z.abs() <= hz + diag;
            if !inside {
                self.problem = Some(format!("particle at {p} left the scene"));
                break;
            }
        }
        Ok(())
    }
}

/// A thousand random-policy episodes on a coarse cloth: never a NaN, every particle inside
/// the scene (above the floor, within the pickers' reach plus the cloth's size).
#[test]
fn thousand_random_episodes_stay_finite_and_in_bounds() {
    let mut config = EnvConfig::default();
    config.sim.cloth.spacing_m = 0.075; // 9 × 6 particles
    config.horizon = 50; // 400 frames each: 400 000 frames in all
    config.observation.mode = ObservationMode::Keypoints;
    let bad: Vec<String> = (0..1000u64)
        .into_par_iter()
        .filter_map(|seed| {
            let mut env = ClothFoldEnv::new(config.clone()).unwrap();
            let mut policy = make_policy(PolicyKind::Random, &PolicyConfig::default());
            let mut check = SceneCheck::default();
            run_episode(&mut env, policy.as_mut(), seed, &mut check).unwrap();
            check.problem.map(|p| format!("seed {seed}: {p}"))
        })
        .collect();
    assert!(
        bad.is_empty(),
        "{} episodes went wrong, e.g. {}",
        bad.len(),
        bad[0]
    );
}

/// An absurd but accepted configuration (a gravity and speed limit near the f32 range)
/// blows the cloth up once the random policy lifts it: the env's info counts the
/// positions the simulator put back, and the episode's summary carries the count.
#[test]
fn a_blow_up_is_counted_in_the_info() {
    let mut config = coarse();
    config.horizon = 5;
    config.observation.mode = ObservationMode::Keypoints;
    config.sim.solver.gravity_mps2 = -3e38;
    config.sim.solver.max_speed_mps = 3e38;
    let mut env = ClothFoldEnv::new(config).unwrap();
    assert_eq!(env.info().non_finite_positions, 0, "nothing stepped yet");
    let mut policy = make_policy(PolicyKind::Random, &PolicyConfig::default());
    let s = run_episode(&mut env, policy.as_mut(), 1, &mut ()).unwrap();
    assert!(s.non_finite_positions > 0, "the blow-up went uncounted");
    assert_eq!(env.info().non_finite_positions, s.non_finite_positions);
    assert!(
        env.sim().positions().iter().all(|p| p.is_finite()),
        "put back"
    );
    assert_eq!(
        env.reset(1).unwrap().1.non_finite_positions,
        0,
        "counted since the reset"
    );
}

#[test]
fn pick_drag_grasps_far_more_often_than_random_and_repeats_for_a_seed() {
    let mut env = ClothFoldEnv::new(coarse()).unwrap();
    let grasped = |kind: PolicyKind, env: &mut ClothFoldEnv| -> (usize, usize, Vec<String>) {
        let mut policy = make_policy(kind, &PolicyConfig::default());
        let (mut grasps, mut steps, mut hashes) = (0, 0, Vec::new());
        for seed in 0..4 {
            let s = run_episode(env, policy.as_mut(), seed, &mut ()).unwrap();
            assert_eq!(s.non_finite_positions, 0, "{kind:?} seed {seed}");
            grasps += s.grasp_steps;
            steps += s.steps;
            hashes.push(s.state_hash);
        }
        (grasps, steps, hashes)
    };
    let (random, steps, _) = grasped(PolicyKind::Random, &mut env);
    let (pick_drag, _, hashes) = grasped(PolicyKind::PickDrag, &mut env);
    assert!(
        pick_drag >= 2 * random && pick_drag * 3 >= steps,
        "pick-drag holds on {pick_drag} of {steps} steps, random on {random}"
    );
    assert_eq!(hashes, grasped(PolicyKind::PickDrag, &mut env).2);
    assert_eq!(
        hashes
            .iter()
            .collect::<std::collections::HashSet<_>>()
            .len(),
        4
    );
}

#[test]
fn pick_drag_settings_out_of_range_are_refused_by_name() {
    let mut config = PolicyConfig::default();
    config.pick_drag.distance_range_m = [0.3, 0.1];
    let err = config.validate().unwrap_err();
    assert!(err.contains("policy.pick_drag.distance_range_m"), "{err}");
    config.pick_drag = Default::default();
    config.pick_drag.pace_range = [0.0, 1.0];
    assert!(config.validate().unwrap_err().contains("pace_range"));
    config.pick_drag = Default::default();
    config.pick_drag.together_probability = f32::NAN;
    assert!(
        config
            .validate()
            .unwrap_err()
            .contains("together_probability")
    );
}
