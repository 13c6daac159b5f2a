//! Trains the VAE on synthetic images (a coloured rectangle at a random position) and writes
//! a PNG grid: originals in the top row, reconstructions below.
//!
//! `cargo run -p worldmodel --release --example vae_recon -- [out.png] [epochs] [images]`

use worldmodel::bench::synthetic_images_sized;
use worldmodel::{Device, VaeConfig, train_vae};
use worldmodel::{IMAGE_LEN, IMAGE_SIZE};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = args
        .first()
        .cloned()
        .unwrap_or_else(|| "vae_recon.png".into());
    let epochs: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let n: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(512);
    let device = Device::flex();
    let train = synthetic_images_sized(n, 16..40, 1);
    let test = synthetic_images_sized(64, 16..40, 2);
    let config = VaeConfig {
        max_epochs: epochs,
        ..VaeConfig::default()
    };
    let (vae, metrics) = train_vae(
        &config,
        &train,
        &test,
        &device,
        &mut |p| {
            eprintln!(
                "epoch {:3}  train {:8.2}  test {:8.2}  lr {:.1e}  {:.1}s",
                p.epoch, p.train_loss, p.test_loss, p.learning_rate, p.epoch_s
            );
        },
        None,
    )?;
    eprintln!("{}", serde_json::to_string(&metrics)?);
    let cols = 8;
    let originals = &test[..cols * IMAGE_LEN];
    let recon = vae.reconstruct_images(originals)?;
    let s = IMAGE_SIZE as u32;
    let mut grid = image::RgbImage::new(s * cols as u32, 2 * s);
    for (row, imgs) in [originals, &recon[..]].into_iter().enumerate() {
        for c in 0..cols {
            let img = &imgs[c * IMAGE_LEN..(c + 1) * IMAGE_LEN];
            for y in 0..s {
                for x in 0..s {
                    let p = ((y * s + x) * 3) as usize;
                    grid.put_pixel(
                        c as u32 * s + x,
                        row as u32 * s + y,
                        image::Rgb([img[p], img[p + 1], img[p + 2]]),
                    );
                }
            }
        }
    }
    grid.save(&out)?;
    eprintln!("wrote {out}");
    Ok(())
}
