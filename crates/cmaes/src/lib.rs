//! `cmaes`: the covariance matrix adaptation evolution strategy with an ask/tell interface.
