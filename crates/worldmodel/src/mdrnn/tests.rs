//! Tests of M: the loss, learning, clipping, the residual flag, the step cell against the
//! training forward, checkpoints and resume.

use super::train::clip_grad_norm;
use super::*;
use crate::data::{SequenceEpisode, to_vec};
use burn::optim::GradientsParams;
use burn::tensor::TensorData;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn t2(v: Vec<f32>, s: [usize; 2]) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, s), &Device::flex())
}
fn t3(v: Vec<f32>, s: [usize; 3]) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, s), &Device::flex())
}

#[test]
fn gmm_nll_matches_hand_computed_single_gaussian() {
    // z = 1.5, mu = 0.5, sigma = 2: NLL = ln(2π)/2 + ln 2 + 1/(2·4).
    let expected = 0.5 * (2.0 * std::f64::consts::PI).ln() + 2f64.ln() + 0.125;
    let nll = gmm_nll(
        t2(vec![1.5], [1, 1]),
        t3(vec![0.5], [1, 1, 1]),
        t3(vec![2f32.ln()], [1, 1, 1]),
        t2(vec![0.0], [1, 1]),
    );
    let v = nll.into_scalar::<f32>() as f64;
    assert!((v - expected).abs() < 1e-5, "{v} vs {expected}");
}

#[test]
fn gmm_nll_matches_host_mixture_for_two_components() {
    let mix = Mixture {
        means: vec![0.0, 1.0, -1.0, 2.0],
        log_sigmas: vec![0.1, -0.3, 0.5, 0.0],
        log_pi: vec![0.3f32.ln(), 0.7f32.ln()],
        reward: 0.0,
        done_logit: 0.0,
    };
    let z = [0.4f32, 1.3];
    // Direct sum of the two weighted Gaussian densities.
    let dens = |c: usize| -> f64 {
        (0..2)
            .map(|d| {
                let s = (mix.log_sigmas[c * 2 + d] as f64).exp();
                let u = (z[d] as f64 - mix.means[c * 2 + d] as f64) / s;
                (-0.5 * u * u).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
            })
            .product()
    };
    let expected = -(0.3 * dens(0) + 0.7 * dens(1)).ln();
    assert!((mix.nll(&z) as f64 - expected).abs() < 1e-5);
    let nll = gmm_nll(
        t2(z.to_vec(), [1, 2]),
        t3(mix.means.clone(), [1, 2, 2]),
        t3(mix.log_sigmas.clone(), [1, 2, 2]),
        t2(mix.log_pi.clone(), [1, 2]),
    );
    assert!((nll.into_scalar::<f32>() as f64 - expected).abs() < 1e-5);
}

#[test]
fn gmm_nll_is_finite_for_extreme_values() {
    let logits = t2(vec![1e4, -1e4, 3e4, -3e4], [2, 2]);
    let log_pi = log_softmax(logits, 1);
    let mus = t3(vec![1e6, -1e6, 0.0, 5e5, 1e6, -1e6, 0.0, 5e5], [2, 2, 2]);
    let log_sigmas = t3(
        vec![-1e3, 1e3, -80.0, 80.0, 1e3, -1e3, 80.0, -80.0],
        [2, 2, 2],
    );
    let target = t2(vec![-1e6, 1e6, 3.0, -3.0], [2, 2]);
    let v = gmm_nll(target, mus, log_sigmas, log_pi).into_scalar::<f32>();
    assert!(v.is_finite(), "{v}");
    let mix = Mixture {
        means: vec![1e6, -1e6, 0.0, 5e5],
        log_sigmas: vec![-1e3, 1e3, -80.0, 80.0],
        log_pi: vec![0.0, -2e4],
        reward: 0.0,
        done_logit: 0.0,
    };
    assert!(mix.nll(&[-1e6, 1e6]).is_finite());
}

/// z_{t+1} = 0.8·z_t + A·a_t + small noise, with random actions (the decay keeps the state
/// bounded, so held-out episodes stay in the training range).
fn linear_system(episodes: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
    let system = DrivenSystem {
        decay: 0.8,
        gain: 1.0,
        start: 1.0,
        matrix: 0.3,
        matrix_seed: 99,
        reward: 0.5,
        terminal: true,
    };
    system.episodes(episodes, steps, l, seed)
}

/// z_{t+1} = decay·z_t + gain·M·a_t + 0.01·noise with uniform random actions in [-1, 1],
/// M uniform in ±`matrix` (from `matrix_seed`), starts uniform in ±`start`; every step
/// rewarded `reward`, the last one done if `terminal`.
struct DrivenSystem {
    decay: f32,
    gain: f32,
    start: f32,
    matrix: f32,
    matrix_seed: u64,
    reward: f32,
    terminal: bool,
}

impl DrivenSystem {
    fn episodes(&self, episodes: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut mrng = ChaCha8Rng::seed_from_u64(self.matrix_seed);
        let m = self.matrix;
        let m_mat: Vec<f32> = (0..l * 8).map(|_| mrng.random_range(-m..m)).collect();
        (0..episodes)
            .map(|_| {
                let start = self.start;
                let mut states: Vec<f32> =
                    (0..l).map(|_| rng.random_range(-start..start)).collect();
                let mut actions = Vec::new();
                for t in 0..steps {
                    let a: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..1.0)).collect();
                    for d in 0..l {
                        let drive: f32 = (0..8).map(|j| m_mat[d * 8 + j] * a[j]).sum();
                        let noise: f32 = StandardNormal.sample(&mut rng);
                        states.push(
                            self.decay * states[t * l + d] + self.gain * drive + 0.01 * noise,
                        );
                    }
                    actions.extend(a);
                }
                let last = |t: usize| self.terminal && t + 1 == steps;
                SequenceEpisode {
                    states,
                    actions,
                    rewards: vec![self.reward; steps],
                    dones: (0..steps).map(|t| f32::from(u8::from(last(t)))).collect(),
                }
            })
            .collect()
    }
}

fn small_config(l: usize) -> MdrnnConfig {
    MdrnnConfig {
        latent_dim: l,
        hidden_dim: 32,
        gaussians: 3,
        seq_len: 16,
        window_stride: 4,
        learning_rate: 3e-3,
        max_epochs: 6,
        seed: 3,
        ..MdrnnConfig::default()
    }
}

#[test]
fn learns_a_linear_system_far_below_the_baseline() {
    let l = 4;
    let train = linear_system(64, 32, l, 1);
    let test = linear_system(16, 32, l, 2);
    let mut seen = 0;
    let cfg = MdrnnConfig {
        max_epochs: 15,
        hidden_dim: 64,
        ..small_config(l)
    };
    let (_, m) = train_mdrnn(
        &cfg,
        &train,
        &test,
        &Device::flex(),
        &mut |_| seen += 1,
        None,
    )
    .unwrap();
    assert_eq!(seen, m.epochs);
    assert!(m.baseline_nll.is_finite() && m.test_nll.is_finite());
    assert!(
        m.test_nll < m.baseline_nll - 1.0,
        "test {} vs baseline {}",
        m.test_nll,
        m.baseline_nll
    );
    assert!(m.train_loss_history.last().unwrap() < &m.train_loss_history[0]);
    assert!(
        m.test_mean_sq_error < 0.5 * m.baseline_sq_error,
        "mean prediction {} vs persistence {}",
        m.test_mean_sq_error,
        m.baseline_sq_error
    );
}

/// A random walk driven by the actions, `z_{t+1} = z_t + 0.1·B·a_t + 0.01·noise`, from
/// starts spread over [-3, 3]: the state wanders far in units of one step, as keypoints
/// do, and "next = this" is a strong baseline (its delta variance is the drive's).
fn random_walk(episodes: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
    let system = DrivenSystem {
        decay: 1.0,
        gain: 0.1,
        start: 3.0,
        matrix: 1.0,
        matrix_seed: 98,
        reward: 0.0,
        terminal: false,
    };
    system.episodes(episodes, steps, l, seed)
}

#[test]
fn residual_model_beats_persistence_on_a_random_walk() {
    let l = 6;
    let train = random_walk(64, 32, l, 1);
    let test = random_walk(16, 32, l, 2);
    let fit = |residual: bool| {
        let cfg = MdrnnConfig {
            max_epochs: 8,
            hidden_dim: 64,
            residual,
            ..small_config(l)
        };
        train_mdrnn(&cfg, &train, &test, &Device::flex(), &mut |_| {}, None).unwrap()
    };
    let (model, residual) = fit(true);
    // Open loop, M beats "nothing moves" one step ahead and still five steps ahead, and
    // its error grows with the distance.
    let errors = model
        .to_cell(8)
        .unwrap()
        .open_loop_errors(&test, &[1, 5], 4)
        .unwrap();
    let [one, five] = [errors[0], errors[1]];
    assert_eq!((one.k, five.k), (1, 5));
    assert_eq!(one.windows, 16 * 8);
    assert_eq!(five.windows, 16 * 7);
    assert!(one.mse < 0.5 * one.copy_mse, "{one:?}");
    assert!(five.mse < five.copy_mse, "{five:?}");
    assert!(five.mse > one.mse, "{one:?} {five:?}");
    assert!(
        residual.test_nll < residual.baseline_nll - 1.0,
        "residual: test {} vs baseline {}",
        residual.test_nll,
        residual.baseline_nll
    );
    assert!(
        residual.test_mean_sq_error < 0.5 * residual.baseline_sq_error,
        "mean prediction {} vs persistence {}",
        residual.test_mean_sq_error,
        residual.baseline_sq_error
    );
    // Predicting absolute states with the same budget does not get there: copying a
    // state spread over [-3, 3] to within a step's change is the hard part.
    let (_, absolute) = fit(false);
    assert!(
        absolute.test_nll > residual.test_nll + 1.0,
        "absolute {} vs residual {}",
        absolute.test_nll,
        residual.test_nll
    );
}

#[test]
fn gradient_clipping_caps_the_global_norm_and_keeps_directions() {
    let device = Device::flex().autodiff();
    let arch = MdrnnConfig {
        latent_dim: 3,
        hidden_dim: 8,
        ..MdrnnConfig::default()
    }
    .arch();
    let model = Mdrnn::new(arch, 2, &device);
    let ep = &linear_system(1, 6, 3, 4)[0];
    let grads_of = |scale: f32| {
        let states: Vec<f32> = ep.states[..18].iter().map(|v| v * scale).collect();
        let out = model.forward(
            Tensor::from_data(TensorData::new(states, [1, 6, 3]), &device),
            Tensor::from_data(TensorData::new(ep.actions.clone(), [1, 6, 8]), &device),
            arch,
        );
        let loss = out.mus.square().sum() + out.log_sigmas.exp().sum();
        GradientsParams::from_grads(loss.backward(), &model)
    };
    let flat = |g: &GradientsParams| -> Vec<f32> {
        let mut v = to_vec(g.get::<2>(model.lstm.w_ih.id).unwrap()).unwrap();
        v.extend(to_vec(g.get::<1>(model.lstm.bias.id).unwrap()).unwrap());
        v
    };
    let norm = |g: &GradientsParams| {
        let mut sq = 0f64;
        let mut add = |v: Vec<f32>| sq += v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>();
        add(to_vec(g.get::<2>(model.lstm.w_ih.id).unwrap()).unwrap());
        add(to_vec(g.get::<2>(model.lstm.w_hh.id).unwrap()).unwrap());
        add(to_vec(g.get::<1>(model.lstm.bias.id).unwrap()).unwrap());
        add(to_vec(g.get::<2>(model.head.weight.id).unwrap()).unwrap());
        add(to_vec(g.get::<1>(model.head.bias.as_ref().unwrap().id).unwrap()).unwrap());
        sq.sqrt()
    };
    let mut g = grads_of(50.0);
    let before = (norm(&g), flat(&g));
    assert!(before.0 > 2.0, "{}", before.0);
    clip_grad_norm(&model, &mut g, 2.0).unwrap();
    assert!((norm(&g) - 2.0).abs() < 1e-3, "{}", norm(&g));
    let ratio = 2.0 / before.0 as f32;
    for (a, b) in flat(&g).iter().zip(&before.1) {
        assert!(
            (a - b * ratio).abs() <= 1e-5 * b.abs().max(1e-3),
            "{a} vs {b}·{ratio}"
        );
    }
    // Below the cap nothing changes.
    let mut g = grads_of(50.0);
    clip_grad_norm(&model, &mut g, before.0 * 2.0).unwrap();
    assert_eq!(flat(&g), before.1);
}

#[test]
fn residual_flag_is_in_the_checkpoint_arch_and_old_sidecars_read_as_absolute() {
    let config = MdrnnConfig::default();
    assert!(config.residual);
    let new = serde_json::to_value(config.arch()).unwrap();
    assert_eq!(new["residual"], serde_json::Value::Bool(true));
    // A sidecar written before the flag existed: absolute means, same JSON as today's
    // absolute arch, so old checkpoints load as what they are and not as residual ones.
    let old = serde_json::json!({
        "latent_dim": 32, "action_dim": 8, "hidden_dim": 256, "gaussians": 5
    });
    let read: MdrnnArch = serde_json::from_value(old.clone()).unwrap();
    assert!(!read.residual);
    let absolute = MdrnnArch {
        residual: false,
        ..config.arch()
    };
    assert_eq!(serde_json::to_value(absolute).unwrap(), old);
    assert_ne!(new, old);
    // A residual checkpoint does not load as an absolute one.
    let device = Device::flex();
    let dir = crate::fresh_test_dir("wm-mdrnn-residual");
    let small = MdrnnConfig {
        latent_dim: 4,
        hidden_dim: 8,
        ..MdrnnConfig::default()
    };
    save_mdrnn(
        &Mdrnn::new(small.arch(), 1, &device),
        &small,
        &dir,
        "m",
        None,
    )
    .unwrap();
    let as_absolute = MdrnnArch {
        residual: false,
        ..small.arch()
    };
    assert!(load_mdrnn(&dir, "m", as_absolute, &device).is_err());
    let (m, _) = load_mdrnn(&dir, "m", small.arch(), &device).unwrap();
    assert!(m.arch(8).residual && m.to_cell(8).unwrap().arch().residual);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cell_matches_the_training_forward() {
    for residual in [false, true] {
        cell_matches_the_training_forward_for(residual);
    }
    // Same weights: the residual model's means are the absolute model's plus the state.
    let arch = |residual| MdrnnArch {
        latent_dim: 2,
        action_dim: 8,
        hidden_dim: 4,
        gaussians: 2,
        residual,
    };
    let z = [0.7f32, -1.9];
    let step = |r| {
        let cell = MdrnnCell::untrained(arch(r), 5).unwrap();
        cell.step(&z, &[0.1; 8], &cell.initial_state(1)).unwrap().0[0].clone()
    };
    let (abs, res) = (step(false), step(true));
    assert_eq!(abs.log_pi, res.log_pi);
    for (i, (a, r)) in abs.means.iter().zip(&res.means).enumerate() {
        assert!((a + z[i % 2] - r).abs() < 1e-6, "mean {i}: {a} + z vs {r}");
    }
}

fn cell_matches_the_training_forward_for(residual: bool) {
    let arch = MdrnnArch {
        latent_dim: 5,
        action_dim: 8,
        hidden_dim: 16,
        gaussians: 3,
        residual,
    };
    let device = Device::flex();
    let model = Mdrnn::new(arch, 7, &device);
    let ep = &linear_system(1, 6, 5, 4)[0];
    let out = model.forward(
        t3(ep.states[..6 * 5].to_vec(), [1, 6, 5]),
        t3(ep.actions.clone(), [1, 6, 8]),
        arch,
    );
    let mus = to_vec(out.mus).unwrap();
    let log_pi = to_vec(out.log_pi).unwrap();
    let reward = to_vec(out.reward).unwrap();
    let cell = model.to_cell(8).unwrap();
    assert_eq!(cell, MdrnnCell::untrained(arch, 7).unwrap());
    let mut state = cell.initial_state(1);
    for t in 0..6 {
        let (mix, next) = cell
            .step(
                &ep.states[t * 5..(t + 1) * 5],
                &ep.actions[t * 8..(t + 1) * 8],
                &state,
            )
            .unwrap();
        state = next;
        for (a, b) in mix[0].means.iter().zip(&mus[t * 15..(t + 1) * 15]) {
            assert!((a - b).abs() < 1e-4, "step {t}: {a} vs {b}");
        }
        for (a, b) in mix[0].log_pi.iter().zip(&log_pi[t * 3..(t + 1) * 3]) {
            assert!((a - b).abs() < 1e-4);
        }
        assert!((mix[0].reward - reward[t]).abs() < 1e-4);
    }
    assert!(cell.step(&[0.0; 4], &[0.0; 8], &state).is_err());
}

/// A residual M of 3-dim states, 8 hidden units and 2 Gaussians.
fn small_arch() -> MdrnnArch {
    MdrnnArch {
        latent_dim: 3,
        action_dim: 8,
        hidden_dim: 8,
        gaussians: 2,
        residual: true,
    }
}

#[test]
fn open_loop_errors_follow_the_model_step_by_step() {
    let cell = MdrnnCell::untrained(small_arch(), 3).unwrap();
    let ep = &random_walk(1, 6, 3, 4)[0];
    let errors = cell
        .open_loop_errors(std::slice::from_ref(ep), &[2, 9], 2)
        .unwrap();
    // k = 2 from the starts 0, 2, 4, by hand: read the real episode up to the start, then
    // feed back the most likely means for two steps.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (mut mse, mut copy, mut reward) = (0.0f64, 0.0f64, 0.0f64);
    for t in [0usize, 2, 4] {
        let mut state = cell.initial_state(1);
        for u in 0..t {
            state = cell
                .step(
                    &ep.states[u * 3..u * 3 + 3],
                    &ep.actions[u * 8..u * 8 + 8],
                    &state,
                )
                .unwrap()
                .1;
        }
        let mut z = ep.states[t * 3..t * 3 + 3].to_vec();
        let mut r = 0.0;
        for j in 0..2 {
            let (mix, next) = cell
                .step(&z, &ep.actions[(t + j) * 8..(t + j + 1) * 8], &state)
                .unwrap();
            z = sample_next(&mix[0], 0.0, &mut rng);
            r = mix[0].reward;
            state = next;
        }
        let real = &ep.states[(t + 2) * 3..(t + 3) * 3];
        let sq = |p: &[f32]| {
            p.iter()
                .zip(real)
                .map(|(a, b)| f64::from(a - b).powi(2))
                .sum::<f64>()
                / 3.0
        };
        mse += sq(&z);
        copy += sq(&ep.states[t * 3..t * 3 + 3]);
        reward += f64::from((r - ep.rewards[t + 1]).abs());
    }
    let e = errors[0];
    assert_eq!((e.k, e.windows), (2, 3));
    assert!(
        (e.mse - mse / 3.0).abs() < 1e-9,
        "{e:?} against {}",
        mse / 3.0
    );
    assert!((e.copy_mse - copy / 3.0).abs() < 1e-9);
    assert!((e.reward_mae - reward / 3.0).abs() < 1e-9);
    // Nine steps ahead is beyond the 6-step episode: no windows, no number.
    assert_eq!(errors[1].windows, 0);
    assert!(errors[1].mse.is_nan());
}

#[test]
fn batched_steps_equal_single_steps_and_sampling_follows_tau() {
    let cell = MdrnnCell::untrained(small_arch(), 1).unwrap();
    let z = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5];
    let a: Vec<f32> = (0..16).map(|i| (i as f32 * 0.37).sin()).collect();
    let (mix2, st2) = cell.step(&z, &a, &cell.initial_state(2)).unwrap();
    let (mix1, st1) = cell.step(&z[3..], &a[8..], &cell.initial_state(1)).unwrap();
    assert_eq!(mix2[1], mix1[0]);
    // Split over two threads, the batch gives the same bits.
    let split = crate::in_pool(2, || cell.step_par(&z, &a, &cell.initial_state(2)).unwrap());
    assert_eq!(split, (mix2.clone(), st2.clone()));
    assert_eq!(st2.h[8..], st1.h[..]);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mean_comp = (0..2)
        .max_by(|&x, &y| mix1[0].log_pi[x].total_cmp(&mix1[0].log_pi[y]))
        .unwrap();
    assert_eq!(
        sample_next(&mix1[0], 0.0, &mut rng),
        mix1[0].means[mean_comp * 3..mean_comp * 3 + 3].to_vec()
    );
    let s1 = sample_next(&mix1[0], 1.0, &mut ChaCha8Rng::seed_from_u64(5));
    assert_eq!(
        s1,
        sample_next(&mix1[0], 1.0, &mut ChaCha8Rng::seed_from_u64(5))
    );
    assert!(s1.iter().all(|v| v.is_finite()));
}

#[test]
fn checkpoint_round_trip_and_wrong_model_errors() {
    let device = Device::flex();
    let dir = crate::fresh_test_dir("wm-mdrnn-ckpt");
    let config = MdrnnConfig {
        latent_dim: 6,
        hidden_dim: 16,
        ..MdrnnConfig::default()
    };
    let model = Mdrnn::new(config.arch(), 4, &device);
    save_mdrnn(&model, &config, &dir, "m", None).unwrap();
    let (loaded, _) = load_mdrnn(&dir, "m", config.arch(), &device).unwrap();
    assert_eq!(loaded.to_cell(8).unwrap(), model.to_cell(8).unwrap());
    // Another hidden size is refused, naming the mismatch.
    let other = MdrnnArch {
        hidden_dim: 32,
        ..config.arch()
    };
    let err = load_mdrnn(&dir, "m", other, &device)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("m.safetensors") && err.contains("hidden_dim"),
        "{err}"
    );
    // An MDN-RNN file is not a VAE.
    let err = crate::vae::load_vae(&dir, "m", None, &device)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("m.safetensors")
            && err.contains(ARCHITECTURE)
            && err.contains(crate::vae::ARCHITECTURE),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn training_is_deterministic_and_resumes() {
    let l = 3;
    let (train, test) = linear_train_test(l);
    let cfg = MdrnnConfig {
        max_epochs: 3,
        ..small_config(l)
    };
    let device = Device::flex();
    let run = |threads: usize, cfg: &MdrnnConfig, dir: Option<&Path>| {
        crate::in_pool(threads, || {
            train_mdrnn(cfg, &train, &test, &device, &mut |_| {}, dir)
                .unwrap()
                .1
        })
    };
    let a = run(2, &cfg, None);
    let b = run(2, &cfg, None);
    let c = run(1, &cfg, None);
    assert_eq!(a.train_loss_history, b.train_loss_history);
    assert_eq!(a.train_loss_history, c.train_loss_history, "1 vs 2 threads");
    let dir = crate::fresh_test_dir("wm-mdrnn-resume");
    run(
        2,
        &MdrnnConfig {
            max_epochs: 2,
            ..cfg.clone()
        },
        Some(&dir),
    );
    let r = run(
        2,
        &MdrnnConfig {
            resume: true,
            ..cfg.clone()
        },
        Some(&dir),
    );
    assert_eq!(r.resumed_from_epoch, 2);
    // The epoch after the resume matches the uninterrupted run to the bit (the earlier ones
    // are read back from the JSON sidecar, whose float parsing may be one ulp off).
    assert_eq!(r.train_loss_history[2], a.train_loss_history[2]);
    assert_eq!(r.test_loss_history[2], a.test_loss_history[2]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn rejects_bad_episodes() {
    let mut eps = linear_system(2, 20, 3, 1);
    eps[0].states[5] = f32::NAN;
    let r = train_mdrnn(
        &small_config(3),
        &eps,
        &eps,
        &Device::flex(),
        &mut |_| {},
        None,
    );
    assert!(matches!(r, Err(WmError::Data(_))));
    let short = linear_system(2, 5, 3, 1);
    assert!(
        train_mdrnn(
            &small_config(3),
            &short,
            &short,
            &Device::flex(),
            &mut |_| {},
            None
        )
        .is_err()
    );
}

#[test]
fn plateau_and_early_stopping_follow_the_held_out_loss() {
    let l = 3;
    let (train, test) = linear_train_test(l);
    // A rate too high to settle, so the held-out loss stalls, the rate falls and the run stops.
    let cfg = MdrnnConfig {
        learning_rate: 0.05,
        max_epochs: 40,
        plateau_patience: 1,
        early_stop_patience: 3,
        grad_clip_norm: 0.0,
        ..small_config(l)
    };
    let mut seen = Vec::new();
    let (_, m) = train_mdrnn(
        &cfg,
        &train,
        &test,
        &Device::flex(),
        &mut |p| seen.push(p.clone()),
        None,
    )
    .unwrap();
    // ReduceLROnPlateau (mode min, threshold 0) and early stopping, replayed by hand over the
    // held-out losses the run reported.
    let (mut best, mut best_epoch, mut since_best, mut stalled) = (f64::INFINITY, 0, 0, 0);
    let mut lr = cfg.learning_rate;
    for (i, p) in seen.iter().enumerate() {
        assert_eq!(p.epoch, i + 1);
        assert_eq!(p.learning_rate, lr, "rate used in epoch {}", p.epoch);
        if p.test_loss < best {
            (best, best_epoch, since_best, stalled) = (p.test_loss, p.epoch, 0, 0);
        } else {
            since_best += 1;
            stalled += 1;
            if stalled > cfg.plateau_patience {
                lr *= cfg.lr_decay_factor;
                stalled = 0;
            }
        }
        assert!(since_best < cfg.early_stop_patience || i + 1 == seen.len());
    }
    assert!(seen.len() < cfg.max_epochs, "never stopped early");
    assert_eq!(since_best, cfg.early_stop_patience);
    assert!(lr < cfg.learning_rate, "the rate never fell");
    assert_eq!(
        (m.epochs, m.best_epoch, m.test_loss),
        (seen.len(), best_epoch, best)
    );
    assert_eq!(m.test_loss_history.len(), seen.len());
}

/// Six training and two held-out episodes of 20 steps of the linear system with `l`-dim
/// states.
fn linear_train_test(l: usize) -> (Vec<SequenceEpisode>, Vec<SequenceEpisode>) {
    (linear_system(6, 20, l, 1), linear_system(2, 20, l, 2))
}

/// A batch of `b` random windows of `t` steps, with rewards, and dones of both values.
fn random_batch(b: usize, t: usize, cfg: &MdrnnConfig, seed: u64) -> super::train::Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut normal = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect::<Vec<f32>>()
    };
    let episodes: Vec<SequenceEpisode> = (0..b)
        .map(|e| SequenceEpisode {
            states: normal((t + 1) * cfg.latent_dim),
            actions: normal(t * cfg.action_dim),
            rewards: normal(t),
            dones: (0..t).map(|s| ((s + e) % 3 == 0) as u8 as f32).collect(),
        })
        .collect();
    let wins: Vec<_> = (0..b).map(|e| (e, 0)).collect();
    super::train::assemble(&episodes, &wins, cfg)
}

/// The fused host step's loss and gradients on `batch`, with the reward and done terms
/// weighted `reward` and `done`.
fn fused_step(
    weights: &super::train_step::HostWeights,
    batch: &super::train::Batch,
    cfg: &MdrnnConfig,
    reward: f64,
    done: f64,
) -> (super::train_step::HostLoss, super::train_step::HostWeights) {
    let mut grads = super::train_step::HostWeights::zeros(cfg.arch());
    let loss = super::train_step::loss_and_grads(
        weights,
        cfg.arch(),
        &batch.as_ref(cfg.seq_len),
        super::train_step::LossWeights { reward, done },
        Some(&mut grads),
    );
    (loss, grads)
}

/// The fused host step's loss and gradients against burn's autodiff of the same loss.
fn fused_matches_autodiff_for(residual: bool) {
    let cfg = MdrnnConfig {
        latent_dim: 4,
        action_dim: 3,
        hidden_dim: 8,
        gaussians: 3,
        seq_len: 5,
        reward_weight: 0.7,
        done_weight: 1.3,
        residual,
        ..MdrnnConfig::default()
    };
    let arch = cfg.arch();
    let ad = Device::flex().autodiff();
    let model = Mdrnn::new(arch, 11, &ad);
    let batch = random_batch(3, cfg.seq_len, &cfg, 2);
    let burn_loss = super::train::batch_loss(&model, &batch, &cfg, &ad, true);
    let expected = [
        to_vec(burn_loss.total.clone()).unwrap()[0],
        to_vec(burn_loss.nll.clone()).unwrap()[0],
        to_vec(burn_loss.reward_mse.clone()).unwrap()[0],
        to_vec(burn_loss.mean_sq_error.clone().unwrap()).unwrap()[0],
    ];
    let burn_grads = GradientsParams::from_grads(burn_loss.total.backward(), &model);

    let weights = model.host_weights().unwrap();
    let (loss, grads) = fused_step(&weights, &batch, &cfg, cfg.reward_weight, cfg.done_weight);
    let got = [loss.total, loss.nll, loss.reward_mse, loss.mean_sq_error];
    for (what, (e, g)) in ["total", "nll", "reward mse", "mean sq. error"]
        .iter()
        .zip(expected.iter().zip(got))
    {
        assert!(
            (*e as f64 - g).abs() <= 1e-5 * (1.0 + g.abs()),
            "{what}: burn {e} vs fused {g}"
        );
    }
    // Host gradients registered as burn gradients, read back per parameter.
    let ours = model.gradients_of(grads, &Device::flex());
    let by_param = |g: &GradientsParams| -> Vec<Vec<f32>> {
        let ids = [model.lstm.w_ih.id, model.lstm.w_hh.id, model.head.weight.id];
        let mut out: Vec<Vec<f32>> = ids
            .iter()
            .map(|id| to_vec(g.get::<2>(*id).expect("gradient")).unwrap())
            .collect();
        out.push(to_vec(g.get::<1>(model.lstm.bias.id).unwrap()).unwrap());
        let head_b = model.head.bias.as_ref().unwrap().id;
        out.push(to_vec(g.get::<1>(head_b).unwrap()).unwrap());
        out
    };
    let names = ["w_ih", "w_hh", "head_w", "bias", "head_b"];
    for ((name, e), g) in names.iter().zip(by_param(&burn_grads)).zip(by_param(&ours)) {
        assert_eq!(e.len(), g.len(), "{name}");
        let scale = e.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(
            scale > 1e-6,
            "{name}: the gradient must not vanish: {scale}"
        );
        for (i, (a, b)) in e.iter().zip(&g).enumerate() {
            assert!(
                (a - b).abs() <= 1e-4 * scale,
                "{name}[{i}]: burn {a} vs fused {b} (largest |g| {scale})"
            );
        }
    }
}

#[test]
fn fused_host_step_matches_burn_autodiff() {
    fused_matches_autodiff_for(true);
    fused_matches_autodiff_for(false);
}

#[test]
fn fused_host_step_is_identical_for_any_thread_count() {
    let cfg = MdrnnConfig::default();
    let arch = cfg.arch();
    let weights = Mdrnn::new(arch, 3, &Device::flex()).host_weights().unwrap();
    let batch = random_batch(cfg.batch_size, cfg.seq_len, &cfg, 4);
    let run =
        |threads: usize| crate::in_pool(threads, || fused_step(&weights, &batch, &cfg, 1.0, 1.0));
    let one = run(1);
    assert!(one.0.total.is_finite());
    assert!(one.1.w_hh.iter().any(|v| *v != 0.0));
    for threads in [2, 3, 4] {
        assert_eq!(run(threads), one, "{threads} threads");
    }
}
