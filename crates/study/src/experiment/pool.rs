//! Rollouts handed out to worker processes: the first rank's [`Pool`] (a
//! [`RolloutRunner`]) and [`Dispatcher`], and the workers' [`serve`] loop, over any
//! [`Transport`] that moves bytes between ranks (MPI in the `clothwm` binary, threads in
//! the tests).
//!
//! A request (a generation's rollouts, or a batch of random ones) is cut into units of a
//! few rollouts. Each worker holds one unit at a time and gets the next as soon as it
//! answers, so a slow worker holds up only its own unit. Before a unit of an agent a worker
//! does not hold, the worker is sent the agent (V's encoder, M's cell, C's shape), once.
//! A worker that sends nothing for `timeout` while it holds a unit stops the run with an
//! error naming its rank.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::time::{Duration, Instant};

use dataset::{DatasetWriter, Rollout};
use foldenv::collect::{self, RolloutStats};
use serde::Serialize;

use super::ExperimentError;
use super::rollouts::{
    AGENT_CACHE, AgentSpec, Answer, Episode, Evaluation, RandomCollection, Reply, RolloutRunner,
    Task, Worker, build_id, decode, encode, fnv1a,
};

/// Moves messages between the first rank (0) and the workers (1..=`workers()`).
pub trait Transport {
    /// Number of worker ranks.
    fn workers(&self) -> usize;
    /// Sends `bytes` to worker `rank`.
    fn send(&mut self, rank: usize, bytes: &[u8]);
    /// A message from any worker, if one has arrived: (rank, bytes). Does not wait.
    fn poll(&mut self) -> Option<(usize, Vec<u8>)>;
}

/// A worker's end: messages to and from the first rank.
pub trait WorkerTransport {
    /// Sends `bytes` to the first rank.
    fn send(&mut self, bytes: &[u8]);
    /// The next message from the first rank; waits for it.
    fn receive(&mut self) -> Vec<u8>;
}

/// Why the pool stopped.
#[derive(Clone, Debug, thiserror::Error)]
pub enum PoolError {
    /// A worker sent nothing for too long while it held work.
    #[error(
        "MPI rank {rank} sent nothing for {waited_s:.0} s {} (the limit is {timeout_s:.0} s): it hangs, or its node is lost",
        doing(*rollouts)
    )]
    Hung {
        /// The rank.
        rank: usize,
        /// Seconds waited.
        waited_s: f64,
        /// The limit.
        timeout_s: f64,
        /// Rollouts it held.
        rollouts: usize,
    },
    /// A worker's task failed.
    #[error("MPI rank {rank} failed: {message}")]
    Failed {
        /// The rank.
        rank: usize,
        /// Its error.
        message: String,
    },
    /// A worker runs another build.
    #[error(
        "MPI rank {rank} runs another build of clothwm ({theirs}) than rank 0 ({ours}); start every rank from the same binary"
    )]
    Mismatch {
        /// The rank.
        rank: usize,
        /// Its build.
        theirs: String,
        /// Rank 0's build.
        ours: String,
    },
    /// A worker sent something the protocol does not allow.
    #[error("MPI rank {rank} sent an unexpected message: {what}")]
    Protocol {
        /// The rank.
        rank: usize,
        /// What it sent.
        what: String,
    },
    /// The dispatcher has stopped (after an earlier error).
    #[error("the MPI dispatcher has stopped")]
    Stopped,
}

/// What a silent rank was doing, for [`PoolError::Hung`].
fn doing(rollouts: usize) -> String {
    match rollouts {
        0 => "without taking its message".into(),
        1 => "while it ran 1 rollout".into(),
        n => format!("while it ran {n} rollouts"),
    }
}

/// One unit's answer, as the dispatcher hands it back: (unit index, answer).
type UnitResult = (usize, Result<Answer, PoolError>);

/// A request to the dispatcher.
struct Request {
    /// The agent its rollouts run, if any: (id, encoded [`Task::Agent`]).
    agent: Option<(u64, Arc<Vec<u8>>)>,
    /// Encoded tasks, with the rollouts each holds.
    units: Vec<(Vec<u8>, usize)>,
    /// Whether it is random data (counted apart in [`PoolStats`]).
    random: bool,
    /// Where each unit's answer goes.
    answers: Sender<UnitResult>,
}

/// How the dispatcher's requests went: what the first rank waits for beyond the rollouts.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PoolStats {
    /// Worker ranks.
    pub workers: usize,
    /// Threads per worker, by rank.
    pub threads: Vec<usize>,
    /// Requests served (generations, held-out runs, random batches).
    pub requests: u64,
    /// Units handed out.
    pub units: u64,
    /// Rollouts run.
    pub rollouts: u64,
    /// Agents sent (V's encoder, M's cell), and their bytes.
    pub agents_sent: u64,
    /// Bytes sent to workers.
    pub bytes_sent: u64,
    /// Bytes received from workers.
    pub bytes_received: u64,
    /// Seconds from each request's arrival to its last answer, summed.
    pub request_wall_s: f64,
    /// Of those, the random data's: seconds, and the env steps its rollouts took.
    pub random_wall_s: f64,
    /// Env steps of the random rollouts.
    pub random_env_steps: u64,
    /// Env steps of the other rollouts (generations, held-out evaluations).
    pub evaluate_env_steps: u64,
    /// Seconds the workers spent on the requests' tasks, summed over workers.
    pub worker_compute_s: f64,
    /// Seconds between handing out a unit and its answer beyond the worker's own time on
    /// it, summed over units: encoding, sending, receiving, decoding.
    pub round_trip_overhead_s: f64,
}

impl PoolStats {
    /// Mean milliseconds per request that the first rank waits beyond a perfectly balanced
    /// share of the workers' compute: `(wall − compute / workers) / requests`.
    pub fn overhead_ms_per_request(&self) -> f64 {
        if self.requests == 0 || self.workers == 0 {
            return 0.0;
        }
        1e3 * (self.request_wall_s - self.worker_compute_s / self.workers as f64)
            / self.requests as f64
    }
}

/// The first rank's side: hands requests out to workers over `T` until every [`Pool`] is
/// dropped, then stops the workers.
pub struct Dispatcher<T: Transport> {
    transport: T,
    requests: Receiver<Request>,
    timeout: Duration,
    threads: Vec<usize>,
    stats: PoolStats,
}

/// Where the rollouts of a run go: a [`RolloutRunner`] that the study calls from any
/// thread; its [`Dispatcher`] runs them on the workers.
#[derive(Clone)]
pub struct Pool {
    requests: Sender<Request>,
    workers: usize,
    threads: usize,
}

/// Waits for every worker's greeting and checks that it runs this build; then the pool and
/// its dispatcher. An error (naming the rank) if a worker runs another build, or sends
/// nothing for `timeout`.
pub fn connect<T: Transport>(
    mut transport: T,
    timeout: Duration,
) -> Result<(Pool, Dispatcher<T>), PoolError> {
    let n = transport.workers();
    let ours = build_id();
    let mut threads = vec![0usize; n];
    let start = Instant::now();
    let mut greeted = 0;
    while greeted < n {
        let Some((rank, bytes)) = transport.poll() else {
            if start.elapsed() > timeout {
                let rank = threads.iter().position(|&t| t == 0).map_or(1, |i| i + 1);
                return Err(PoolError::Hung {
                    rank,
                    waited_s: start.elapsed().as_secs_f64(),
                    timeout_s: timeout.as_secs_f64(),
                    rollouts: 0,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        match decode::<Reply>(&bytes) {
            Ok(Reply::Hello { build, threads: t }) if rank >= 1 && rank <= n => {
                if build != ours {
                    return Err(PoolError::Mismatch {
                        rank,
                        theirs: build,
                        ours,
                    });
                }
                if threads[rank - 1] == 0 {
                    greeted += 1;
                }
                threads[rank - 1] = t.max(1);
            }
            other => {
                return Err(PoolError::Protocol {
                    rank,
                    what: format!("{other:?}").chars().take(80).collect(),
                });
            }
        }
    }
    let (tx, rx) = mpsc::channel();
    let pool = Pool {
        requests: tx,
        workers: n,
        threads: threads.iter().copied().max().unwrap_or(1),
    };
    let dispatcher = Dispatcher {
        transport,
        requests: rx,
        timeout,
        stats: PoolStats {
            workers: n,
            threads: threads.clone(),
            ..PoolStats::default()
        },
        threads,
    };
    Ok((pool, dispatcher))
}

/// A unit handed to a worker.
struct InFlight {
    request: usize,
    unit: usize,
    rollouts: usize,
    sent: Instant,
}

/// A request being served.
struct Serving {
    answers: Sender<UnitResult>,
    left: usize,
    arrived: Instant,
    agent: Option<(u64, Arc<Vec<u8>>)>,
    random: bool,
}

impl<T: Transport> Dispatcher<T> {
    /// Serves requests until every [`Pool`] is dropped and all work is answered, then
    /// sends each worker [`Task::Stop`]. On an error, every waiting request gets it too, and
    /// the workers are not stopped (the caller ends the job).
    pub fn run(mut self) -> Result<PoolStats, PoolError> {
        let n = self.transport.workers();
        // Units waiting, oldest request first: (request, unit, bytes, rollouts).
        let mut queue: VecDeque<(usize, usize, Vec<u8>, usize)> = VecDeque::new();
        let mut serving: Vec<Option<Serving>> = Vec::new();
        let mut busy: Vec<Option<InFlight>> = (0..n).map(|_| None).collect();
        let mut held: Vec<VecDeque<u64>> = vec![VecDeque::new(); n];
        let mut open = true;
        let mut idle_spins = 0u32;
        loop {
            let mut progressed = false;
            // New requests.
            while open {
                match self.requests.try_recv() {
                    Ok(req) => {
                        let id = serving.len();
                        self.stats.requests += 1;
                        for (u, (bytes, r)) in req.units.into_iter().enumerate() {
                            queue.push_back((id, u, bytes, r));
                        }
                        let left = queue.iter().filter(|q| q.0 == id).count();
                        serving.push(Some(Serving {
                            answers: req.answers,
                            left,
                            arrived: Instant::now(),
                            agent: req.agent,
                            random: req.random,
                        }));
                        progressed = true;
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => open = false,
                }
            }
            // Hand out units to idle workers.
            for w in 0..n {
                if busy[w].is_some() {
                    continue;
                }
                let Some((request, unit, bytes, rollouts)) = queue.pop_front() else {
                    break;
                };
                let agent = serving[request].as_ref().and_then(|s| s.agent.clone());
                if let Some((id, task)) = agent
                    && !held[w].contains(&id)
                {
                    if held[w].len() == AGENT_CACHE {
                        held[w].pop_front();
                    }
                    held[w].push_back(id);
                    self.transport.send(w + 1, &task);
                    self.stats.agents_sent += 1;
                    self.stats.bytes_sent += task.len() as u64;
                }
                self.transport.send(w + 1, &bytes);
                self.stats.bytes_sent += bytes.len() as u64;
                self.stats.units += 1;
                self.stats.rollouts += rollouts as u64;
                busy[w] = Some(InFlight {
                    request,
                    unit,
                    rollouts,
                    sent: Instant::now(),
                });
                progressed = true;
            }
            // Answers.
            while let Some((rank, bytes)) = self.transport.poll() {
                progressed = true;
                self.stats.bytes_received += bytes.len() as u64;
                let w = rank.wrapping_sub(1);
                let Some(flight) = busy.get_mut(w).and_then(Option::take) else {
                    return self.fail(
                        &mut serving,
                        PoolError::Protocol {
                            rank,
                            what: "an answer while it held no work".into(),
                        },
                    );
                };
                let (answer, compute_s) = match decode::<Reply>(&bytes) {
                    Ok(Reply::Done(a, s)) => (a, s),
                    other => {
                        let what = format!("{other:?}").chars().take(80).collect();
                        return self.fail(&mut serving, PoolError::Protocol { rank, what });
                    }
                };
                self.stats.worker_compute_s += compute_s;
                self.stats.round_trip_overhead_s +=
                    (flight.sent.elapsed().as_secs_f64() - compute_s).max(0.0);
                match &answer {
                    Answer::Failed(message) => {
                        let message = message.clone();
                        return self.fail(&mut serving, PoolError::Failed { rank, message });
                    }
                    Answer::Episodes(e) => {
                        self.stats.evaluate_env_steps +=
                            e.iter().map(|e| e.outcome.steps as u64).sum::<u64>();
                    }
                    Answer::Random(r) => {
                        self.stats.random_env_steps +=
                            r.iter().map(|(_, s)| s.steps as u64).sum::<u64>();
                    }
                }
                let done = match serving[flight.request].as_mut() {
                    Some(s) => {
                        // A requester that has gone (after an error of its own) no longer
                        // listens; its remaining answers are dropped.
                        let _ = s.answers.send((flight.unit, Ok(answer)));
                        s.left -= 1;
                        s.left == 0
                    }
                    None => false,
                };
                if done && let Some(s) = serving[flight.request].take() {
                    let wall = s.arrived.elapsed().as_secs_f64();
                    self.stats.request_wall_s += wall;
                    if s.random {
                        self.stats.random_wall_s += wall;
                    }
                }
            }
            // Hung workers.
            for (w, flight) in busy.iter().enumerate() {
                if let Some(f) = flight
                    && f.sent.elapsed() > self.timeout
                {
                    let err = PoolError::Hung {
                        rank: w + 1,
                        waited_s: f.sent.elapsed().as_secs_f64(),
                        timeout_s: self.timeout.as_secs_f64(),
                        rollouts: f.rollouts,
                    };
                    return self.fail(&mut serving, err);
                }
            }
            if !open && queue.is_empty() && busy.iter().all(Option::is_none) {
                let stop = encode(&Task::Stop);
                for w in 0..n {
                    self.transport.send(w + 1, &stop);
                }
                return Ok(self.stats);
            }
            // Wait a little when nothing happened, longer the longer nothing happens, so
            // that the first rank does not take a core from the workers.
            if progressed {
                idle_spins = 0;
            } else {
                idle_spins = (idle_spins + 1).min(20);
                std::thread::sleep(Duration::from_micros(50 * u64::from(idle_spins)));
            }
        }
    }

    /// Threads per worker, by rank (1-based rank `r` at index `r - 1`).
    pub fn threads(&self) -> &[usize] {
        &self.threads
    }

    fn fail(self, serving: &mut [Option<Serving>], err: PoolError) -> Result<PoolStats, PoolError> {
        for s in serving.iter_mut().filter_map(Option::take) {
            let _ = s.answers.send((usize::MAX, Err(err.clone())));
        }
        // Requests still arriving learn of it when their channel closes (`Stopped`).
        drop(self.requests);
        Err(err)
    }
}

impl Pool {
    /// Worker ranks.
    pub fn workers(&self) -> usize {
        self.workers
    }

    /// Rollouts per unit for `n` rollouts: about two units per worker (a slow worker then
    /// holds up a small part), no more than a worker's threads.
    fn unit_size(&self, n: usize) -> usize {
        n.div_ceil(2 * self.workers).clamp(1, self.threads.max(1))
    }

    /// Sends a request and returns the receiver of its answers.
    fn submit(
        &self,
        agent: Option<(u64, Arc<Vec<u8>>)>,
        units: Vec<(Vec<u8>, usize)>,
    ) -> Result<Receiver<UnitResult>, ExperimentError> {
        let (tx, rx) = mpsc::channel();
        let random = agent.is_none();
        self.requests
            .send(Request {
                agent,
                units,
                random,
                answers: tx,
            })
            .map_err(|_| pool_error(PoolError::Stopped))?;
        Ok(rx)
    }
}

fn pool_error(e: PoolError) -> ExperimentError {
    ExperimentError::Pool(e)
}

/// The next answer of a request.
fn next(rx: &Receiver<UnitResult>) -> Result<(usize, Answer), ExperimentError> {
    match rx.recv() {
        Ok((u, Ok(a))) => Ok((u, a)),
        Ok((_, Err(e))) => Err(pool_error(e)),
        Err(_) => Err(pool_error(PoolError::Stopped)),
    }
}

impl RolloutRunner for Pool {
    fn evaluate(&self, batch: &Evaluation<'_>) -> Result<Vec<Episode>, ExperimentError> {
        let Evaluation {
            env,
            models,
            params,
            per_candidate,
            seeds,
            record,
        } = *batch;
        let n = seeds.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let spec = AgentSpec::of(env, models)?;
        let id = fnv1a(&encode(&spec));
        let agent_task = encode(&Task::Agent {
            id,
            spec: Box::new(spec),
        });
        let size = self.unit_size(n);
        let units: Vec<(Vec<u8>, usize)> = (0..n)
            .step_by(size)
            .map(|lo| {
                let hi = (lo + size).min(n);
                let task = Task::Evaluate {
                    agent: id,
                    params: (lo..hi)
                        .map(|i| params[i / per_candidate].clone())
                        .collect(),
                    seeds: seeds[lo..hi].to_vec(),
                    record,
                };
                (encode(&task), hi - lo)
            })
            .collect();
        let count = units.len();
        let rx = self.submit(Some((id, Arc::new(agent_task))), units)?;
        let mut parts: Vec<Option<Vec<Episode>>> = vec![None; count];
        for _ in 0..count {
            match next(&rx)? {
                (u, Answer::Episodes(e)) if u < count => parts[u] = Some(e),
                (_, other) => return Err(unexpected(&other)),
            }
        }
        let episodes: Vec<Episode> = parts.into_iter().flatten().flatten().collect();
        if episodes.len() != n {
            return Err(ExperimentError::Config(format!(
                "the workers returned {} rollouts of {n}",
                episodes.len()
            )));
        }
        Ok(episodes)
    }

    fn collect_random(&self, job: RandomCollection<'_>) -> Result<(), ExperimentError> {
        let RandomCollection {
            env,
            kind,
            policy,
            rollouts,
            seed,
            writer,
            on_done,
        } = job;
        foldenv::ClothFoldEnv::new(env.clone())?;
        if rollouts == 0 {
            collect::finish(env, kind, seed, writer, &[])?;
            return Ok(());
        }
        let first = writer.first_index();
        // Random rollouts are many: units of one worker's threads, whatever the count.
        let size = self.threads.max(1);
        let units: Vec<(Vec<u8>, usize)> = (0..rollouts)
            .step_by(size)
            .map(|lo| {
                let hi = (lo + size).min(rollouts);
                let task = Task::Random {
                    env: Box::new(env.clone()),
                    kind,
                    policy: policy.clone(),
                    seed,
                    indices: (first + lo..first + hi).collect(),
                };
                (encode(&task), hi - lo)
            })
            .collect();
        let count = units.len();
        let rx = self.submit(None, units)?;
        let mut stats: Vec<Option<RolloutStats>> = vec![None; rollouts];
        for _ in 0..count {
            let (u, answer) = next(&rx)?;
            let Answer::Random(done) = answer else {
                return Err(unexpected(&answer));
            };
            // Each rollout is written as it arrives: the random data of a paper run does
            // not fit in memory.
            for (k, (rollout, s)) in done.into_iter().enumerate() {
                let i = u * size + k;
                write_one(&writer, i, &rollout)?;
                if let Some(slot) = stats.get_mut(i) {
                    *slot = Some(s);
                }
                on_done();
            }
        }
        let stats: Vec<RolloutStats> = stats.into_iter().flatten().collect();
        if stats.len() != rollouts {
            return Err(ExperimentError::Config(format!(
                "the workers returned {} random rollouts of {rollouts}",
                stats.len()
            )));
        }
        collect::finish(env, kind, seed, writer, &stats)?;
        Ok(())
    }
}

fn write_one(writer: &DatasetWriter, i: usize, rollout: &Rollout) -> Result<(), ExperimentError> {
    writer.write(i, rollout)?;
    Ok(())
}

fn unexpected(answer: &Answer) -> ExperimentError {
    let what: String = format!("{answer:?}").chars().take(80).collect();
    ExperimentError::Config(format!("a worker answered with the wrong kind: {what}"))
}

/// A worker's loop: greets the first rank, then runs each task it is sent and answers it,
/// until [`Task::Stop`].
pub fn serve<T: WorkerTransport>(transport: &mut T, threads: usize) -> Result<(), ExperimentError> {
    transport.send(&encode(&Reply::Hello {
        build: build_id(),
        threads,
    }));
    let mut worker = Worker::new();
    loop {
        let task: Task = decode(&transport.receive())?;
        if matches!(task, Task::Stop) {
            return Ok(());
        }
        let t0 = Instant::now();
        if let Some(answer) = worker.run(task) {
            let reply = Reply::Done(answer, t0.elapsed().as_secs_f64());
            transport.send(&encode(&reply));
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc::{Receiver, Sender, channel};

    use foldenv::EnvConfig;

    use super::*;
    use crate::assemble::{MemoryPart, Models};
    use crate::config::Config;
    use crate::experiment::agent::Perception;
    use crate::experiment::rollouts::Local;
    use worldmodel::{Standardizer, Vae};

    /// Rank 0's end of a job of threads.
    struct Hub {
        to: Vec<Sender<Vec<u8>>>,
        from: Receiver<(usize, Vec<u8>)>,
    }

    impl Transport for Hub {
        fn workers(&self) -> usize {
            self.to.len()
        }
        fn send(&mut self, rank: usize, bytes: &[u8]) {
            let _ = self.to[rank - 1].send(bytes.to_vec());
        }
        fn poll(&mut self) -> Option<(usize, Vec<u8>)> {
            self.from.try_recv().ok()
        }
    }

    /// A worker's end.
    struct End {
        rank: usize,
        to: Sender<(usize, Vec<u8>)>,
        from: Receiver<Vec<u8>>,
    }

    impl WorkerTransport for End {
        fn send(&mut self, bytes: &[u8]) {
            let _ = self.to.send((self.rank, bytes.to_vec()));
        }
        fn receive(&mut self) -> Vec<u8> {
            self.from.recv().unwrap_or_else(|_| encode(&Task::Stop))
        }
    }

    /// A job of `n` workers: rank 0's end and each worker's.
    fn job(n: usize) -> (Hub, Vec<End>) {
        let (up, from) = channel();
        let (to, ends): (Vec<_>, Vec<_>) = (1..=n)
            .map(|rank| {
                let (tx, rx) = channel();
                let end = End {
                    rank,
                    to: up.clone(),
                    from: rx,
                };
                (tx, end)
            })
            .unzip();
        (Hub { to, from }, ends)
    }

    fn rgb_models(config: &Config) -> Models {
        let vae = Vae::new(8, 3, &worldmodel::Device::flex());
        let perception = Perception::vae(vae).unwrap();
        Models::assemble(config, 0, perception, MemoryPart::Untrained).unwrap()
    }

    fn smoke_env(config: &Config) -> EnvConfig {
        let mut env = config.env.clone();
        env.observation.mode = foldenv::config::ObservationMode::Both;
        env
    }

    /// Runs `f` with a pool of `n` workers serving on threads; returns what `f` returned
    /// and the dispatcher's result.
    fn with_pool<T: Send>(
        n: usize,
        timeout: Duration,
        f: impl FnOnce(&Pool) -> T + Send,
    ) -> (T, Result<PoolStats, PoolError>) {
        let (hub, ends) = job(n);
        std::thread::scope(|s| {
            for mut end in ends {
                s.spawn(move || serve(&mut end, 1).unwrap());
            }
            let (pool, dispatcher) = connect(hub, timeout).unwrap();
            let user = s.spawn(move || f(&pool));
            let served = dispatcher.run();
            (user.join().unwrap(), served)
        })
    }

    #[test]
    fn rollouts_on_workers_equal_rollouts_here_bit_for_bit() {
        let config = Config::preset("smoke").unwrap();
        let env = smoke_env(&config);
        let models = rgb_models(&config);
        let n_params = models.brain.num_params().unwrap();
        let params: Vec<Vec<f32>> = (0..3)
            .map(|c| {
                (0..n_params)
                    .map(|i| ((i * 7 + c * 13) % 11) as f32 * 0.05 - 0.25)
                    .collect()
            })
            .collect();
        let seeds: Vec<u64> = (0..6).map(|i| 100 + i).collect();
        let batch = Evaluation {
            env: &env,
            models: &models,
            params: &params,
            per_candidate: 2,
            seeds: &seeds,
            record: true,
        };
        let here = Local.evaluate(&batch).unwrap();
        for workers in [1, 3] {
            let (there, served) = with_pool(workers, Duration::from_secs(60), |pool| {
                pool.evaluate(&batch).unwrap()
            });
            let stats = served.unwrap();
            assert_eq!(there.len(), here.len());
            for (a, b) in there.iter().zip(&here) {
                assert_eq!(a.outcome, b.outcome, "{workers} workers");
                assert_eq!(a.rollout, b.rollout, "{workers} workers");
            }
            assert!(
                here.iter()
                    .all(|e| e.rollout.as_ref().is_some_and(|r| r.has_images()))
            );
            assert_eq!(stats.rollouts, 6);
            assert_eq!(
                stats.agents_sent as usize,
                workers.min(stats.units as usize)
            );
        }
    }

    #[test]
    fn random_data_on_workers_equals_random_data_here() {
        let config = Config::preset("smoke").unwrap();
        let env = smoke_env(&config);
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("here"), dir.path().join("there"));
        let job = |d: &std::path::Path| RandomCollection {
            env: &env,
            kind: foldenv::PolicyKind::PickDrag,
            policy: &config.policy,
            rollouts: 5,
            seed: 9,
            writer: DatasetWriter::create(d, dataset::WriteMode::New).unwrap(),
            on_done: &|| {},
        };
        Local.collect_random(job(&a)).unwrap();
        let (done, served) = with_pool(2, Duration::from_secs(60), |pool| {
            pool.collect_random(job(&b))
        });
        done.unwrap();
        served.unwrap();
        let files = |d: &std::path::Path| {
            let mut v: Vec<_> = std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            v.sort();
            v
        };
        let (fa, fb) = (files(&a), files(&b));
        assert_eq!(fa.len(), 6, "five rollouts and the manifest");
        for (x, y) in fa.iter().zip(&fb) {
            assert_eq!(x.file_name(), y.file_name());
            assert_eq!(
                std::fs::read(x).unwrap(),
                std::fs::read(y).unwrap(),
                "{x:?}"
            );
        }
    }

    #[test]
    fn a_silent_worker_stops_the_pool_naming_its_rank() {
        let config = Config::preset("smoke").unwrap();
        let env = config.env.clone();
        let standardizer = Standardizer {
            mean: vec![0.0; 78],
            std: vec![1.0; 78],
        };
        let models = Models::assemble(
            &config,
            0,
            Perception::Keypoints(standardizer),
            MemoryPart::None,
        )
        .unwrap();
        let params = vec![models.brain.initial_params(0).unwrap()];
        // Rank 1 greets, then takes its work and never answers.
        let (hub, mut ends) = job(1);
        let mut end = ends.pop().unwrap();
        end.send(&encode(&Reply::Hello {
            build: build_id(),
            threads: 1,
        }));
        let (pool, dispatcher) = connect(hub, Duration::from_millis(300)).unwrap();
        let (result, served) = std::thread::scope(|s| {
            let user = s.spawn(move || {
                pool.evaluate(&Evaluation {
                    env: &env,
                    models: &models,
                    params: &params,
                    per_candidate: 1,
                    seeds: &[1],
                    record: false,
                })
            });
            let served = dispatcher.run();
            (user.join().unwrap(), served)
        });
        drop(end);
        let err = served.unwrap_err();
        assert!(matches!(err, PoolError::Hung { rank: 1, .. }), "{err}");
        assert!(err.to_string().contains("MPI rank 1 sent nothing"), "{err}");
        let err = result.unwrap_err().to_string();
        assert!(err.contains("MPI rank 1"), "{err}");
    }

    #[test]
    fn a_worker_of_another_build_is_refused_before_any_work() {
        let (hub, ends) = job(2);
        for (i, mut end) in ends.into_iter().enumerate() {
            let build = if i == 1 {
                "clothwm 0.0.0 binary 0".into()
            } else {
                build_id()
            };
            end.send(&encode(&Reply::Hello { build, threads: 2 }));
        }
        let err = connect(hub, Duration::from_secs(5)).err().unwrap();
        assert!(matches!(err, PoolError::Mismatch { rank: 2, .. }), "{err}");
        assert!(err.to_string().contains("another build"), "{err}");
    }

    #[test]
    fn a_worker_that_never_greets_is_named() {
        let (hub, mut ends) = job(2);
        ends[0].send(&encode(&Reply::Hello {
            build: build_id(),
            threads: 1,
        }));
        let err = connect(hub, Duration::from_millis(200)).err().unwrap();
        assert!(matches!(err, PoolError::Hung { rank: 2, .. }), "{err}");
    }
}
