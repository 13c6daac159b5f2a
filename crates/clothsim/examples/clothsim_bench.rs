//! Speed of the simulator on a cloth being folded: the scripted fold (grasp, lift, carry,
//! lower, release, settle) run back to back on fresh cloths.
//!
//! `scenario=random` runs the data-collection random policy instead (uniform actions,
//! repeated for 8 frames, 800-frame episodes).
//!
//! `cargo run -p clothsim --release --example clothsim_bench -- [nx nz] [threads] [frames] [key=value..]`
//! (default 96 58 1 800; overrides: substeps, collision_filter_factor, collision_skin_factor,
//! collision_patch_skin_factor, collision_rest_skin_factor, self_collision, block_rows).
//! Prints frames/s, env steps/s (8 frames per step), ns per particle per substep (wall
//! clock, and process CPU time), and where the time goes.

use std::time::Instant;

use clothsim::fold::{FoldParams, FoldScript, PickerLayout};
use clothsim::{ClothParams, PickerCommand, Sim, SimParams, StageTimes};
use glam::Vec3A;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cpu_time_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |k: usize, default: usize| -> Result<usize, Box<dyn std::error::Error>> {
        Ok(args
            .get(k)
            .map(|s| s.parse())
            .transpose()?
            .unwrap_or(default))
    };
    let (nx, nz, threads, frames) = (arg(0, 96)?, arg(1, 58)?, arg(2, 1)?, arg(3, 800)?);
    let mut params = SimParams {
        cloth: ClothParams {
            grid: Some([nx, nz]),
            ..ClothParams::default()
        },
        ..SimParams::default()
    };
    // Optional overrides: key=value after the positional arguments.
    let mut random = false;
    for kv in args.iter().skip(4) {
        let (key, value) = kv.split_once('=').ok_or("expected key=value")?;
        let s = &mut params.solver;
        match key {
            "scenario" => random = value == "random",
            "substeps" => s.substeps = value.parse()?,
            "collision_filter_factor" => s.collision_filter_factor = value.parse()?,
            "collision_skin_factor" => s.collision_skin_factor = value.parse()?,
            "collision_patch_skin_factor" => s.collision_patch_skin_factor = value.parse()?,
            "collision_rest_skin_factor" => s.collision_rest_skin_factor = value.parse()?,
            "self_collision" => s.self_collision = value.parse()?,
            "block_rows" => s.block_rows = value.parse()?,
            _ => return Err(format!("unknown solver override {key}").into()),
        }
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let mut times = StageTimes::default();
        let (mut rebuilds, mut searches, mut done, mut folds) = (0u64, 0u64, 0usize, 0usize);
        let (wall0, cpu0) = (Instant::now(), cpu_time_s());
        let mut hash = 0;
        while done < frames {
            let mut sim = Sim::new(&params)?;
            PickerLayout::default().add_pickers(&mut sim);
            sim.set_profiling(true);
            let mut script = FoldScript::new(&sim, &FoldParams::default());
            if random {
                // The random policy of data collection: uniform deltas and pick flags,
                // each action repeated for 8 frames, 100 env steps per episode.
                let mut rng = ChaCha8Rng::seed_from_u64(folds as u64);
                let mut c = Vec::new();
                for frame in 0..800 {
                    if done == frames {
                        break;
                    }
                    if frame % 8 == 0 {
                        c = (0..2)
                            .map(|_| PickerCommand {
                                delta_m: Vec3A::new(
                                    rng.random_range(-0.01..=0.01),
                                    rng.random_range(-0.01..=0.01),
                                    rng.random_range(-0.01..=0.01),
                                ),
                                pick: rng.random_bool(0.5),
                            })
                            .collect();
                    }
                    sim.step_frame(&c);
                    done += 1;
                }
            }
            while let Some(c) = script.next_commands(&sim) {
                if done == frames || random {
                    break;
                }
                sim.step_frame(&c);
                done += 1;
            }
            folds += 1;
            let t = sim.stage_times();
            times.integrate_s += t.integrate_s;
            times.constraints_s += t.constraints_s;
            times.tethers_s += t.tethers_s;
            times.neighbour_lists_s += t.neighbour_lists_s;
            times.self_collision_s += t.self_collision_s;
            times.contacts_s += t.contacts_s;
            rebuilds += sim.self_collision_stats().0;
            searches += sim.self_collision_patch_searches();
            hash = sim.state_hash();
        }
        let (wall, cpu) = (wall0.elapsed().as_secs_f64(), cpu_time_s() - cpu0);
        let substeps = f64::from(params.solver.substeps);
        let per = |s: f64| s / (done as f64 * substeps * (nx * nz) as f64) * 1e9;
        println!(
            "{nx}x{nz} ({} particles), {threads} thread(s), {done} frames ({folds} {}), {} substeps",
            nx * nz,
            if random { "random episodes" } else { "folds" },
            params.solver.substeps
        );
        println!(
            "  {:.0} frames/s, {:.1} env steps/s, {:.3} ms/frame, {:.1} ns/particle/substep (wall)",
            done as f64 / wall,
            done as f64 / wall / 8.0,
            wall / done as f64 * 1e3,
            per(wall)
        );
        println!(
            "  process CPU {:.3} ms/frame = {:.1} ns/particle/substep; {:.2} neighbour-list rebuilds/frame, {:.2} patch-pair searches/frame",
            cpu / done as f64 * 1e3,
            per(cpu),
            rebuilds as f64 / done as f64,
            searches as f64 / done as f64
        );
        let stages = [
            ("integrate", times.integrate_s),
            ("constraints", times.constraints_s),
            ("tethers", times.tethers_s),
            ("neighbour lists", times.neighbour_lists_s),
            ("self-collision", times.self_collision_s),
            ("contacts+velocity", times.contacts_s),
        ];
        let total: f64 = stages.iter().map(|s| s.1).sum();
        for (name, t) in stages {
            println!(
                "  {name:>18}: {:5.1}% {:6.1} ns/particle/substep",
                100.0 * t / total,
                per(t)
            );
        }
        println!("  final state hash {hash:016x}");
        Ok(())
    })
    .map_err(|e| e as Box<dyn std::error::Error>)
}
