//! `clothwm experiment` under `mpirun` or `srun`: rank 0 runs the study and hands its
//! rollouts to the other ranks ([`study::experiment::pool`]); every other rank serves them.
//! Built with the `mpi` feature; without it, a launch on several ranks is refused (each
//! rank would run the whole study into the same directory).

/// Ranks this process was launched with, as the launcher's environment says (Open MPI's
/// `mpirun`, PMI's launchers, a Slurm job step started by `srun`; not `SLURM_NTASKS`, which
/// a batch script's own single process sees too), or 1.
pub fn launched_ranks() -> usize {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "SLURM_STEP_NUM_TASKS"]
        .iter()
        .filter_map(|v| std::env::var(v).ok()?.trim().parse::<usize>().ok())
        .find(|&n| n > 0)
        .unwrap_or(1)
}

#[cfg(feature = "mpi")]
pub use with_mpi::*;

#[cfg(feature = "mpi")]
mod with_mpi {
    use std::sync::OnceLock;
    use std::time::{Duration, Instant};

    use anyhow::{Context, Result, bail};
    use mpi::environment::Universe;
    use mpi::point_to_point::{Destination, MatchedReceiveVec, Source};
    use mpi::topology::{Communicator, SimpleCommunicator};
    use study::experiment::pool::{self, PoolError, Transport, WorkerTransport};

    use crate::study_cmd::{ExperimentArgs, experiment_with};

    /// This process's place in an MPI job of more than one rank.
    pub struct Cluster {
        // Dropped last: finalises MPI.
        _universe: Universe,
        world: SimpleCommunicator,
    }

    impl Cluster {
        /// Joins the MPI job if launched on several ranks; `None` for a single process.
        pub fn join() -> Result<Option<Self>> {
            if super::launched_ranks() <= 1 {
                return Ok(None);
            }
            let Some(universe) = mpi::initialize() else {
                bail!("MPI was already initialised in this process");
            };
            let world = universe.world();
            if world.size() <= 1 {
                return Ok(None);
            }
            Ok(Some(Self {
                _universe: universe,
                world,
            }))
        }

        /// This rank.
        pub fn rank(&self) -> usize {
            self.world.rank() as usize
        }

        /// Worker ranks.
        pub fn workers(&self) -> usize {
            self.world.size() as usize - 1
        }

        /// A worker's life: serves rollouts on `threads` threads until rank 0 says stop.
        pub fn serve(&self, threads: usize) -> Result<()> {
            let mut t = WorkerEnd { world: &self.world };
            pool::serve(&mut t, threads)?;
            Ok(())
        }

        /// Rank 0's side: the dispatcher's transport.
        pub fn transport(&self, timeout: Duration) -> RankZero<'_> {
            RankZero {
                world: &self.world,
                timeout,
            }
        }

        /// Ends the whole job after an error on rank 0 (the workers may be hung).
        pub fn abort(&self, code: i32) -> ! {
            self.world.abort(code)
        }
    }

    /// Rank 0's end of the messages.
    pub struct RankZero<'a> {
        world: &'a SimpleCommunicator,
        timeout: Duration,
    }

    impl Transport for RankZero<'_> {
        fn workers(&self) -> usize {
            self.world.size() as usize - 1
        }

        fn send(&mut self, rank: usize, bytes: &[u8]) {
            // A send waits for the receiver to take the message; one that a stopped rank
            // never takes ends the job (it cannot be cancelled).
            let start = Instant::now();
            mpi::request::scope(|scope| {
                let mut req = self
                    .world
                    .process_at_rank(rank as i32)
                    .immediate_send(scope, bytes);
                loop {
                    match req.test() {
                        Ok(_) => return,
                        Err(r) => req = r,
                    }
                    if start.elapsed() > self.timeout {
                        fatal(
                            self.world,
                            &PoolError::Hung {
                                rank,
                                waited_s: start.elapsed().as_secs_f64(),
                                timeout_s: self.timeout.as_secs_f64(),
                                rollouts: 0,
                            },
                        );
                    }
                    std::thread::sleep(Duration::from_micros(100));
                }
            });
        }

        fn poll(&mut self) -> Option<(usize, Vec<u8>)> {
            let probed = self.world.any_process().immediate_matched_probe()?;
            let (bytes, status) = probed.matched_receive_vec::<u8>();
            Some((status.source_rank() as usize, bytes))
        }
    }

    /// A worker's end of the messages.
    struct WorkerEnd<'a> {
        world: &'a SimpleCommunicator,
    }

    impl WorkerTransport for WorkerEnd<'_> {
        fn send(&mut self, bytes: &[u8]) {
            self.world.process_at_rank(0).send(bytes);
        }
        fn receive(&mut self) -> Vec<u8> {
            self.world.process_at_rank(0).receive_vec::<u8>().0
        }
    }

    /// What rank 0 says when the job ends under it: where the run stands and how to go on.
    static RESUME_HINT: OnceLock<String> = OnceLock::new();

    /// Sets the hint printed when rank 0 stops on an error or is stopped by the launcher,
    /// and catches the launcher's SIGTERM (sent to every rank when one dies) to print it.
    pub fn set_resume_hint(hint: String) {
        let _ = RESUME_HINT.set(hint);
        extern "C" fn on_term(_: libc::c_int) {
            let msg = RESUME_HINT.get().map_or("", String::as_str);
            let head = b"\nclothwm (rank 0): stopped by the MPI launcher, most likely because another rank died (the launcher names it).\n";
            // SAFETY: write(2) and _exit(2) are async-signal-safe; the buffers outlive them.
            unsafe {
                libc::write(2, head.as_ptr().cast(), head.len());
                libc::write(2, msg.as_ptr().cast(), msg.len());
                libc::_exit(143);
            }
        }
        // SAFETY: installs a handler that only calls async-signal-safe functions.
        unsafe {
            libc::signal(
                libc::SIGTERM,
                on_term as extern "C" fn(libc::c_int) as libc::sighandler_t,
            );
        }
    }

    /// `clothwm experiment` on every rank of the job: rank 0 greets the workers (refusing a
    /// rank of another build), runs the study on a thread of its own with the rollouts in
    /// the pool, and dispatches them from this thread; the others serve.
    pub fn experiment_on_ranks(args: ExperimentArgs, cluster: Cluster) -> Result<()> {
        if cluster.rank() != 0 {
            // MPI is called from this thread alone; the rollouts run on the global pool.
            if let Some(n) = args.threads {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n.max(1))
                    .build_global()
                    .context("cannot start the rollout threads")?;
            }
            return cluster.serve(rayon::current_num_threads());
        }
        let timeout = Duration::from_secs_f64(args.rank_timeout);
        let mut command: Vec<String> = std::env::args().collect();
        if !command.iter().any(|a| a == "--resume") {
            command.push("--resume".into());
        }
        set_resume_hint(format!(
            "Every generation completed so far is on disk. Continue the run with\n  {}\non any number of ranks (or as one process).\n",
            command.join(" ")
        ));
        let (pool, dispatcher) = match pool::connect(cluster.transport(timeout), timeout) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("clothwm: {e}");
                cluster.abort(2)
            }
        };
        let workers = (
            cluster.workers(),
            dispatcher.threads().iter().sum::<usize>(),
        );
        // The study's thread is not waited for after a worker's failure: it may be training
        // for minutes before it next needs the workers.
        let study = std::thread::spawn(move || {
            let runner = pool;
            experiment_with(&args, &runner, workers)
        });
        let stats = match dispatcher.run() {
            Ok(stats) => stats,
            Err(e) => fatal(&cluster.world, &e),
        };
        let out = match study.join() {
            Ok(result) => result?,
            Err(_) => {
                eprintln!("clothwm: the study's thread panicked");
                cluster.abort(101)
            }
        };
        if stats.requests == 0 {
            return Ok(());
        }
        eprintln!(
            "MPI: {} worker ranks ({} threads), {} requests, {} rollouts in {} units; {:.1} ms per request beyond the workers' balanced share; {:.1} MB sent, {:.1} MB received",
            stats.workers,
            stats.threads.iter().sum::<usize>(),
            stats.requests,
            stats.rollouts,
            stats.units,
            stats.overhead_ms_per_request(),
            stats.bytes_sent as f64 / 1e6,
            stats.bytes_received as f64 / 1e6
        );
        write_stats(&out, &stats)
    }

    /// Writes the pool's figures to `RUN/mpi.json`, whole (through `atomicio`); nothing
    /// when there is no run directory (`--plan`).
    fn write_stats(out: &std::path::Path, stats: &pool::PoolStats) -> Result<()> {
        if !out.is_dir() {
            return Ok(());
        }
        let mut v = serde_json::to_value(stats)?;
        v["overhead_ms_per_request"] = stats.overhead_ms_per_request().into();
        let path = out.join("mpi.json");
        let json = serde_json::to_string_pretty(&v)? + "\n";
        study::rundir::write(&path, json.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Prints `err` and the resume hint, and ends the job.
    pub fn fatal(world: &SimpleCommunicator, err: &PoolError) -> ! {
        eprintln!(
            "clothwm: {err}\n{}",
            RESUME_HINT.get().map_or("", String::as_str)
        );
        world.abort(3)
    }
}
