//! Tests of the strategy: convergence, invariants, resume and bad input.

use super::*;
use crate::functions::sphere;

fn minimizing(seed: u64) -> CmaesConfig {
    CmaesConfig {
        sigma0: 0.5,
        direction: Direction::Minimize,
        seed,
        ..Default::default()
    }
}

/// Runs `generations` ask/tell steps of `f`, returning every generation's candidates.
fn step(es: &mut Cmaes, f: impl Fn(&[f64]) -> f64, generations: usize) -> Vec<Vec<Vec<f64>>> {
    (0..generations)
        .map(|_| {
            let candidates = es.ask();
            let fitness: Vec<f64> = candidates.iter().map(|x| f(x)).collect();
            es.tell(&candidates, &fitness)
                .expect("own candidates are valid");
            candidates
        })
        .collect()
}

#[test]
fn strategy_can_move_between_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Cmaes>();
    assert_send_sync::<CmaesState>();
}

#[test]
fn default_parameters_match_the_tutorial() {
    let es = Cmaes::new(&[0.0; 10], minimizing(0)).unwrap();
    let p = &es.params;
    assert_eq!(p.lambda, 10, "4 + floor(3 ln 10)");
    assert_eq!(p.mu(), 5);
    assert_eq!(
        p.weights.len(),
        10,
        "one weight per rank with the active update"
    );
    let positive = &p.weights[..5];
    assert!((positive.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    assert!(p.weights.windows(2).all(|w| w[0] > w[1]));
    assert!(positive[4] > 0.0 && p.weights[5] < 0.0);
    // Values printed by pycma 4.6 for n = 10, λ = 10 (`es.sp.weights`, `es.sp.cmu`, ...).
    let pycma = [
        0.45627265,
        0.2707531,
        0.16223112,
        0.08523355,
        0.02550959,
        -0.08001261,
        -0.22176416,
        -0.34455494,
        -0.45286409,
        -0.54974992,
    ];
    for (ours, theirs) in p.weights.iter().zip(pycma) {
        assert!((ours - theirs).abs() < 1e-8, "weights {:?}", p.weights);
    }
    assert!(
        (p.mu_eff - 3.1672992814107017).abs() < 1e-12,
        "mu_eff {}",
        p.mu_eff
    );
    assert!((p.c1 - 0.015283824524751714).abs() < 1e-15);
    assert!((p.cmu - 0.02355177665041747).abs() < 1e-15);
    assert!((p.cc - 0.29499038303562225).abs() < 1e-15);
    // α_μ⁻ = 1 + c1/c_μ is the binding limit here: no net decay, c1 + c_μ Σ w_j = 0.
    assert!((p.negative_sum + 1.0 + p.c1 / p.cmu).abs() < 1e-12);
    assert!((p.c1 + p.cmu * (1.0 + p.negative_sum)).abs() < 1e-15);
    // The tutorial's c_σ (pycma uses n + μ_eff + 3 in the denominator).
    assert!((p.cs - (p.mu_eff + 2.0) / (p.mu_eff + 15.0)).abs() < 1e-15);
    assert!(!es.is_separable());
    let passive = Cmaes::new(
        &[0.0; 10],
        CmaesConfig {
            active: false,
            ..minimizing(0)
        },
    )
    .unwrap();
    assert_eq!(passive.params.weights[..5], p.weights[..5]);
    assert!(passive.params.weights[5..].iter().all(|&w| w == 0.0));
    assert_eq!(passive.params.negative_sum, 0.0);
    let auto = |n: usize| {
        Cmaes::new(&vec![0.0; n], minimizing(0))
            .unwrap()
            .is_separable()
    };
    assert!(
        !auto(1000) && auto(1001),
        "Auto threshold is separable_above_dim = 1000"
    );
    let study = CmaesConfig {
        popsize: Some(3),
        ..Default::default()
    };
    let es = Cmaes::new(&vec![0.0; 2680], study).unwrap();
    assert!(
        es.is_separable(),
        "Auto chooses separable for the study's controllers"
    );
    let p = &es.params;
    assert_eq!(p.mu(), 1);
    // μ_eff = 1: pycma's 1/4 keeps a small rank-μ rate; λ = 3 has one negative weight
    // (rank 2 has weight ln 2 − ln 2 = 0), limited by α_μeff⁻ = 1 + 2/3.
    assert!(p.cmu > 0.0 && p.cmu < p.c1, "c_mu {} c1 {}", p.cmu, p.c1);
    assert_eq!(p.weights[1], 0.0);
    assert!((p.weights[2] + 5.0 / 3.0).abs() < 1e-12, "{:?}", p.weights);
}

/// Smallest eigenvalue of the covariance matrix itself (not of the lagging factorisation).
fn smallest_variance(es: &Cmaes) -> f64 {
    match &es.cov {
        Covariance::Full { c, .. } => SymmetricEigen::new(c.clone()).eigenvalues.min(),
        Covariance::Diagonal { c } => c.min(),
    }
}

#[test]
fn active_update_keeps_the_covariance_positive_definite() {
    // Adversarial ranking: the steps most aligned with u rank worst, so every generation
    // puts all negative weight on nearly the same direction. α_posdef⁻ is the binding limit
    // of the negative weights in full 5-D with λ = 60 and in separable 40-D; in separable
    // 5-D with λ = 60, c1 + c_μ = 1 leaves no room for any (α_posdef⁻ = 0). The full 100-D
    // case decomposes C every other generation, so the Mahalanobis norms use a stale B, D. Without α_posdef⁻ the first two cases lose positive
    // definiteness within two generations.
    for (mode, n, popsize, shrink) in [
        (CovarianceMode::Full, 5, Some(60), 1e-2),
        (CovarianceMode::Separable, 5, Some(60), 1e-2),
        (CovarianceMode::Full, 100, None, 0.5),
        (CovarianceMode::Separable, 40, None, 1e-2),
        (CovarianceMode::Separable, 40, Some(200), 1e-2),
    ] {
        let config = CmaesConfig {
            mode,
            popsize,
            elitism: false,
            ..minimizing(13)
        };
        let mut es = Cmaes::new(&vec![0.0; n], config).unwrap();
        let p = &es.params;
        if n == 100 {
            assert!(p.eigen_gap_evals > p.lambda as f64, "lazy decomposition");
        }
        let alpha_posdef = (1.0 - p.c1 - p.cmu) / (n as f64 * p.cmu);
        assert!(-p.negative_sum <= alpha_posdef + 1e-12, "{mode:?} n={n}");
        if (mode, n) == (CovarianceMode::Full, 5) || (mode, n) == (CovarianceMode::Separable, 40) {
            assert!(
                (p.negative_sum + alpha_posdef).abs() < 1e-12,
                "α_posdef⁻ binds"
            );
        }
        let u: Vec<f64> = (0..n).map(|i| if i == 0 { 1.0 } else { 0.1 }).collect();
        let initial = smallest_variance(&es);
        let mut lowest = initial;
        // Until the condition number reaches the 1e14 criterion (beyond it the smallest
        // eigenvalue is below the rounding error of the largest).
        while es.should_stop().is_none() && es.generation() < 1500 {
            let mean = es.mean().to_vec();
            let candidates = es.ask();
            let fitness: Vec<f64> = candidates
                .iter()
                .map(|x| {
                    let d: Vec<f64> = x.iter().zip(&mean).map(|(x, m)| x - m).collect();
                    let along: f64 = d.iter().zip(&u).map(|(d, u)| d * u).sum();
                    along * along / d.iter().map(|d| d * d).sum::<f64>()
                })
                .collect();
            es.tell(&candidates, &fitness).unwrap();
            let smallest = smallest_variance(&es);
            assert!(
                smallest > 0.0 && smallest.is_finite(),
                "{mode:?} n={n} λ={}: smallest eigenvalue {smallest:e} at generation {}",
                es.popsize(),
                es.generation()
            );
            lowest = lowest.min(smallest);
        }
        let stop = es.should_stop();
        assert!(
            matches!(stop, None | Some(StopReason::ConditionNumber)),
            "{mode:?} n={n}: {stop:?}"
        );
        println!(
            "{mode:?} n={n} λ={}: {} generations, smallest eigenvalue {lowest:e}, {stop:?}",
            es.popsize(),
            es.generation()
        );
        assert!(lowest < shrink * initial, "{mode:?} n={n}: C never shrank");
    }
}

#[test]
fn active_update_saves_evaluations_on_the_ellipsoid() {
    // Seeds 1–4, x0 = 3·1, σ0 = 2, 10-D ellipsoid with condition 1e6 (pycma's `felli`).
    // Measured (examples/convergence.rs, seeds 1–20): active 3 650–4 430 evaluations,
    // median 4 110; without it 5 330–6 220, median 5 680 (ratio 0.72).
    let f = |x: &[f64]| crate::functions::ellipsoid(x, 1e6);
    let evals = |active: bool| -> Vec<u64> {
        (1..=4)
            .map(|seed| {
                let config = CmaesConfig {
                    sigma0: 2.0,
                    elitism: false,
                    active,
                    mode: CovarianceMode::Full,
                    stop: crate::StopConfig {
                        target_fitness: Some(1e-8),
                        ..Default::default()
                    },
                    ..minimizing(seed)
                };
                let out = crate::minimize(f, &[3.0; 10], config, 20_000).unwrap();
                assert_eq!(out.stop, StopReason::TargetFitness, "active {active}");
                out.evaluations
            })
            .collect()
    };
    let (on, off) = (evals(true), evals(false));
    println!("ellipsoid 10-D evaluations: active {on:?}, passive {off:?}");
    let median = |v: &[u64]| {
        let mut v = v.to_vec();
        v.sort_unstable();
        (v[1] + v[2]) as f64 / 2.0
    };
    assert!(
        on.iter().max() < off.iter().min(),
        "every active run beats every passive one"
    );
    assert!(
        median(&on) < 0.8 * median(&off),
        "active {on:?} vs passive {off:?}"
    );
}

#[test]
fn candidates_are_reproducible_and_ask_is_idempotent() {
    let mut a = Cmaes::new(&[1.0; 6], minimizing(7)).unwrap();
    let mut b = Cmaes::new(&[1.0; 6], minimizing(7)).unwrap();
    assert_eq!(a.ask(), a.ask());
    assert_eq!(step(&mut a, sphere, 20), step(&mut b, sphere, 20));
    let mut c = Cmaes::new(&[1.0; 6], minimizing(8)).unwrap();
    assert_ne!(a.ask(), c.ask(), "another seed samples differently");
    assert_ne!(step(&mut c, sphere, 1), step(&mut a, sphere, 1));
}

#[test]
fn maximizing_negated_sphere_follows_the_minimizing_trajectory() {
    for mode in [CovarianceMode::Full, CovarianceMode::Separable] {
        let mut min = Cmaes::new(
            &[1.0; 8],
            CmaesConfig {
                mode,
                ..minimizing(3)
            },
        )
        .unwrap();
        let max_config = CmaesConfig {
            mode,
            direction: Direction::Maximize,
            ..minimizing(3)
        };
        let mut max = Cmaes::new(&[1.0; 8], max_config).unwrap();
        assert_eq!(
            step(&mut min, sphere, 40),
            step(&mut max, |x| -sphere(x), 40)
        );
        assert_eq!(min.mean(), max.mean());
        assert_eq!(min.sigma().to_bits(), max.sigma().to_bits());
        let (xa, fa) = min.best().unwrap();
        let (xb, fb) = max.best().unwrap();
        assert_eq!((xa, fa), (xb, -fb));
        assert!(fa < 1e-2, "it actually minimised (f(x0) = 8): {fa}");
    }
}

#[test]
fn resumed_run_continues_bit_for_bit() {
    // n = 200 makes the eigendecomposition lazy (every other generation); the run is cut
    // where the factorisation is stale, so the saved B, D must be the stale ones.
    // Elitism (the default) makes the saved best matter too; with the active update (the
    // default) the negative weights use the saved, stale factorisation.
    let cases = [
        (CovarianceMode::Full, 200, true),
        (CovarianceMode::Separable, 40, true),
        (CovarianceMode::Full, 200, false),
        (CovarianceMode::Separable, 40, false),
    ];
    for (mode, n, active) in cases {
        let config = CmaesConfig {
            mode,
            active,
            ..minimizing(11)
        };
        let f = |x: &[f64]| crate::functions::ellipsoid(x, 1e4);
        let mut whole = Cmaes::new(&vec![1.0; n], config.clone()).unwrap();
        let mut first = Cmaes::new(&vec![1.0; n], config).unwrap();
        let total = 60;
        let expected = step(&mut whole, f, total);
        let mut got = step(&mut first, f, 25);
        let stale = |es: &Cmaes| match &es.cov {
            Covariance::Full {
                eigen_evaluations, ..
            } => *eigen_evaluations != es.evaluations,
            Covariance::Diagonal { .. } => true,
        };
        while !stale(&first) {
            got.extend(step(&mut first, f, 1));
        }
        let done = got.len();
        assert!(done < total, "never stale");
        let json = first.to_json().unwrap();
        drop(first);
        let mut resumed = Cmaes::from_json(&json).unwrap();
        got.extend(step(&mut resumed, f, total - done));
        assert_eq!(
            got, expected,
            "{mode:?} active {active}: candidates differ after resume"
        );
        assert_eq!(resumed.to_json().unwrap(), whole.to_json().unwrap());
    }
}

#[test]
fn state_without_the_active_field_loads_with_the_default() {
    // States saved before `active` existed have no such key in their config.
    let mut es = Cmaes::new(&[0.5; 5], minimizing(1)).unwrap();
    step(&mut es, sphere, 3);
    let mut json: serde_json::Value = serde_json::from_str(&es.to_json().unwrap()).unwrap();
    let config = json["config"].as_object_mut().unwrap();
    assert_eq!(config.remove("active"), Some(serde_json::Value::Bool(true)));
    let mut loaded = Cmaes::from_json(&json.to_string()).unwrap();
    assert!(loaded.config().active);
    assert_eq!(step(&mut loaded, sphere, 3), step(&mut es, sphere, 3));
}

#[test]
fn save_and_load_through_a_file() {
    let mut es = Cmaes::new(&[0.5; 5], minimizing(1)).unwrap();
    step(&mut es, sphere, 5);
    let dir = std::env::temp_dir().join(format!("cmaes-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("state.json");
    es.save(&path).unwrap();
    let mut loaded = Cmaes::load(&path).unwrap();
    assert_eq!(step(&mut loaded, sphere, 3), step(&mut es, sphere, 3));
    // Saved between ask and tell: the reloaded run asks the same candidates.
    let asked = es.ask();
    es.save(&path).unwrap();
    let mut loaded = Cmaes::load(&path).unwrap();
    assert_eq!(loaded.ask(), asked);
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(matches!(Cmaes::load(&path), Err(CmaesError::Io { .. })));
}

#[test]
fn elitism_keeps_the_best_and_still_converges() {
    let mut es = Cmaes::new(&[1.0; 10], minimizing(5)).unwrap();
    assert!(es.config.elitism, "elitism is the default");
    let mut previous_best = f64::INFINITY;
    for generation in 0..400 {
        let candidates = es.ask();
        if generation > 0 {
            let (best, _) = es.best().unwrap();
            assert_eq!(
                candidates.last().unwrap().as_slice(),
                best,
                "elite re-injected"
            );
        }
        let fitness: Vec<f64> = candidates.iter().map(|x| sphere(x)).collect();
        es.tell(&candidates, &fitness).unwrap();
        let (x, f) = es.best().unwrap();
        assert!(f <= previous_best, "best-so-far got worse");
        assert_eq!(sphere(x), f, "best fitness belongs to the best candidate");
        previous_best = f;
        if f < 1e-8 {
            break;
        }
    }
    assert!(
        previous_best < 1e-8,
        "elitist run did not converge: {previous_best}"
    );
    assert!(
        es.evaluations() <= 1_500,
        "took {} evaluations",
        es.evaluations()
    );
}

#[test]
fn injected_far_away_solution_is_clipped() {
    let mut es = Cmaes::new(&[0.0; 10], minimizing(2)).unwrap();
    let mut candidates = es.ask();
    candidates[0] = vec![1e6; 10]; // injected and the best under this fitness
    let fitness: Vec<f64> = (0..candidates.len()).map(|i| i as f64).collect();
    let sigma = es.sigma();
    es.tell(&candidates, &fitness).unwrap();
    let shift = es.mean().iter().map(|m| m * m).sum::<f64>().sqrt();
    // Unclipped, the mean would move by w1 · 3.2e6; clipped, the injected step is at most
    // √n + 2n/(n+2) long and the others are ordinary samples.
    assert!(
        shift < sigma * 2.0 * es.params.clip_norm,
        "mean moved {shift}"
    );
    assert!(es.sigma() < 2.0 * sigma, "sigma exploded to {}", es.sigma());
}

#[test]
fn non_finite_fitness_ranks_worst() {
    let mut a = Cmaes::new(&[1.0; 4], minimizing(9)).unwrap();
    let mut b = a.clone();
    let candidates = a.ask();
    let mut fitness: Vec<f64> = candidates.iter().map(|x| sphere(x)).collect();
    let mut with_nan = fitness.clone();
    with_nan[0] = f64::NAN;
    with_nan[1] = f64::NEG_INFINITY; // "better than anything", but not a number to trust
    fitness[0] = 1e300;
    fitness[1] = 1e301;
    a.tell(&candidates, &with_nan).unwrap();
    b.tell(&candidates, &fitness).unwrap();
    assert_eq!(
        a.mean(),
        b.mean(),
        "NaN and -inf rank like the worst values"
    );
    assert_eq!(a.sigma(), b.sigma());
    let (x, f) = a.best().unwrap();
    assert!(f.is_finite() && x != candidates[0].as_slice() && x != candidates[1].as_slice());

    let mut c = Cmaes::new(&[1.0; 4], minimizing(9)).unwrap();
    let candidates = c.ask();
    c.tell(&candidates, &vec![f64::NAN; candidates.len()])
        .unwrap();
    assert!(c.best().is_none(), "no finite fitness, no best");
    assert!(c.to_json().is_ok(), "state stays serialisable");
}

#[test]
fn flat_fitness_increases_sigma() {
    let mut es = Cmaes::new(&[1.0; 6], minimizing(4)).unwrap();
    let mut off = es.clone();
    off.config.flat_fitness_escape = false;
    let candidates = es.ask();
    let flat = vec![3.0; candidates.len()];
    es.tell(&candidates, &flat).unwrap();
    off.tell(&candidates, &flat).unwrap();
    let boost = (0.2 + es.params.cs / es.params.ds).exp();
    assert!((es.sigma() / off.sigma() - boost).abs() < 1e-12);
    assert!(es.sigma() > es.config.sigma0, "a plateau widens the search");
}

#[test]
fn stagnation_stops_a_run_on_a_plateau_that_tol_fun_cannot_see() {
    // Every candidate with x0 <= 0 scores 1, every other scores worse: the best-so-far
    // never moves, but each generation's fitness range stays wide.
    let plateau = |x: &[f64]| 1.0 + x[0].max(0.0);
    let mut config = minimizing(5);
    config.stop.stagnation_generations = Some(5);
    let mut es = Cmaes::new(&[0.0; 4], config.clone()).unwrap();
    let mut stopped_at = None;
    for g in 1..=40 {
        step(&mut es, plateau, 1);
        if es.should_stop().is_some() {
            stopped_at = Some((g, es.should_stop()));
            break;
        }
    }
    assert_eq!(stopped_at, Some((6, Some(StopReason::Stagnation))));
    let mut plain = Cmaes::new(&[0.0; 4], minimizing(5)).unwrap();
    step(&mut plain, plateau, 6);
    assert_eq!(plain.should_stop(), None, "without it the run goes on");
    // Progress smaller than the tolerance does not count; a resume keeps the count.
    config.stop.stagnation_tol = 0.5;
    let mut slow = Cmaes::new(&[3.0; 4], config).unwrap();
    let creeping = |x: &[f64]| 100.0 + x.iter().map(|v| v * v).sum::<f64>() * 1e-3;
    step(&mut slow, creeping, 3);
    let mut slow = Cmaes::from_json(&slow.to_json().unwrap()).unwrap();
    step(&mut slow, creeping, 2);
    assert_eq!(slow.should_stop(), None);
    step(&mut slow, creeping, 1);
    assert_eq!(slow.should_stop(), Some(StopReason::Stagnation));
}

#[test]
fn improving_runs_do_not_stagnate() {
    let mut config = minimizing(6);
    config.stop.stagnation_generations = Some(10);
    let mut es = Cmaes::new(&[2.0; 5], config).unwrap();
    for _ in 0..60 {
        step(&mut es, sphere, 1);
        assert_ne!(es.should_stop(), Some(StopReason::Stagnation));
    }
}

#[test]
fn bad_input_gives_errors() {
    let ok = minimizing(0);
    assert!(matches!(
        Cmaes::new(&[], ok.clone()),
        Err(CmaesError::EmptyStart)
    ));
    assert!(matches!(
        Cmaes::new(&[1.0, f64::NAN], ok.clone()),
        Err(CmaesError::NonFiniteStart { index: 1, .. })
    ));
    for sigma0 in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let config = CmaesConfig {
            sigma0,
            ..ok.clone()
        };
        assert!(matches!(
            Cmaes::new(&[1.0], config),
            Err(CmaesError::InvalidConfig(_))
        ));
    }
    for popsize in [0, 1] {
        let config = CmaesConfig {
            popsize: Some(popsize),
            ..ok.clone()
        };
        assert!(Cmaes::new(&[1.0], config).is_err());
    }
    let mut config = ok.clone();
    config.stop.tol_fun = f64::NAN;
    assert!(Cmaes::new(&[1.0], config).is_err());
    let mut config = ok.clone();
    config.stop.stagnation_generations = Some(0);
    assert!(Cmaes::new(&[1.0], config).is_err());

    let mut es = Cmaes::new(&[1.0; 3], ok).unwrap();
    let candidates = es.ask();
    let fitness = vec![0.0; candidates.len()];
    assert!(matches!(
        es.tell(&candidates[1..], &fitness[1..]),
        Err(CmaesError::CandidateCount { .. })
    ));
    assert!(matches!(
        es.tell(&candidates, &fitness[1..]),
        Err(CmaesError::FitnessCount { .. })
    ));
    let mut short = candidates.clone();
    short[2].pop();
    assert!(matches!(
        es.tell(&short, &fitness),
        Err(CmaesError::CandidateDimension { index: 2, .. })
    ));
    let mut nan = candidates.clone();
    nan[1][0] = f64::NAN;
    assert!(matches!(
        es.tell(&nan, &fitness),
        Err(CmaesError::NonFiniteCandidate { index: 1 })
    ));
    assert_eq!(es.generation(), 0, "failed tells change nothing");

    assert!(matches!(Cmaes::from_json("{"), Err(CmaesError::Json(_))));
    let mut state = es.state();
    state.pc.pop();
    assert!(matches!(
        Cmaes::from_state(state),
        Err(CmaesError::InvalidState(_))
    ));
    let mut state = es.state();
    state.config.mode = CovarianceMode::Separable;
    assert!(Cmaes::from_state(state).is_err(), "mode mismatch detected");
    let mut state = es.state();
    state.sigma = -1.0;
    assert!(Cmaes::from_state(state).is_err());
}

#[test]
fn initial_stds_scale_the_first_samples_and_all_ones_is_new() {
    for mode in [CovarianceMode::Full, CovarianceMode::Separable] {
        let config = CmaesConfig {
            mode,
            ..minimizing(5)
        };
        let mut plain = Cmaes::new(&[1.0; 6], config.clone()).unwrap();
        let mut ones = Cmaes::with_stds(&[1.0; 6], &[1.0; 6], config.clone()).unwrap();
        assert_eq!(step(&mut plain, sphere, 15), step(&mut ones, sphere, 15));
        assert_eq!(plain.to_json().unwrap(), ones.to_json().unwrap());

        // The first generation is x0 + σ0 · stds ⊙ N(0, I): the same normal draws, scaled.
        let stds = [1.0, 1e-3, 2.0, 1.0, 0.5, 1.0];
        let mut scaled = Cmaes::with_stds(&[1.0; 6], &stds, config.clone()).unwrap();
        let mut unit = Cmaes::new(&[1.0; 6], config).unwrap();
        for (a, b) in scaled.ask().iter().zip(unit.ask()) {
            for i in 0..6 {
                let (da, db) = (a[i] - 1.0, b[i] - 1.0);
                assert!((da - stds[i] * db).abs() < 1e-12, "{mode:?} coordinate {i}");
            }
        }
        let sd = scaled.coordinate_std();
        assert!((sd[1] - 0.5e-3).abs() < 1e-15 && (sd[2] - 1.0).abs() < 1e-15);
    }
}

#[test]
fn initial_stds_matching_the_scales_save_evaluations() {
    // f(x) = Σ (s_i x_i)² with s_i from 1 to 1000: starting from stds 1/s_i is C = H⁻¹,
    // a sphere to CMA-ES, so it needs no covariance learning.
    let scales: Vec<f64> = (0..8).map(|i| 1000f64.powf(i as f64 / 7.0)).collect();
    let f = |x: &[f64]| {
        x.iter()
            .zip(&scales)
            .map(|(v, s)| (v * s).powi(2))
            .sum::<f64>()
    };
    let x0: Vec<f64> = scales.iter().map(|s| 1.0 / s).collect();
    let stds: Vec<f64> = scales.iter().map(|s| 1.0 / s).collect();
    let evals = |stds: Option<&[f64]>| -> u64 {
        (1..=3)
            .map(|seed| {
                let config = CmaesConfig {
                    sigma0: 0.5,
                    stop: crate::StopConfig {
                        target_fitness: Some(1e-8),
                        ..Default::default()
                    },
                    ..minimizing(seed)
                };
                let mut es = match stds {
                    Some(s) => Cmaes::with_stds(&x0, s, config).unwrap(),
                    None => Cmaes::new(&x0, config).unwrap(),
                };
                while es.should_stop().is_none() {
                    step(&mut es, f, 1);
                }
                assert_eq!(es.should_stop(), Some(StopReason::TargetFitness));
                es.evaluations()
            })
            .sum()
    };
    let (with, without) = (evals(Some(&stds)), evals(None));
    assert!(
        (with as f64) < 0.5 * without as f64,
        "stds {with} vs identity {without} evaluations"
    );
}

#[test]
fn bad_initial_stds_are_errors() {
    let config = minimizing(0);
    for stds in [
        vec![1.0; 3],
        vec![1.0, 0.0, 1.0, 1.0],
        vec![1.0, f64::NAN, 1.0, 1.0],
    ] {
        let err = Cmaes::with_stds(&[0.0; 4], &stds, config.clone()).unwrap_err();
        assert!(
            matches!(err, CmaesError::InvalidConfig(_)),
            "{stds:?}: {err}"
        );
    }
    let err = Cmaes::with_stds(&[0.0; 4], &[-1.0; 4], config).unwrap_err();
    assert!(err.to_string().contains("must be positive"), "{err}");
}
