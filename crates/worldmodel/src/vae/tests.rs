//! Tests of V: shapes, training, determinism, checkpoints and resume.

use super::*;
use crate::bench::synthetic_images;
use crate::data::to_vec;

fn tiny_config() -> VaeConfig {
    VaeConfig {
        batch_size: 16,
        max_epochs: 3,
        seed: 11,
        ..VaeConfig::default()
    }
}

fn recon_error(model: &Vae, images: &[u8]) -> f64 {
    let rec = model.reconstruct_images(images).unwrap();
    rec.iter()
        .zip(images)
        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
        .sum::<f64>()
        / images.len() as f64
}

#[test]
fn shapes_and_output_range() {
    let device = Device::flex();
    let vae = Vae::new(32, 0, &device);
    let x = images_to_tensor(&synthetic_images(2, 1), None, &device);
    let (mu, logvar) = vae.encode(x);
    assert_eq!(mu.dims(), [2, 32]);
    assert_eq!(logvar.dims(), [2, 32]);
    let y = vae.decode(mu);
    assert_eq!(y.dims(), [2, 3, 64, 64]);
    let v = to_vec(y).unwrap();
    assert!(v.iter().all(|p| (0.0..=1.0).contains(p)));
    let latents = vae.encode_images(&synthetic_images(3, 2), 2).unwrap();
    assert_eq!(latents.len(), 3 * 32);
    let imgs = synthetic_images(3, 2);
    let mut rollout = dataset::Rollout {
        initial_observation: imgs[..IMAGE_LEN].to_vec(),
        observations: imgs[IMAGE_LEN..].to_vec(),
        image_hw: [64, 64],
        rewards: vec![0.0; 2],
        ..Default::default()
    };
    assert_eq!(vae.encode_rollout(&rollout, 2).unwrap(), latents);
    rollout.image_hw = [32, 32];
    assert!(vae.encode_rollout(&rollout, 2).is_err());
    assert!(vae.encode_images(&[0u8; 100], 2).is_err());
}

#[test]
fn dense_path_equals_the_transposed_convolution() {
    let device = Device::flex();
    let vae = Vae::new(8, 3, &device);
    let x: Vec<f32> = (0..2 * ENC_FLAT)
        .map(|i| ((i * 7) as f32 * 0.01).sin())
        .collect();
    let x = Tensor::<2>::from_data(TensorData::new(x, [2, ENC_FLAT]), &device);
    let reference = to_vec(vae.dec1.forward(x.clone().reshape([2, ENC_FLAT, 1, 1]))).unwrap();
    let dense = dense_transposed_conv(&vae.dec1, x);
    assert_eq!(dense.dims(), [2, 128, 5, 5]);
    for (a, b) in to_vec(dense).unwrap().iter().zip(&reference) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
}

#[test]
fn training_reduces_loss_and_reconstruction_error() {
    let device = Device::flex();
    let train = synthetic_images(128, 1);
    let test = synthetic_images(16, 2);
    let config = VaeConfig {
        max_epochs: 4,
        ..tiny_config()
    };
    let before = recon_error(&Vae::new(32, config.seed, &device), &test);
    let mut epochs_seen = Vec::new();
    let (model, m) = train_vae(
        &config,
        &train,
        &test,
        &device,
        &mut |p| epochs_seen.push(p.epoch),
        None,
    )
    .unwrap();
    assert_eq!(epochs_seen, vec![1, 2, 3, 4]);
    assert_eq!(m.epochs, 4);
    let (first, last) = (
        m.train_loss_history[0],
        *m.train_loss_history.last().unwrap(),
    );
    assert!(last < 0.8 * first, "train loss {first} -> {last}");
    assert!(
        m.test_loss < m.test_loss_history[0],
        "{:?}",
        m.test_loss_history
    );
    let after = recon_error(&model, &test);
    assert!(
        after < 0.7 * before,
        "reconstruction MSE {before} -> {after}"
    );
    assert!(m.images_per_s > 0.0);
}

#[test]
fn same_seed_same_weights_and_losses_whatever_the_thread_count() {
    let device = Device::flex();
    let x = images_to_tensor(&synthetic_images(2, 5), None, &device);
    let a = to_vec(Vae::new(32, 4, &device).encode(x.clone()).0).unwrap();
    let b = to_vec(Vae::new(32, 4, &device).encode(x.clone()).0).unwrap();
    let c = to_vec(Vae::new(32, 5, &device).encode(x).0).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);

    let train = synthetic_images(32, 1);
    let test = synthetic_images(8, 2);
    let config = VaeConfig {
        max_epochs: 2,
        flip_augmentation: true,
        ..tiny_config()
    };
    let run = |threads: usize| {
        crate::in_pool(threads, || {
            train_vae(&config, &train, &test, &device, &mut |_| {}, None)
                .unwrap()
                .1
        })
    };
    let one = run(1);
    let two = run(2);
    let again = run(2);
    assert_eq!(two.train_loss_history, again.train_loss_history);
    assert_eq!(two.test_loss_history, again.test_loss_history);
    assert_eq!(
        one.train_loss_history, two.train_loss_history,
        "1 vs 2 threads"
    );
}

#[test]
fn checkpoint_round_trip_and_mismatch_errors() {
    let device = Device::flex();
    let dir = crate::fresh_test_dir("wm-vae-ckpt");
    let config = VaeConfig::default();
    let vae = Vae::new(32, 9, &device);
    save_vae(&vae, &dir, "v", &config, None).unwrap();
    let img = synthetic_images(2, 7);
    let (loaded, info) = load_vae(&dir, "v", Some(32), &device).unwrap();
    assert_eq!(info.architecture, ARCHITECTURE);
    assert_eq!(
        info.tensors.get("enc1.weight"),
        Some(&vec![32, 3, 4, 4]),
        "{:?}",
        info.tensors.keys()
    );
    assert_eq!(
        info.tensors.get("dec1.weight"),
        Some(&vec![1024, 128, 5, 5])
    );
    assert_eq!(info.tensors.len(), 22);
    assert_eq!(
        vae.encode_images(&img, 2).unwrap(),
        loaded.encode_images(&img, 2).unwrap()
    );
    assert_eq!(
        vae.reconstruct_images(&img).unwrap(),
        loaded.reconstruct_images(&img).unwrap()
    );

    // A latent-16 VAE cannot be loaded as a latent-32 one.
    let small = Vae::new(16, 9, &device);
    save_vae(
        &small,
        &dir,
        "small",
        &VaeConfig {
            latent_dim: 16,
            ..config.clone()
        },
        None,
    )
    .unwrap();
    let err = load_vae(&dir, "small", Some(32), &device)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("small.safetensors") && err.contains("latent_dim"),
        "{err}"
    );
    // Without an expectation it loads with the file's own size.
    assert_eq!(
        load_vae(&dir, "small", None, &device)
            .unwrap()
            .0
            .latent_dim(),
        16
    );

    // A truncated weights file is an error, not a panic.
    let w = checkpoint::weights_path(&dir, "v");
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_vae(&dir, "v", Some(32), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("v.safetensors"), "{err}");

    // Missing file and missing directory.
    let err = load_vae(&dir, "nope", None, &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope.json"), "{err}");
    let err = load_vae(&dir.join("absent"), "v", None, &device)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("absent") && err.contains("does not exist"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resume_continues_exactly_where_it_stopped() {
    let device = Device::flex();
    let dir = crate::fresh_test_dir("wm-vae-resume");
    let train = synthetic_images(32, 1);
    let test = synthetic_images(8, 2);
    let full = VaeConfig {
        max_epochs: 3,
        ..tiny_config()
    };
    let (_, straight) = train_vae(&full, &train, &test, &device, &mut |_| {}, None).unwrap();
    let first = VaeConfig {
        max_epochs: 2,
        ..full.clone()
    };
    train_vae(&first, &train, &test, &device, &mut |_| {}, Some(&dir)).unwrap();
    assert!(checkpoint::exists(&dir, "vae") && checkpoint::exists(&dir, "vae_last"));
    let resumed_cfg = VaeConfig {
        resume: true,
        ..full
    };
    let (_, resumed) = train_vae(
        &resumed_cfg,
        &train,
        &test,
        &device,
        &mut |_| {},
        Some(&dir),
    )
    .unwrap();
    assert_eq!(resumed.resumed_from_epoch, 2);
    assert_eq!(resumed.epochs, 3);
    assert_eq!(resumed.train_loss_history.len(), 3);
    // Weights, Adam state and the random streams are all restored, so the epoch after the
    // resume matches the uninterrupted run to the bit. (The epochs before it are read back
    // from the JSON sidecar, whose float parsing may be one ulp off.)
    assert_eq!(
        resumed.train_loss_history[2],
        straight.train_loss_history[2]
    );
    assert_eq!(resumed.test_loss_history[2], straight.test_loss_history[2]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn config_validation_and_unknown_fields() {
    assert!(
        VaeConfig {
            batch_size: 0,
            ..VaeConfig::default()
        }
        .validate()
        .is_err()
    );
    assert!(
        VaeConfig {
            learning_rate: f64::NAN,
            ..VaeConfig::default()
        }
        .validate()
        .is_err()
    );
    assert!(serde_json::from_str::<VaeConfig>(r#"{"latent": 3}"#).is_err());
    let c: VaeConfig = serde_json::from_str(r#"{"latent_dim": 16}"#).unwrap();
    assert_eq!(c.latent_dim, 16);
    assert_eq!(c.batch_size, 32);
    let device = Device::flex();
    let err = train_vae(
        &VaeConfig::default(),
        &[],
        &synthetic_images(1, 0),
        &device,
        &mut |_| {},
        None,
    );
    assert!(err.is_err());
}

#[test]
fn host_encoder_matches_the_module_and_ignores_threads() {
    let device = Device::flex();
    // 19 images: two full groups and a partial one.
    let images = synthetic_images(19, 7);
    for (latent, seed) in [(32, 1), (16, 9)] {
        let vae = Vae::new(latent, seed, &device);
        let module = vae.encode_images_on_device(&images, 5).unwrap();
        let host = vae.encode_images(&images, 5).unwrap();
        assert_eq!(host.len(), 19 * latent);
        let scale = module.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 1e-3, "latents must not vanish: {scale}");
        for (i, (a, b)) in module.iter().zip(&host).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * scale.max(1.0),
                "latent {i}: module {a} vs host {b}"
            );
        }
        let encoder = vae.encoder().unwrap();
        assert_eq!(encoder.latent_dim(), latent);
        let in_pool =
            |threads: usize| crate::in_pool(threads, || encoder.encode_images(&images).unwrap());
        assert_eq!(in_pool(1), host);
        assert_eq!(in_pool(3), host);
    }
    let vae = Vae::new(32, 1, &device);
    assert!(vae.encoder().unwrap().encode_images(&[0u8; 100]).is_err());
}

/// A rollout's latents must not depend on which other rollouts share its batch: the study
/// evaluates a generation's rollouts together in one process, or spread over MPI ranks.
#[test]
fn host_encoder_rows_do_not_depend_on_the_batch() {
    let device = Device::flex();
    let images = synthetic_images(19, 3);
    let encoder = Vae::new(32, 4, &device).encoder().unwrap();
    let all = encoder.encode_images(&images).unwrap();
    for (i, image) in images.chunks(IMAGE_LEN).enumerate() {
        assert_eq!(
            encoder.encode_images(image).unwrap(),
            all[i * 32..(i + 1) * 32]
        );
    }
    for start in 1..19 {
        let tail = encoder.encode_images(&images[start * IMAGE_LEN..]).unwrap();
        assert_eq!(tail, all[start * 32..], "images {start}..19");
    }
}

/// Units of synthetic images held in memory, as a stand-in for rollout files; counts reads.
struct Units {
    units: Vec<Vec<u8>>,
    reads: std::sync::atomic::AtomicUsize,
}

impl Units {
    fn new(units: usize, per_unit: usize, seed: u64) -> Self {
        Self {
            units: (0..units)
                .map(|u| synthetic_images(per_unit, seed * 1000 + u as u64))
                .collect(),
            reads: Default::default(),
        }
    }
}

impl ImageSource for Units {
    fn units(&self) -> usize {
        self.units.len()
    }

    fn images(&self, i: usize) -> Result<Vec<u8>> {
        self.reads
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(self.units[i].clone())
    }
}

#[test]
fn streaming_training_learns_is_reproducible_and_reads_every_unit_once_an_epoch() {
    let device = Device::flex();
    let (train, test) = (Units::new(12, 10, 1), Units::new(2, 8, 2));
    let config = VaeConfig {
        max_epochs: 3,
        stream_buffer: 5,
        ..tiny_config()
    };
    let run = |threads: usize| {
        crate::in_pool(threads, || {
            train_vae_streaming(&config, &train, &test, &device, &mut |_| {}, None)
                .unwrap()
                .1
        })
    };
    let a = run(2);
    assert_eq!(
        train.reads.load(std::sync::atomic::Ordering::Relaxed),
        3 * 12,
        "each training unit is read once per epoch"
    );
    assert_eq!(test.reads.load(std::sync::atomic::Ordering::Relaxed), 3 * 2);
    let (first, last) = (
        a.train_loss_history[0],
        *a.train_loss_history.last().unwrap(),
    );
    assert!(last < 0.8 * first, "train loss {first} -> {last}");
    let b = run(1);
    assert_eq!(a.train_loss_history, b.train_loss_history);
    assert_eq!(a.test_loss_history, b.test_loss_history);
    // Another seed shuffles the units and images differently.
    let other = train_vae_streaming(
        &VaeConfig {
            seed: 12,
            ..config.clone()
        },
        &train,
        &test,
        &device,
        &mut |_| {},
        None,
    )
    .unwrap()
    .1;
    assert_ne!(other.train_loss_history, a.train_loss_history);
}

#[test]
fn streaming_training_errors_on_a_bad_unit_and_on_no_units() {
    let device = Device::flex();
    let mut train = Units::new(3, 4, 1);
    train.units[1].truncate(100);
    let test = Units::new(1, 4, 2);
    let err = train_vae_streaming(&tiny_config(), &train, &test, &device, &mut |_| {}, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("images"), "{err}");
    let empty = Units::new(0, 4, 1);
    let err = train_vae_streaming(&tiny_config(), &empty, &test, &device, &mut |_| {}, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("needs train and test rollouts"), "{err}");
    let bad = VaeConfig {
        stream_buffer: 0,
        ..tiny_config()
    };
    assert!(train_vae_streaming(&bad, &test, &test, &device, &mut |_| {}, None).is_err());
}

/// Every parameter's gradient, in module order, by name.
fn vae_grads(vae: &Vae, grads: &burn::optim::GradientsParams) -> Vec<(String, Vec<f32>)> {
    use burn::module::{ModuleVisitor, Param};
    struct Collect<'a> {
        grads: &'a burn::optim::GradientsParams,
        out: Vec<(String, Vec<f32>)>,
    }
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let g = self
                .grads
                .get::<D>(param.id)
                .expect("every parameter has a gradient");
            let n = g.shape().num_elements();
            let name = format!("param {} {:?}", self.out.len(), param.dims());
            self.out.push((name, to_vec(g.reshape([n])).unwrap()));
        }
    }
    let mut c = Collect {
        grads,
        out: Vec::new(),
    };
    vae.visit(&mut c);
    c.out
}

#[test]
fn host_training_step_matches_burn_autodiff() {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let ad = Device::flex().autodiff();
    let vae = Vae::new(8, 3, &ad);
    let images = synthetic_images(3, 4);
    let flips = [true, false, true];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let eps: Vec<f32> = (0..3 * 8)
        .map(|_| rand_distr::StandardNormal.sample(&mut rng))
        .collect();

    let x = images_to_tensor(&images, Some(&flips), &ad);
    let noise = Tensor::from_data(TensorData::new(eps.clone(), [3, 8]), &ad);
    let (recon, mu, logvar) = vae.forward(x.clone(), noise);
    let (loss, rec, kl) = vae_loss(recon, x, mu, logvar, 0.0);
    let expected = [loss.clone(), rec, kl].map(|t| to_vec(t).unwrap()[0] as f64);
    let burn = burn::optim::GradientsParams::from_grads(loss.backward(), &vae);

    let weights = train_step::HostVae::of(&vae).unwrap();
    let mut grad = weights.zeros_like();
    let got = train_step::loss_and_grads(&weights, &images, Some(&flips), &eps, 0.0, &mut grad);
    for (what, e, g) in [
        ("total", expected[0], got.total),
        ("recon", expected[1], got.recon),
        ("kl", expected[2], got.kl),
    ] {
        assert!(
            (e - g).abs() <= 1e-4 * e.abs().max(1.0),
            "{what}: burn {e} vs host {g}"
        );
    }
    let ours = grad.gradients_of(&vae, &Device::flex());
    let (burn, ours) = (vae_grads(&vae, &burn), vae_grads(&vae, &ours));
    assert_eq!(burn.len(), 22, "11 layers with weights and biases");
    for ((name, e), (_, g)) in burn.iter().zip(&ours) {
        let scale = e.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.0, "{name}: the gradient must not vanish");
        for (i, (a, b)) in e.iter().zip(g).enumerate() {
            assert!(
                (a - b).abs() <= 1e-3 * scale,
                "{name}[{i}]: burn {a} vs host {b} (largest |g| {scale})"
            );
        }
    }
    // The same bits whatever the thread count.
    let in_pool = |threads: usize| {
        crate::in_pool(threads, || {
            let mut g = weights.zeros_like();
            let l = train_step::loss_and_grads(&weights, &images, Some(&flips), &eps, 0.0, &mut g);
            (l, g)
        })
    };
    assert_eq!(in_pool(1), in_pool(3));
}

#[test]
fn host_trainer_steps_like_autodiff_and_adam() {
    use crate::adam::{AdamParams, HostAdam};
    use burn::module::{ModuleVisitor, Param};
    struct Values(Vec<Vec<f32>>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let v = param.val();
            let n = v.shape().num_elements();
            self.0.push(to_vec(v.reshape([n])).unwrap());
        }
    }
    let values = |vae: &Vae| {
        let mut v = Values(Vec::new());
        vae.visit(&mut v);
        v.0
    };
    let ad = Device::flex().autodiff();
    let start = Vae::new(8, 6, &ad);
    let images = synthetic_images(4, 9);
    let eps: Vec<Vec<f32>> = (0..3)
        .map(|s| {
            (0..4 * 8)
                .map(|i| ((i * 7 + s * 3) as f32 * 0.37).sin())
                .collect()
        })
        .collect();

    // burn's autodiff and the module-level Adam, three steps.
    let mut burn_model = start.clone();
    let mut burn_adam = HostAdam::new(AdamParams::default());
    let mut burn_losses = Vec::new();
    for e in &eps {
        let x = images_to_tensor(&images, None, &ad);
        let noise = Tensor::from_data(TensorData::new(e.clone(), [4, 8]), &ad);
        let (recon, mu, logvar) = burn_model.forward(x.clone(), noise);
        let (loss, _, _) = vae_loss(recon, x, mu, logvar, 0.0);
        burn_losses.push(to_vec(loss.clone()).unwrap()[0] as f64);
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &burn_model);
        burn_model = burn_adam.step(1e-3, burn_model, grads).unwrap();
    }

    // The host trainer: two steps, written back, then one more from the written-back state
    // (so the moments must have survived the round trip).
    let mut adam = HostAdam::new(AdamParams::default());
    let mut model = start.clone();
    let mut losses = Vec::new();
    for chunk in [&eps[..2], &eps[2..]] {
        let mut steps = VaeSteps::start(&model, &adam, &ad, 0.0).unwrap();
        for e in chunk {
            let (m, loss) = steps
                .step(model, &mut adam, 1e-3, (&images, None, e), &ad)
                .unwrap();
            model = m;
            losses.push(loss);
        }
        model = steps.finish(model, &mut adam);
    }
    for (b, h) in burn_losses.iter().zip(&losses) {
        assert!(
            (b - h).abs() <= 1e-4 * b.abs(),
            "loss: burn {b} vs host {h}"
        );
    }
    assert!(losses[2] != losses[0], "the weights must have moved");
    for (i, (b, h)) in values(&burn_model).iter().zip(values(&model)).enumerate() {
        let moved = values(&start)[i]
            .iter()
            .zip(b)
            .fold(0f32, |m, (s, v)| m.max((s - v).abs()));
        assert!(moved > 1e-5, "param {i} must move");
        for (a, c) in b.iter().zip(&h) {
            assert!(
                (a - c).abs() <= 0.05 * moved,
                "param {i}: burn {a} vs host {c}"
            );
        }
    }
}

/// Free bits: an image whose KL is below the floor counts as the floor and passes no KL
/// gradient; on the host as in burn's autodiff, and only the encoder's gradients change.
#[test]
fn kl_floor_clamps_each_image_on_the_host_as_in_autodiff() {
    let ad = Device::flex().autodiff();
    let vae = Vae::new(8, 5, &ad);
    let images = synthetic_images(4, 2);
    let eps: Vec<f32> = (0..4 * 8).map(|i| (i as f32 * 0.61).sin()).collect();
    let forward = || {
        let x = images_to_tensor(&images, None, &ad);
        let noise = Tensor::from_data(TensorData::new(eps.clone(), [4, 8]), &ad);
        let (recon, mu, logvar) = vae.forward(x.clone(), noise);
        (recon, x, mu, logvar)
    };
    // Each image's KL, to put the floor between the smallest and the largest.
    let (_, _, mu, logvar) = forward();
    let (mu, logvar) = (
        to_vec(mu.reshape([32])).unwrap(),
        to_vec(logvar.reshape([32])).unwrap(),
    );
    let kl: Vec<f64> = mu
        .chunks(8)
        .zip(logvar.chunks(8))
        .map(|(m, lv)| {
            m.iter()
                .zip(lv)
                .map(|(m, lv)| f64::from(1.0 + lv - m * m - lv.exp()) * -0.5)
                .sum()
        })
        .collect();
    let (lo, hi) = kl
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &k| (a.min(k), b.max(k)));
    assert!(hi > lo, "the images' KLs differ: {kl:?}");
    let floor = 0.5 * (lo + hi);

    let weights = train_step::HostVae::of(&vae).unwrap();
    let host = |floor: f64| {
        let mut grad = weights.zeros_like();
        let loss = train_step::loss_and_grads(&weights, &images, None, &eps, floor, &mut grad);
        (
            loss,
            vae_grads(&vae, &grad.gradients_of(&vae, &Device::flex())),
        )
    };
    let (plain, plain_grads) = host(0.0);
    let (floored, floored_grads) = host(floor);
    let expected_kl = kl.iter().map(|k| k.max(floor)).sum::<f64>() / 4.0;
    assert!(
        (floored.kl - expected_kl).abs() < 1e-4,
        "{} vs {expected_kl}",
        floored.kl
    );
    assert_eq!(floored.recon, plain.recon);

    let (recon, x, mu, logvar) = forward();
    let (loss, _, kl_term) = vae_loss(recon, x, mu, logvar, floor);
    let burn_kl = to_vec(kl_term).unwrap()[0] as f64;
    assert!(
        (burn_kl - expected_kl).abs() < 1e-4,
        "burn {burn_kl} vs {expected_kl}"
    );
    let burn = vae_grads(
        &vae,
        &burn::optim::GradientsParams::from_grads(loss.backward(), &vae),
    );
    let mut encoder_changed = false;
    for (((name, b), (_, f)), (_, p)) in burn.iter().zip(&floored_grads).zip(&plain_grads) {
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
        for (i, (a, g)) in b.iter().zip(f).enumerate() {
            assert!(
                (a - g).abs() <= 1e-3 * scale,
                "{name}[{i}]: burn {a} vs host {g} (largest |g| {scale})"
            );
        }
        encoder_changed |= f != p;
    }
    assert!(encoder_changed, "the floor must change the KL's gradient");
    // The decoder (parameters after fc_mu / fc_logvar) never sees the KL.
    for ((name, f), (_, p)) in floored_grads.iter().zip(&plain_grads).skip(12) {
        assert_eq!(f, p, "{name}");
    }
}
