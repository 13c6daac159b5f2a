//! Property tests: a CMA-ES state written as JSON and read back is the same run, whatever
//! the dimension, covariance model, population, seed and number of generations told.

use cmaes::{Cmaes, CmaesConfig, CovarianceMode, Direction};
use proptest::prelude::*;

/// A run of `generations` generations on a rugged function of the candidates.
fn run(config: CmaesConfig, x0: &[f64], generations: usize) -> Cmaes {
    let mut es = Cmaes::new(x0, config).unwrap();
    for _ in 0..generations {
        let candidates = es.ask();
        let fitness: Vec<f64> = candidates
            .iter()
            .map(|x| {
                x.iter()
                    .enumerate()
                    .map(|(i, v)| (v - i as f64).powi(2) + (3.0 * v).sin())
                    .sum()
            })
            .collect();
        es.tell(&candidates, &fitness).unwrap();
    }
    es
}

fn config() -> impl Strategy<Value = CmaesConfig> {
    (
        prop_oneof![Just(CovarianceMode::Full), Just(CovarianceMode::Separable)],
        prop::option::of(2usize..9),
        any::<u64>(),
        any::<bool>(),
        any::<bool>(),
        0.01f64..2.0,
    )
        .prop_map(
            |(mode, popsize, seed, elitism, active, sigma0)| CmaesConfig {
                mode,
                popsize,
                seed,
                elitism,
                active,
                sigma0,
                direction: Direction::Minimize,
                ..CmaesConfig::default()
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn a_state_read_back_from_json_is_the_same_run(
        config in config(),
        x0 in prop::collection::vec(-3.0f64..3.0, 1..7),
        generations in 0usize..5,
    ) {
        let mut es = run(config, &x0, generations);
        let json = es.to_json().unwrap();
        let mut back = Cmaes::from_json(&json).unwrap();
        prop_assert_eq!(back.state(), es.state());
        prop_assert_eq!(back.to_json().unwrap(), json, "written again, the same text");
        // The next generation's candidates, bit for bit.
        let bits = |c: Vec<Vec<f64>>| -> Vec<u64> { c.into_iter().flatten().map(f64::to_bits).collect() };
        prop_assert_eq!(bits(back.ask()), bits(es.ask()));
    }
}
