//! The CEM dynamics oracle: it plans with the simulator through state save/restore, so it
//! must improve on doing nothing, repeat itself exactly for a seed, and leave the env it
//! plans for untouched.

use foldenv::cem::{CemConfig, CemOraclePolicy};
use foldenv::{ClothFoldEnv, EnvConfig, PolicyConfig, PolicyKind, make_policy, run_episode};

/// A coarse cloth (16 × 10 particles) and a short episode.
fn small() -> EnvConfig {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.04;
    c.horizon = 10;
    c
}

/// A small planner: 2 × 16 sequences of 4 steps per env step.
fn planner() -> CemConfig {
    CemConfig {
        horizon: 4,
        population: 16,
        iterations: 2,
        ..CemConfig::default()
    }
}

#[test]
fn the_oracle_beats_doing_nothing_and_repeats_for_a_seed() {
    let mut env = ClothFoldEnv::new(small()).unwrap();
    let mut zero = make_policy(PolicyKind::Zero, &PolicyConfig::default());
    let idle = run_episode(&mut env, zero.as_mut(), 3, &mut ()).unwrap();
    let mut oracle = CemOraclePolicy::new(planner()).unwrap();
    let a = run_episode(&mut env, &mut oracle, 3, &mut ()).unwrap();
    assert!(
        a.episode_return > idle.episode_return,
        "oracle {} against idle {}",
        a.episode_return,
        idle.episode_return
    );
    assert_eq!(oracle.real_steps(), 10);
    assert_eq!(oracle.sim_steps(), planner().episode_model_steps(10));
    // A second oracle, on a fresh env, plans the same episode bit for bit.
    let mut env2 = ClothFoldEnv::new(small()).unwrap();
    let mut oracle2 = CemOraclePolicy::new(planner()).unwrap();
    let b = run_episode(&mut env2, &mut oracle2, 3, &mut ()).unwrap();
    assert_eq!(a, b);
    let other_seed = CemConfig {
        seed: 1,
        ..planner()
    };
    let mut oracle3 = CemOraclePolicy::new(other_seed).unwrap();
    let c = run_episode(&mut env2, &mut oracle3, 3, &mut ()).unwrap();
    assert_ne!(a.state_hash, c.state_hash, "the planner's seed must matter");
}

#[test]
fn planning_leaves_the_env_as_it_was() {
    let mut env = ClothFoldEnv::new(small()).unwrap();
    let (obs, _) = env.reset(0).unwrap();
    let before = (env.sim().state_hash(), env.steps());
    let mut oracle = CemOraclePolicy::new(planner()).unwrap();
    use foldenv::Policy;
    oracle.reset(0);
    let action = oracle.act(&obs, &env);
    assert_eq!((env.sim().state_hash(), env.steps()), before);
    assert!(action.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
    // A snapshot restored and replayed reaches the same state hash as the original.
    let snapshot = env.state();
    env.step(&action).unwrap();
    let after = env.sim().state_hash();
    env.restore(&snapshot).unwrap();
    env.step(&action).unwrap();
    assert_eq!(env.sim().state_hash(), after);
}
