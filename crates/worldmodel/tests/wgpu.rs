//! V and M trained on a wgpu device agree with the same training on the CPU: same seed, so the
//! same host-initialised weights, the same batches and the same noise; only the arithmetic
//! differs (GPU kernels sum in another order), so the losses agree to a tolerance, not bit for
//! bit. Needs the `wgpu` feature and a Vulkan, Metal or DX12 adapter; without a GPU, Mesa's
//! software Vulkan (Debian: `mesa-vulkan-drivers`) provides one:
//!
//! ```sh
//! cargo test --profile gpu-test -p worldmodel --features wgpu --test wgpu -- --nocapture
//! ```
#![cfg(feature = "wgpu")]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use worldmodel::bench::synthetic_images;
use worldmodel::{
    MdrnnConfig, SequenceEpisode, VaeConfig, parse_device, train_mdrnn, train_vae, wgpu_adapters,
};

/// Largest relative difference of two loss curves allowed. f32 sums in another order differ
/// by ~1e-7 relative per reduction; on Mesa's lavapipe two epochs of training differ by at
/// most 4e-7 (VAE) and 3e-7 (MDN-RNN), so 1e-4 leaves room for other GPUs' kernels and
/// still fails on a wrong gradient or a lost batch.
const REL_TOL: f64 = 1e-4;

fn assert_close(what: &str, cpu: &[f64], gpu: &[f64]) {
    assert_eq!(cpu.len(), gpu.len(), "{what}: epochs differ");
    for (epoch, (c, g)) in cpu.iter().zip(gpu).enumerate() {
        let rel = (c - g).abs() / c.abs().max(1e-12);
        println!(
            "{what} epoch {}: cpu {c:.6}  wgpu {g:.6}  rel. diff {rel:.2e}",
            epoch + 1
        );
        assert!(
            rel < REL_TOL,
            "{what} epoch {}: cpu {c} vs wgpu {g} (rel. diff {rel:.2e} >= {REL_TOL:e})",
            epoch + 1
        );
    }
}

/// Both loss curves (train, test) of a CPU and a wgpu run agree, and training did something.
fn assert_agree(what: &str, cpu: [&[f64]; 2], gpu: [&[f64]; 2]) {
    assert_close(&format!("{what} train loss"), cpu[0], gpu[0]);
    assert_close(&format!("{what} test loss"), cpu[1], gpu[1]);
    assert!(
        cpu[0][1] < cpu[0][0],
        "{what}: the loss must fall, or agreeing proves little: {:?}",
        cpu[0]
    );
}

fn gpu() -> worldmodel::Device {
    let adapters = wgpu_adapters();
    println!("wgpu adapters: {adapters:?}");
    parse_device("wgpu").expect("a wgpu adapter (install mesa-vulkan-drivers without a GPU)")
}

#[test]
fn vae_losses_on_wgpu_match_the_cpu() {
    let train = synthetic_images(64, 1);
    let test = synthetic_images(16, 2);
    let config = VaeConfig {
        batch_size: 16,
        max_epochs: 2,
        seed: 5,
        ..VaeConfig::default()
    };
    let run = |device: &worldmodel::Device| {
        train_vae(&config, &train, &test, device, &mut |_| {}, None)
            .expect("training runs")
            .1
    };
    let (cpu, gpu) = (run(&parse_device("cpu").unwrap()), run(&gpu()));
    assert_agree(
        "VAE",
        [&cpu.train_loss_history, &cpu.test_loss_history],
        [&gpu.train_loss_history, &gpu.test_loss_history],
    );
}

/// Random-walk episodes driven by the actions: z_{t+1} = 0.9 z_t + 0.1 a_{0..L} + noise.
fn episodes(n: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut states: Vec<f32> = (0..l).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut actions = Vec::new();
            for t in 0..steps {
                let a: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..1.0)).collect();
                for d in 0..l {
                    let noise: f32 = rng.random_range(-0.01..0.01);
                    states.push(0.9 * states[t * l + d] + 0.1 * a[d % 8] + noise);
                }
                actions.extend(a);
            }
            SequenceEpisode {
                states,
                actions,
                rewards: vec![0.5; steps],
                dones: (0..steps)
                    .map(|t| f32::from(u8::from(t + 1 == steps)))
                    .collect(),
            }
        })
        .collect()
}

#[test]
fn mdrnn_losses_on_wgpu_match_the_cpu() {
    let l = 4;
    let train = episodes(24, 32, l, 1);
    let test = episodes(8, 32, l, 2);
    let config = MdrnnConfig {
        latent_dim: l,
        hidden_dim: 32,
        gaussians: 3,
        seq_len: 16,
        window_stride: 4,
        max_epochs: 2,
        seed: 3,
        ..MdrnnConfig::default()
    };
    let run = |device: &worldmodel::Device| {
        train_mdrnn(&config, &train, &test, device, &mut |_| {}, None)
            .expect("training runs")
            .1
    };
    let (cpu, gpu) = (run(&parse_device("cpu").unwrap()), run(&gpu()));
    assert_agree(
        "MDN-RNN",
        [&cpu.train_loss_history, &cpu.test_loss_history],
        [&gpu.train_loss_history, &gpu.test_loss_history],
    );
}
