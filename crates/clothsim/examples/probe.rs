use clothsim::{Aabb, ClothParams, PickerCommand, Sim, SimParams};
use glam::Vec3A;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let nx: usize = args[0].parse().unwrap();
    let nz: usize = args[1].parse().unwrap();
    let substeps: u32 = args[2].parse().unwrap();
    let mut params = SimParams {
        cloth: ClothParams {
            grid: Some([nx, nz]),
            ..Default::default()
        },
        ..Default::default()
    };
    params.solver.substeps = substeps;
    if let Some(a) = args.get(3) {
        params.solver.stretch_compliance_m_per_n = a.parse().unwrap();
    }
    let mut sim = Sim::new(&params).unwrap();
    let p = sim.initial_positions().to_vec();
    let bounds = Aabb {
        min: Vec3A::new(-1.0, 0.0, -1.0),
        max: Vec3A::new(1.0, 0.6, 1.0),
    };
    let reach = sim.params().picker.radius_m + sim.particle_radius_m() + 0.0025;
    for c in [p[0], p[nx - 1]] {
        sim.add_picker(c + Vec3A::new(0.0, reach, 0.0), bounds);
    }
    sim.set_profiling(true);
    let t = std::time::Instant::now();
    for f in 0..600 {
        let c: Vec<PickerCommand> = sim
            .pickers()
            .iter()
            .map(|pk| PickerCommand {
                delta_m: Vec3A::new(
                    0.0,
                    if f < 2 {
                        0.0
                    } else {
                        (0.5 - pk.pos.y).clamp(-0.01, 0.01)
                    },
                    0.0,
                ),
                pick: true,
            })
            .collect();
        sim.step_frame(&c);
    }
    let el = t.elapsed();
    println!("{:?}", sim.stage_times());
    let pos = sim.positions();
    let (mean, max) = sim.stretch_strain();
    let mut worst = (0.0, 0, 0);
    let [sx, sz] = sim.spacing_m();
    for r in 0..nz {
        for c in 0..nx {
            let i = r * nx + c;
            if c + 1 < nx {
                let e = pos[i].distance(pos[i + 1]) / sx - 1.0;
                if e > worst.0 {
                    worst = (e, r, c)
                }
            }
            if r + 1 < nz {
                let e = pos[i].distance(pos[i + nx]) / sz - 1.0;
                if e > worst.0 {
                    worst = (e, r, c)
                }
            }
        }
    }
    let miny = pos.iter().map(|p| p.y).fold(f32::MAX, f32::min);
    let vmax = sim
        .velocities()
        .iter()
        .map(|v| v.length())
        .fold(0.0, f32::max);
    println!("{:?}", sim.self_collision_stats());
    println!(
        "{nx}x{nz} sub {substeps}: strain mean {mean:.4} max {max:.4} at {:?} held {:?} miny {miny:.3} vmax {vmax:.4} ({:.2} ms/frame)",
        (worst.1, worst.2),
        sim.pickers().iter().map(|p| p.held).collect::<Vec<_>>(),
        el.as_secs_f64() * 1000.0 / 600.0
    );
}
