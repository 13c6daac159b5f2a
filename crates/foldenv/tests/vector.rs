//! The vector env against lone envs, autoreset, state snapshots and batch errors.

use foldenv::config::ObservationMode;
use foldenv::{
    ACTION_DIM, Action, Batch, ClothFoldEnv, EnvConfig, EnvError, EpisodeSeeds, VecEnv, VecEnvError,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A coarse cloth, short episodes, four variations, small images.
fn config() -> EnvConfig {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.04;
    c.horizon = 3;
    c.action_repeat = 2;
    c.variations.count = 4;
    c.render.width = 16;
    c.render.height = 12;
    c
}

fn random_actions(rng: &mut ChaCha8Rng, n: usize) -> Vec<Action> {
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
        .collect()
}

/// What one env gives at one call: keypoints, image, reward, truncated, reset, variation.
type Record = (Vec<f32>, Vec<u8>, f32, bool, bool, usize);

#[test]
fn each_env_of_a_vector_gives_what_a_lone_env_gives_across_autoresets() {
    let n = 3;
    let cfg = config();
    let mut vec = VecEnv::new(&cfg, n).unwrap();
    let k = vec.env(0).keypoint_len();
    let img = 16 * 12 * 3;
    let (mut kp, mut rgb) = (vec![0.0; n * k], vec![0u8; n * img]);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let steps = 8; // crosses two autoresets at horizon 3
    let all_actions: Vec<Vec<Action>> = (0..steps).map(|_| random_actions(&mut rng, n)).collect();

    let seeds = [Some(5), None, Some(11)];
    let mut got: Vec<Vec<Record>> = vec![Vec::new(); n];
    let record = |vec: &VecEnv, kp: &[f32], rgb: &[u8], got: &mut Vec<Vec<Record>>| {
        for (i, o) in vec.outcomes().iter().enumerate() {
            got[i].push((
                kp[i * k..(i + 1) * k].to_vec(),
                rgb[i * img..(i + 1) * img].to_vec(),
                o.reward,
                o.truncated,
                o.reset,
                o.info.variation,
            ));
        }
    };
    vec.reset(
        &seeds,
        Batch {
            keypoints: &mut kp,
            rgb: Some(&mut rgb),
        },
    )
    .unwrap();
    record(&vec, &kp, &rgb, &mut got);
    for actions in &all_actions {
        vec.step(
            actions,
            Batch {
                keypoints: &mut kp,
                rgb: Some(&mut rgb),
            },
        )
        .unwrap();
        record(&vec, &kp, &rgb, &mut got);
    }

    for i in 0..n {
        let mut env = ClothFoldEnv::new(cfg.clone()).unwrap();
        let mut stream = EpisodeSeeds::default();
        let mut want: Vec<Record> = Vec::new();
        let reset = |env: &mut ClothFoldEnv, seed: u64| -> Record {
            let (obs, info) = env.reset(seed).unwrap();
            (
                obs.keypoints,
                obs.rgb.unwrap(),
                0.0,
                false,
                true,
                info.variation,
            )
        };
        want.push(reset(&mut env, stream.for_reset(seeds[i])));
        for actions in &all_actions {
            let ended = want.last().is_some_and(|r| r.3);
            if ended {
                want.push(reset(&mut env, stream.next_seed()));
            } else {
                let s = env.step(&actions[i]).unwrap();
                assert!(!s.terminated, "ClothFold never terminates");
                let rgb = s.obs.rgb.unwrap();
                want.push((
                    s.obs.keypoints,
                    rgb,
                    s.reward,
                    s.truncated,
                    false,
                    s.info.variation,
                ));
            }
        }
        assert_eq!(got[i], want, "env {i}");
        let resets: Vec<usize> = (0..want.len()).filter(|&t| want[t].4).collect();
        assert_eq!(resets, [0, 4, 8], "env {i}: reset, 3 steps, autoreset, ...");
    }
    // Seeds 5, 0 (never seeded) and 11 pick variations 5 % 4, 0 and 11 % 4.
    let first: Vec<usize> = got.iter().map(|g| g[0].5).collect();
    assert_eq!(first, [1, 0, 3]);
}

#[test]
fn episode_seeds_restart_at_a_given_seed_and_differ_after() {
    let mut s = EpisodeSeeds::default();
    assert_eq!(s.for_reset(Some(9)), 9);
    let second = s.next_seed();
    assert_ne!(second, 9);
    assert_ne!(s.next_seed(), second);
    assert_eq!(
        s.for_reset(Some(9)),
        9,
        "a seeded reset restarts the stream"
    );
    assert_eq!(s.next_seed(), second);
    assert_eq!(EpisodeSeeds::default().for_reset(None), 0);
}

#[test]
fn a_bad_action_names_its_env_and_moves_none() {
    let cfg = config();
    let mut vec = VecEnv::new(&cfg, 2).unwrap();
    let k = vec.env(0).keypoint_len();
    let mut kp = vec![0.0; 2 * k];
    let mut rgb = vec![0u8; 2 * 16 * 12 * 3];
    vec.reset(
        &[Some(1), Some(2)],
        Batch {
            keypoints: &mut kp,
            rgb: Some(&mut rgb),
        },
    )
    .unwrap();
    let before: Vec<usize> = (0..2).map(|i| vec.env(i).steps()).collect();
    let mut actions = vec![[0.5; ACTION_DIM]; 2];
    actions[1][6] = f32::NAN;
    let err = vec
        .step(
            &actions,
            Batch {
                keypoints: &mut kp,
                rgb: Some(&mut rgb),
            },
        )
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.starts_with("env 1:") && msg.contains("component 6"),
        "{msg}"
    );
    assert!(matches!(
        err,
        VecEnvError::Env {
            index: 1,
            source: EnvError::NonFiniteAction { index: 6, .. }
        }
    ));
    let after: Vec<usize> = (0..2).map(|i| vec.env(i).steps()).collect();
    assert_eq!(before, after, "no env was stepped");

    let err = vec
        .step(
            &actions[..1],
            Batch {
                keypoints: &mut kp,
                rgb: Some(&mut rgb),
            },
        )
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("actions holds 1 values; 2 are needed"),
        "{err}"
    );
    let err = vec
        .step(
            &[[0.0; ACTION_DIM]; 2],
            Batch {
                keypoints: &mut kp[..k],
                rgb: Some(&mut rgb),
            },
        )
        .unwrap_err();
    assert!(err.to_string().contains("keypoint batch"), "{err}");
    assert!(matches!(VecEnv::new(&cfg, 0), Err(VecEnvError::Empty)));
}

#[test]
fn keypoint_mode_needs_no_image_buffer() {
    let mut cfg = config();
    cfg.observation.mode = ObservationMode::Keypoints;
    let mut vec = VecEnv::new(&cfg, 2).unwrap();
    let k = vec.env(0).keypoint_len();
    let mut kp = vec![0.0; 2 * k];
    vec.reset(
        &[None, None],
        Batch {
            keypoints: &mut kp,
            rgb: None,
        },
    )
    .unwrap();
    vec.step(
        &[[0.1; ACTION_DIM]; 2],
        Batch {
            keypoints: &mut kp,
            rgb: None,
        },
    )
    .unwrap();
    assert_eq!(
        &kp[..k],
        &kp[k..],
        "two unseeded envs given one action agree"
    );
    assert_eq!(kp[..k], vec.env(0).keypoint_vector()[..]);
}

#[test]
fn capping_the_physics_threads_changes_no_result() {
    // A cloth large enough that a frame would use two threads.
    let mut cfg = config();
    cfg.sim.cloth.spacing_m = 0.0125;
    cfg.observation.mode = ObservationMode::Keypoints;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let actions: Vec<Vec<Action>> = (0..3).map(|_| random_actions(&mut rng, 2)).collect();
    let run = |cap: usize| {
        let mut vec = VecEnv::new(&cfg, 2).unwrap();
        vec.set_sim_threads(cap);
        let mut kp = vec![0.0; 2 * vec.env(0).keypoint_len()];
        vec.reset(
            &[Some(0), Some(1)],
            Batch {
                keypoints: &mut kp,
                rgb: None,
            },
        )
        .unwrap();
        for a in &actions {
            vec.step(
                a,
                Batch {
                    keypoints: &mut kp,
                    rgb: None,
                },
            )
            .unwrap();
        }
        kp
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let (free, capped) = pool.install(|| (run(0), run(1)));
    assert_eq!(free, capped);
}

#[test]
fn a_restored_state_continues_bit_for_bit() {
    let cfg = config();
    let mut env = ClothFoldEnv::new(cfg.clone()).unwrap();
    env.reset(3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let actions = random_actions(&mut rng, 3);
    env.step(&actions[0]).unwrap();
    let state = env.state();
    assert_eq!(state.steps(), 1);
    let first: Vec<_> = actions[1..].iter().map(|a| env.step(a).unwrap()).collect();

    // Into the same env, and into another env of the same configuration.
    let mut other = ClothFoldEnv::new(cfg.clone()).unwrap();
    for target in [&mut env, &mut other] {
        target.restore(&state).unwrap();
        assert_eq!(target.steps(), 1);
        let again: Vec<_> = actions[1..]
            .iter()
            .map(|a| target.step(a).unwrap())
            .collect();
        assert_eq!(again, first);
    }

    let mut foreign_cfg = cfg;
    foreign_cfg.horizon = 9;
    let mut foreign = ClothFoldEnv::new(foreign_cfg).unwrap();
    assert!(matches!(
        foreign.restore(&state),
        Err(EnvError::ForeignState)
    ));
}

#[test]
fn step_into_writes_what_step_returns() {
    let cfg = config();
    let mut a = ClothFoldEnv::new(cfg.clone()).unwrap();
    let mut b = ClothFoldEnv::new(cfg).unwrap();
    let action = [0.3, -0.2, 0.4, 1.0, -0.5, 0.1, 0.2, -1.0];
    let s = a.step(&action).unwrap();
    let mut kp = vec![0.0; b.keypoint_len()];
    let mut rgb = vec![0u8; 16 * 12 * 3];
    let t = b.step_into(&action, &mut kp, Some(&mut rgb)).unwrap();
    assert_eq!(kp, s.obs.keypoints);
    assert_eq!(Some(rgb), s.obs.rgb);
    assert_eq!(
        (t.reward, t.truncated, t.info),
        (s.reward, s.truncated, s.info)
    );
    let err = b.step_into(&action, &mut kp[1..], None).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::BufferSize {
                what: "keypoints",
                ..
            }
        ),
        "{err}"
    );
}
