//! `cmaes`: the covariance matrix adaptation evolution strategy with an ask/tell interface.
//!
//! Follows Hansen's tutorial ("The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772):
//! weighted recombination of the best μ = ⌊λ/2⌋ of λ candidates with positive log-weights,
//! cumulative step-size adaptation (CSA), rank-one plus rank-μ covariance update with the
//! h_σ stall and, by default, the active update (negative weights for the λ − μ worst, as
//! in pycma), and a lazily refreshed eigendecomposition (every λ / ((c1 + cμ) n 10)
//! evaluations). A diagonal model (sep-CMA-ES, Ros & Hansen 2008) serves large n. With
//! default settings it needs about as many evaluations as pycma 4.6 with its defaults
//! (`examples/convergence.rs`).
//!
//! ```
//! use cmaes::{Cmaes, CmaesConfig, Direction, functions::sphere};
//! let config = CmaesConfig { sigma0: 0.5, direction: Direction::Minimize, ..Default::default() };
//! let mut es = Cmaes::new(&[1.0; 5], config).unwrap();
//! while es.should_stop().is_none() && es.evaluations() < 2_000 {
//!     let candidates = es.ask();
//!     let fitness: Vec<f64> = candidates.iter().map(|x| sphere(x)).collect();
//!     es.tell(&candidates, &fitness).unwrap();
//! }
//! assert!(es.best().unwrap().1 < 1e-8);
//! ```
//!
//! Conventions:
//! - Reproducible: generation g samples from `ChaCha8Rng::seed_from_u64(seed)` on stream g,
//!   so candidates depend only on (config, state); a state saved after any `tell` (JSON via
//!   serde, [`Cmaes::save`]) continues bit for bit.
//! - The direction is explicit ([`Direction`]); maximising f and minimising −f give the same
//!   candidates.
//! - Elitism re-injects the best-so-far with a clipped step (see [`CmaesConfig::elitism`]).
//! - Non-finite fitness ranks worst (see [`Cmaes::tell`]).

#![warn(missing_docs)]

mod config;
mod driver;
mod error;
pub mod functions;
mod stop;
mod strategy;

pub use config::{CmaesConfig, CovarianceMode, Direction, StopConfig};
pub use driver::{IpopConfig, Outcome, ipop, maximize, minimize, optimize};
pub use error::CmaesError;
pub use stop::StopReason;
pub use strategy::{Cmaes, CmaesState, CovarianceState};
