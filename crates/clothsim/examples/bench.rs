//! Speed of the simulator on a cloth being folded: the scripted fold (grasp, lift, carry,
//! lower, release, settle) run back to back on fresh cloths.
//!
//! `cargo run -p clothsim --release --example bench -- [nx nz] [threads] [frames]`
//! (default 96 58 1 800). Prints frames/s, env steps/s (8 frames per step), ns per
//! particle per substep (wall clock, and process CPU time), and where the time goes.

use std::time::Instant;

use clothsim::fold::{FoldParams, FoldScript, PickerLayout};
use clothsim::{ClothParams, Sim, SimParams, StageTimes};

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
    let params = SimParams {
        cloth: ClothParams {
            grid: Some([nx, nz]),
            ..ClothParams::default()
        },
        ..SimParams::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let mut times = StageTimes::default();
        let (mut rebuilds, mut done, mut folds) = (0u64, 0usize, 0usize);
        let (wall0, cpu0) = (Instant::now(), cpu_time_s());
        let mut hash = 0;
        while done < frames {
            let mut sim = Sim::new(&params)?;
            PickerLayout::default().add_pickers(&mut sim);
            sim.set_profiling(true);
            let mut script = FoldScript::new(&sim, &FoldParams::default());
            while let Some(c) = script.next_commands(&sim) {
                if done == frames {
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
            hash = sim.state_hash();
        }
        let (wall, cpu) = (wall0.elapsed().as_secs_f64(), cpu_time_s() - cpu0);
        let substeps = f64::from(params.solver.substeps);
        let per = |s: f64| s / (done as f64 * substeps * (nx * nz) as f64) * 1e9;
        println!(
            "{nx}x{nz} ({} particles), {threads} thread(s), {done} frames ({folds} folds), {} substeps",
            nx * nz,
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
            "  process CPU {:.3} ms/frame = {:.1} ns/particle/substep; {:.2} neighbour-list rebuilds/frame",
            cpu / done as f64 * 1e3,
            per(cpu),
            rebuilds as f64 / done as f64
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
