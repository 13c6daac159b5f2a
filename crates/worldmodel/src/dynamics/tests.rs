use super::*;
use foldenv::config::ObservationMode;
use foldenv::{ClothFoldEnv, EnvConfig, PolicyConfig, PolicyKind, RolloutRecorder, make_policy};

/// Pick-drag rollouts with particles on a coarse cloth (16 × 10).
fn rollouts(n: u64, horizon: usize) -> Vec<Rollout> {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.04;
    c.horizon = horizon;
    c.observation.mode = ObservationMode::Particles;
    let mut env = ClothFoldEnv::new(c).unwrap();
    let mut policy = make_policy(PolicyKind::PickDrag, &PolicyConfig::default());
    (0..n)
        .map(|seed| {
            let mut rec = RolloutRecorder::new();
            foldenv::run_episode(&mut env, policy.as_mut(), seed, &mut rec).unwrap();
            rec.into_rollout()
        })
        .collect()
}

fn small() -> DynamicsConfig {
    DynamicsConfig {
        hidden: 16,
        message_steps: 2,
        epochs: 25,
        learning_rate: 3e-3,
        holdout_fraction: 0.14,
        horizons: vec![1, 3],
        eval_stride: 1,
        ..DynamicsConfig::default()
    }
}

#[test]
fn it_learns_the_cloth_better_than_nothing_moves_and_repeats_for_a_seed() {
    let data = rollouts(7, 20);
    let mut seen = Vec::new();
    let trained = train_dynamics(&data, &small(), &mut |e| seen.push(e.epoch)).unwrap();
    assert_eq!(seen, (1..=25).collect::<Vec<_>>());
    let (first, last) = (&trained.epochs[0], trained.epochs.last().unwrap());
    assert!(
        last.train_loss < 0.8 * first.train_loss,
        "training loss {} -> {}",
        first.train_loss,
        last.train_loss
    );
    assert_eq!(trained.heldout, vec![6]);
    // One step ahead on the held-out rollout, from every step of it, it predicts the
    // cloth far better than "nothing moves"; further ahead it must at least stay finite.
    let [one, three] = [trained.open_loop[0], trained.open_loop[1]];
    assert_eq!((one.steps, three.steps), (1, 3));
    assert!(
        one.model < 0.6 * one.nothing_moves,
        "one step: model {} against nothing moves {}",
        one.model,
        one.nothing_moves
    );
    assert!(three.model.is_finite() && three.nothing_moves > one.nothing_moves);
    // The same seed gives the same model, whatever the thread count.
    let one_thread = crate::in_pool(1, || train_dynamics(&data, &small(), &mut |_| {}).unwrap());
    assert_eq!(one_thread.model, trained.model);
    let other = DynamicsConfig { seed: 1, ..small() };
    assert_ne!(
        train_dynamics(&data, &other, &mut |_| {}).unwrap().model,
        trained.model
    );

    // It saves and loads, and refuses what it cannot use.
    let dir = crate::fresh_test_dir("graph-dynamics");
    let path = dir.join("m.json");
    trained.model.save(&path).unwrap();
    assert_eq!(GraphDynamics::load(&path).unwrap(), trained.model);
    std::fs::write(&path, b"{").unwrap();
    assert!(
        GraphDynamics::load(&path)
            .unwrap_err()
            .to_string()
            .contains("m.json")
    );
    let cur = data[0].particles_at(1).unwrap();
    let bad = StepInput {
        previous: cur,
        current: &cur[3..],
        control: &Control::default(),
    };
    assert!(trained.model.step(&trained.graph, &[bad]).is_err());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn rollouts_without_particles_are_refused_with_what_to_do() {
    let mut data = rollouts(2, 4);
    data[1] = Rollout {
        rewards: vec![0.0; 4],
        ..Rollout::default()
    };
    let err = train_dynamics(&data, &small(), &mut |_| {}).err().unwrap();
    assert!(err.to_string().contains("--particles"), "{err}");
    let bad = DynamicsConfig {
        horizons: vec![0],
        ..small()
    };
    assert!(train_dynamics(&data, &bad, &mut |_| {}).is_err());
}

#[test]
fn projection_puts_edges_back_to_their_rest_length_and_leaves_held_particles() {
    let rest: Vec<f32> = (0..5)
        .flat_map(|r| (0..6).flat_map(move |c| [c as f32 * 0.02, 0.0, r as f32 * 0.02]))
        .collect();
    let graph = ClothGraph::from_rest(&rest, 1.5).unwrap();
    // The cloth shrunk to 80 % about its corner, and lifted at particle 7.
    let mut x: Vec<f32> = rest.iter().map(|v| 0.8 * v).collect();
    x[3 * 7 + 1] = 0.01;
    let strain = |x: &[f32]| {
        graph
            .senders
            .iter()
            .zip(&graph.receivers)
            .zip(&graph.rest)
            .map(|((&s, &r), &l)| {
                let (s, r) = (3 * s as usize, 3 * r as usize);
                let d: f32 = (0..3).map(|k| (x[s + k] - x[r + k]).powi(2)).sum();
                (d.sqrt() - l).abs() / l
            })
            .fold(0.0f32, f32::max)
    };
    let before = strain(&x);
    let held = x[3 * 7..3 * 7 + 3].to_vec();
    let control = Control {
        pickers: Vec::new(),
        driven: vec![(7, [0.0; 3])],
    };
    project(&graph, &mut x, &control, 50);
    assert!(
        before > 0.19 && strain(&x) < before / 5.0,
        "strain {before} -> {}",
        strain(&x)
    );
    assert_eq!(&x[3 * 7..3 * 7 + 3], &held[..], "the held particle stays");
}
