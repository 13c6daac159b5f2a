//! Where VAE training time goes: forward, backward and Adam per batch, and forward + backward
//! of each layer alone, at batch 32 on the Flex CPU backend.
//!
//! `cargo run -p worldmodel --release --example profile_vae -- [reps]`

use burn::module::Module;
use burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use std::time::Instant;
use worldmodel::adam::{AdamParams, HostAdam};
use worldmodel::bench::synthetic_images;
use worldmodel::images_to_tensor;
use worldmodel::vae::{Vae, vae_loss};

fn ms(t: Instant, reps: usize) -> f64 {
    t.elapsed().as_secs_f64() * 1e3 / reps as f64
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let ad = Device::flex().autodiff();
    let b = 32;
    let imgs = synthetic_images(b, 0);
    let mut vae = Vae::new(32, 0, &ad);
    let mut optim = HostAdam::new(AdamParams::default());
    let (mut t_fwd, mut t_bwd, mut t_opt) = (0.0, 0.0, 0.0);
    for i in 0..=reps {
        let t0 = Instant::now();
        let x = images_to_tensor(&imgs, None, &ad);
        let (mu, logvar) = vae.encode(x.clone());
        let (loss, _, _) = vae_loss(vae.decode(mu.clone()), x, mu, logvar, 0.0);
        let _ = loss.clone().into_scalar::<f32>();
        let t1 = Instant::now();
        let grads = GradientsParams::from_grads(loss.backward(), &vae);
        let t2 = Instant::now();
        vae = optim.step(1e-3, vae.clone(), grads).unwrap();
        let _ = vae.num_params();
        let t3 = Instant::now();
        if i > 0 {
            t_fwd += (t1 - t0).as_secs_f64();
            t_bwd += (t2 - t1).as_secs_f64();
            t_opt += (t3 - t2).as_secs_f64();
        }
    }
    // burn's own Adam on the same gradients, for comparison with the fused host Adam.
    let mut burn_adam = AdamConfig::new().init();
    let mut t_burn = 0.0;
    for i in 0..=reps {
        let x = images_to_tensor(&imgs, None, &ad);
        let (mu, logvar) = vae.encode(x.clone());
        let (loss, _, _) = vae_loss(vae.decode(mu.clone()), x, mu, logvar, 0.0);
        let grads = GradientsParams::from_grads(loss.backward(), &vae);
        let t0 = Instant::now();
        vae = burn_adam.step(1e-3, vae.clone(), grads);
        let _ = vae.num_params();
        if i > 0 {
            t_burn += t0.elapsed().as_secs_f64();
        }
    }
    println!(
        "adam step: fused host {:.1} ms, burn {:.1} ms",
        t_opt * 1e3 / reps as f64,
        t_burn * 1e3 / reps as f64
    );
    let r = reps as f64 * 1e-3;
    println!(
        "batch {b}: forward {:.1} ms, backward {:.1} ms, adam {:.1} ms ({:.0} img/s)",
        t_fwd / r,
        t_bwd / r,
        t_opt / r,
        b as f64 * reps as f64 / (t_fwd + t_bwd + t_opt)
    );

    let layer = |name: &str, cin: usize, cout: usize, k: usize, side: usize, transposed: bool| {
        let x =
            Tensor::<4>::random([b, cin, side, side], Distribution::Default, &ad).require_grad();
        let run = || {
            let y = if transposed {
                ConvTranspose2dConfig::new([cin, cout], [k, k])
                    .with_stride([2, 2])
                    .init(&ad)
                    .forward(x.clone())
            } else {
                Conv2dConfig::new([cin, cout], [k, k])
                    .with_stride([2, 2])
                    .init(&ad)
                    .forward(x.clone())
            };
            y.sum()
        };
        let _ = run().backward();
        let t = Instant::now();
        for _ in 0..reps {
            let _ = run().into_scalar::<f32>();
        }
        let f = ms(t, reps);
        let t = Instant::now();
        for _ in 0..reps {
            let _ = run().backward();
        }
        println!(
            "{name:6} {cin:4}->{cout:4} k{k} in {side:2}x{side:2}: forward {f:6.1} ms, forward+backward {:6.1} ms",
            ms(t, reps)
        );
    };
    layer("enc1", 3, 32, 4, 64, false);
    layer("enc2", 32, 64, 4, 31, false);
    layer("enc3", 64, 128, 4, 14, false);
    layer("enc4", 128, 256, 4, 6, false);
    layer("dec1", 1024, 128, 5, 1, true);
    layer("dec2", 128, 64, 5, 5, true);
    layer("dec3", 64, 32, 6, 13, true);
    layer("dec4", 32, 3, 6, 30, true);
}
