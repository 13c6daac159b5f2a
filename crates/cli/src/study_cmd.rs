//! `clothwm experiment` and `clothwm report`.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{MultiProgress, ProgressBar};
use serde::Serialize;
use study::Config;
use study::config::Source;
use study::experiment::{ExperimentOptions, Local, Progress, RolloutRunner, run_experiment_with};
use study::plan::Plan;
use study::rundir::SweepMeta;
use study::variants::Variant;

use crate::{ConfigArgs, print_result, with_threads};

/// Arguments of `clothwm experiment`.
#[derive(Args)]
pub struct ExperimentArgs {
    /// The configuration (default: the quick preset).
    #[command(flatten)]
    source: ConfigArgs,
    /// Comma-separated variant ids. The study's seven (`study`, the default): kp-wm, rgb-wm,
    /// kp-rnn-untrained, rgb-rnn-untrained, kp-only, vae-only, cnn. Beyond the study
    /// (`beyond`), M used as a model: kp-dream and rgb-dream (C trained by CMA-ES inside
    /// M's dream, [dream]), kp-plan and rgb-plan (CEM planning in M, [plan] and
    /// [policy.cem]). `all` is all eleven. Default: the config's `study.variants` (`study`
    /// unless the preset chooses others).
    #[arg(long)]
    variants: Option<String>,
    /// Seeds per variant (default: the config's `study.seeds`).
    #[arg(long)]
    seeds: Option<usize>,
    /// Device V and M train on: cpu, wgpu[:N] (`--features wgpu`) or cuda:N
    /// (`--features cuda`); default: the config's `study.device`.
    #[arg(long, value_name = "DEVICE")]
    device: Option<String>,
    /// Run directory (default: runs/PRESET; with --sweep, runs/PRESET-sweep-KEY).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Continue the run in the output directory where it stopped.
    #[arg(long)]
    resume: bool,
    /// Rayon threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Print a JSON summary on stdout at the end (with --plan: the plan as JSON).
    #[arg(long)]
    json: bool,
    /// Print what the run would do — real env steps, images V sees, MDN-RNN windows and
    /// an estimated wall time per stage from a few seconds of calibration on this machine
    /// — and exit without training. Every run prints this plan when it starts.
    #[arg(long)]
    plan: bool,
    /// Run the chosen variants once per value of one config key, e.g.
    /// `--sweep cmaes.popsize=3,8,16`, each into OUT/KEY=VALUE/ (each resumes on its own);
    /// the sweep's report compares the values at equal real env steps.
    #[arg(long, value_name = "KEY=V1,V2,...")]
    sweep: Option<String>,
    /// After the run, add seeds to the variants of every still-inconclusive pair of the
    /// findings (judged as the report judges them: on held-out cloths by default), a round
    /// of --seeds-per-round at a time, re-judging after each, until every finding is decided
    /// or --max-seeds is reached. Resumable with --resume. Default: the config's
    /// `study.until_decided.enabled` (on in the `decide` preset).
    #[arg(long)]
    until_decided: bool,
    /// With --until-decided: the most seeds any variant gets (default: the config's
    /// `study.until_decided.max_seeds`, 12 unless the preset says otherwise).
    #[arg(long, value_name = "N")]
    max_seeds: Option<usize>,
    /// With --until-decided: seeds added per round to each undecided variant (default: the
    /// config's `study.until_decided.seeds_per_round`, 2 unless the preset says otherwise).
    #[arg(long, value_name = "K")]
    seeds_per_round: Option<usize>,
    /// Stop after this many generations, as if interrupted (to test --resume).
    #[arg(long, hide = true)]
    stop_after_generations: Option<u64>,
    /// (variant, seed) runs trained at once. Default 1; under mpirun, enough runs that
    /// their generations' rollouts keep every worker thread busy. Results do not depend on
    /// it.
    #[arg(long, value_name = "N")]
    parallel_runs: Option<usize>,
    /// Under mpirun: a worker rank that answers nothing for this many seconds while it
    /// holds rollouts (or does not take a message) stops the run, naming the rank.
    #[arg(long, value_name = "SECONDS", default_value_t = 600.0)]
    pub(crate) rank_timeout: f64,
}

struct Bars {
    multi: MultiProgress,
    total: ProgressBar,
    status: ProgressBar,
    start: Instant,
    quiet: bool,
}

impl Bars {
    /// The run's bar (real env steps, as the plan counts them) and a status line below
    /// it; hidden when `quiet`.
    fn new(quiet: bool) -> Self {
        let multi = MultiProgress::new();
        if quiet {
            multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let total = multi.add(crate::progress_bar(
            0,
            "{spinner} [{elapsed_precise}] [{bar:30}] {human_pos}/{human_len} real env steps  ETA {eta}",
        ));
        let status = multi.add(ProgressBar::new_spinner());
        status.enable_steady_tick(std::time::Duration::from_millis(200));
        Self {
            multi,
            total,
            status,
            start: Instant::now(),
            quiet,
        }
    }

    /// Prints `text` on stderr above the bars.
    fn println(&self, text: &str) {
        if std::io::stderr().is_terminal() {
            let _ = self.multi.println(text);
        } else {
            eprintln!("{text}");
        }
    }
}

impl Progress for Bars {
    fn set_total(&self, total: u64) {
        self.total.set_length(total);
    }
    fn advance(&self, n: u64) {
        self.total.inc(n);
    }
    fn line(&self, text: &str) {
        if self.quiet {
            return;
        }
        self.println(&format!(
            "[{:>6.0} s] {text}",
            self.start.elapsed().as_secs_f64()
        ));
    }
    fn status(&self, text: &str) {
        self.status.set_message(text.to_string());
    }
}

/// What `clothwm experiment --json` prints: the run and its report.
#[derive(Serialize)]
struct ExperimentOutput {
    /// The run directory.
    dir: PathBuf,
    /// Generations run by this call (fewer after a resume).
    generations_run: u64,
    /// Wall time of the study and its report, seconds.
    wall_s: f64,
    /// The report's index.html.
    report_html: PathBuf,
}

/// `KEY=VALUE` split at the first `=`.
pub(crate) fn key_value(arg: &str, flag: &str) -> Result<(String, String)> {
    match arg.split_once('=') {
        Some((k, v)) if !k.is_empty() && !v.is_empty() => Ok((k.to_string(), v.to_string())),
        _ => bail!("{flag} expects KEY=VALUE (e.g. cmaes.popsize=16), got `{arg}`"),
    }
}

/// Runs `clothwm experiment`: the study, then its report (or, with `--sweep`, one study and
/// report per value, then the sweep's report). Under mpirun (the `mpi` feature), rank 0
/// runs it with the rollouts on the other ranks.
pub fn experiment(args: ExperimentArgs) -> Result<()> {
    if !(args.rank_timeout.is_finite() && args.rank_timeout > 0.0) {
        bail!(
            "--rank-timeout must be a positive number of seconds, got {}",
            args.rank_timeout
        );
    }
    #[cfg(feature = "mpi")]
    if let Some(cluster) = crate::cluster::Cluster::join()? {
        return crate::cluster::experiment_on_ranks(args, cluster);
    }
    let ranks = crate::cluster::launched_ranks();
    if ranks > 1 {
        bail!(
            "launched on {ranks} MPI ranks, but this clothwm was built without MPI: every rank would run the whole study into the same directory. Build it with `cargo build --release --features mpi` (Open MPI's libopenmpi-dev and libclang-dev installed), or run one process"
        );
    }
    experiment_with(&args, &Local, (0, 0)).map(|_| ())
}

/// [`experiment`] with the rollouts on `runner`, which has `workers.0` worker ranks with
/// `workers.1` threads in all (0: this process alone); returns the run directory.
pub fn experiment_with(
    args: &ExperimentArgs,
    runner: &dyn RolloutRunner,
    workers: (usize, usize),
) -> Result<PathBuf> {
    let (workers, worker_threads) = workers;
    let start = Instant::now();
    let (preset, mut config) = args.source.load_or(Source::Preset("quick".into()))?;
    if let Some(device) = &args.device {
        config.study.device = device.clone();
    }
    let sweep = match &args.sweep {
        Some(arg) => {
            let (key, values) = key_value(arg, "--sweep")?;
            let values = sweep_values(&values);
            if values.iter().any(String::is_empty) {
                bail!("--sweep {arg}: an empty value; give KEY=V1,V2,...");
            }
            Some(SweepMeta {
                key,
                values,
                preset: preset.clone(),
            })
        }
        None => None,
    };
    let variants =
        study::parse_variants(args.variants.as_deref().unwrap_or(&config.study.variants))?;
    let seeds = args.seeds.unwrap_or(config.study.seeds);
    let until = &mut config.study.until_decided;
    until.enabled |= args.until_decided;
    until.max_seeds = args.max_seeds.unwrap_or(until.max_seeds);
    until.seeds_per_round = args.seeds_per_round.unwrap_or(until.seeds_per_round);
    let until = until.clone();
    if until.enabled && sweep.is_some() {
        bail!(
            "--until-decided (study.until_decided.enabled) decides one run's findings; it does not go with --sweep (pass --set study.until_decided.enabled=false to sweep)"
        );
    }
    until.validate(seeds).map_err(anyhow::Error::msg)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let name = std::path::Path::new(&preset)
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| "run".into());
        match &sweep {
            Some(s) => PathBuf::from("runs").join(format!("{name}-sweep-{}", s.key)),
            None => PathBuf::from("runs").join(name),
        }
    });
    // Every value must make a valid config before any work starts.
    let runs: Vec<(Config, PathBuf)> = match &sweep {
        Some(s) => s
            .values
            .iter()
            .map(|v| {
                let mut c = config.clone();
                c.set(&s.key, v)?;
                Ok((c, s.run_dir(&out, v)))
            })
            .collect::<Result<_>>()?,
        None => vec![(config.clone(), out.clone())],
    };
    // What the study needs beyond values in range (--seeds included), before the plan's
    // calibration.
    for (c, _) in &runs {
        study::train::parse_device(&c.study.device)?;
        c.validate_experiment(seeds).map_err(anyhow::Error::msg)?;
    }
    let mut plans = Vec::new();
    for (c, _) in &runs {
        let mut plan = Plan::new(c, &preset, &variants, seeds)?;
        plan.max_seeds = until.enabled.then_some(until.max_seeds);
        plans.push(plan);
    }
    // Rollouts a generation runs at once: the largest λ any variant's search has (the
    // plan's, from the config or CMA-ES's default for C's parameter count).
    let largest_popsize = plans
        .iter()
        .flat_map(|p| &p.stages)
        .map(|st| st.popsize as usize)
        .max()
        .unwrap_or(1);
    let per_generation = largest_popsize.max(1) * config.study.rollouts_per_candidate.max(1);
    let pairs = variants.len() * seeds.max(1);
    let parallel_runs = match args.parallel_runs {
        Some(0) => bail!("--parallel-runs must be at least 1"),
        Some(n) => n,
        None if workers > 0 => worker_threads.div_ceil(per_generation).clamp(1, pairs),
        None => 1,
    };
    let uses_v = variants
        .iter()
        .any(|v| v.state == study::variants::StateKind::Vae);
    if workers > 0 && uses_v && runs.iter().any(|(c, _)| c.study.device != "cpu") {
        bail!(
            "under mpirun V encodes on the CPU on every rank, and a GPU's rounding differs: run the study with --device cpu (study.device = \"cpu\")"
        );
    }
    let at_once = (parallel_runs.min(pairs) * per_generation).max(config.study.random_rollouts);
    if workers > at_once {
        bail!(
            "{workers} worker ranks, but this run never has more than {at_once} rollouts to run at once ({} runs at once × {per_generation} per generation, or {} random rollouts): start at most {} ranks, or more runs (--seeds, --variants, --parallel-runs)",
            parallel_runs.min(pairs),
            config.study.random_rollouts,
            at_once + 1
        );
    }
    let calibration = with_threads(args.threads, || study::plan::calibrate(&config))?
        .context("calibrating the plan's time estimates")?;
    for plan in &mut plans {
        plan.estimate(calibration.clone());
    }
    if args.plan {
        print_result(args.json, &plans, |plans| {
            for (plan, (_, dir)) in plans.iter().zip(&runs) {
                println!("{}\n{plan}\n", dir.display());
            }
        })?;
        return Ok(out);
    }
    if let Some(s) = &sweep {
        match SweepMeta::load(&out)? {
            Some(_) if !args.resume => bail!(
                "{} already holds a sweep; pass --resume to continue it, or choose another --out",
                out.display()
            ),
            Some(old) if old != *s => bail!(
                "{} holds a sweep of {}={}; resume it with the same --sweep, or choose another --out",
                out.display(),
                old.key,
                old.values.join(",")
            ),
            _ => {}
        }
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        s.save(&out)?;
    }
    let bars = Bars::new(args.json);
    let mut generations_run = 0;
    let mut report_html = PathBuf::new();
    for ((c, dir), plan) in runs.iter().zip(&plans) {
        if !args.json {
            bars.println(&format!("{}\n{plan}", dir.display()));
        }
        let opts = ExperimentOptions {
            preset: preset.clone(),
            variants: variants.clone(),
            seeds,
            out: dir.clone(),
            resume: args.resume,
            // One budget for the whole sweep.
            stop_after_generations: args
                .stop_after_generations
                .map(|n| n.saturating_sub(generations_run)),
            parallel_runs,
        };
        // The study into `opts.out`, then its report; returns the generations run.
        let run_and_report = |opts: &ExperimentOptions| -> Result<(u64, report::ReportOutputs)> {
            let summary =
                with_threads(args.threads, || run_experiment_with(c, opts, &bars, runner))?
                    .with_context(|| format!("the study in {} stopped", opts.out.display()))?;
            bars.status("writing the report");
            let report = with_threads(args.threads, || {
                report::write_report_with(&summary.dir, &c.report)
            })?
            .with_context(|| format!("cannot write the report of {}", summary.dir.display()))?;
            Ok((summary.generations_run, report))
        };
        let (n, mut report) = run_and_report(&opts)?;
        generations_run += n;
        if until.enabled {
            let mut seeds_now = seeds;
            loop {
                let undecided = undecided_variants(&report.findings, &variants);
                if undecided.is_empty() || seeds_now >= until.max_seeds {
                    bars.println(&decided_line(&report.findings, &undecided, seeds_now));
                    break;
                }
                seeds_now = (seeds_now + until.seeds_per_round).min(until.max_seeds);
                let ids: Vec<&str> = undecided.iter().map(|v| v.id).collect();
                bars.println(&format!(
                    "still inconclusive: {} seeds for {}",
                    seeds_now,
                    ids.join(", ")
                ));
                let round = ExperimentOptions {
                    variants: undecided,
                    seeds: seeds_now,
                    resume: true,
                    stop_after_generations: args
                        .stop_after_generations
                        .map(|n| n.saturating_sub(generations_run)),
                    ..opts.clone()
                };
                let (n, next) = run_and_report(&round)?;
                generations_run += n;
                report = next;
            }
        }
        report_html = report.index_html;
    }
    if sweep.is_some() {
        bars.status("writing the sweep's report");
        let report = with_threads(args.threads, || {
            report::write_sweep_report(&out, &config.report)
        })?
        .with_context(|| format!("cannot write the sweep report of {}", out.display()))?;
        report_html = report.index_html;
    }
    bars.status.finish_and_clear();
    bars.total.finish_and_clear();
    let output = ExperimentOutput {
        dir: out.clone(),
        generations_run,
        wall_s: start.elapsed().as_secs_f64(),
        report_html,
    };
    print_result(args.json, &output, |output| {
        println!(
            "done in {:.1} s: {} generations; report: {}",
            output.wall_s,
            output.generations_run,
            output.report_html.display()
        );
    })?;
    Ok(out)
}

/// The values of `--sweep KEY=V1,V2,...`, trimmed: split at the commas outside brackets,
/// so that an array is one value (`env.render.picker_rgb=[0.88,0.88,0.88],[0.9,0.2,0.1]`).
fn sweep_values(list: &str) -> Vec<String> {
    let mut values = Vec::new();
    let (mut depth, mut start) = (0i32, 0);
    for (i, ch) in list.char_indices() {
        match ch {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth <= 0 => {
                values.push(list[start..i].trim().to_string());
                start = i + 1;
            }
            _ => {}
        }
    }
    values.push(list[start..].trim().to_string());
    values
}

/// The variants of `chosen` in some inconclusive pair of a still inconclusive finding, in
/// the study's order. A finding that one pair already decides against (not supported) needs
/// no more seeds, nor does one that is not tested.
fn undecided_variants(findings: &[report::Finding], chosen: &[Variant]) -> Vec<Variant> {
    let open: Vec<&str> = findings
        .iter()
        .filter(|f| f.verdict == report::Verdict::Inconclusive)
        .flat_map(|f| &f.comparisons)
        .filter(|c| c.verdict == report::Verdict::Inconclusive)
        .flat_map(|c| [c.a, c.b])
        .collect();
    chosen
        .iter()
        .filter(|v| open.contains(&v.id))
        .cloned()
        .collect()
}

/// The last line of `--until-decided`: each finding's verdict and the seeds it rests on.
fn decided_line(findings: &[report::Finding], undecided: &[Variant], seeds: usize) -> String {
    let verdicts: Vec<String> = findings
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut n: Vec<usize> = f
                .comparisons
                .iter()
                .flat_map(|c| [c.a_ci, c.b_ci])
                .flatten()
                .map(|ci| ci.n)
                .collect();
            n.sort_unstable();
            n.dedup();
            let n: Vec<String> = n.iter().map(usize::to_string).collect();
            let seeds = if n.is_empty() || f.verdict == report::Verdict::NotTested {
                String::new()
            } else {
                format!(" ({} seeds)", n.join("–"))
            };
            format!("finding {}: {}{seeds}", i + 1, f.verdict.label())
        })
        .collect();
    let why = if undecided.is_empty() {
        "every finding decided".to_string()
    } else {
        format!("--max-seeds {seeds} reached with pairs still inconclusive")
    };
    format!("{why}: {}", verdicts.join("; "))
}

/// Arguments of `clothwm report`.
#[derive(Args)]
pub struct ReportArgs {
    /// The run directory (written by `clothwm experiment`).
    run: PathBuf,
}

/// Runs `clothwm report`, with the report settings the run was started with; for a sweep
/// directory, each value's report and then the sweep's.
pub fn report(args: ReportArgs) -> Result<()> {
    if let Some(sweep) = SweepMeta::load(&args.run)? {
        let runs: Vec<(&String, PathBuf)> = sweep
            .values
            .iter()
            .map(|v| (v, sweep.run_dir(&args.run, v)))
            .filter(|(_, dir)| dir.join(study::rundir::RUN_JSON).is_file())
            .collect();
        for (v, dir) in &runs {
            let out = report::write_report(dir)
                .with_context(|| format!("cannot write the report of {}", dir.display()))?;
            for note in &out.notes {
                eprintln!("note: {}={v}: {note}", sweep.key);
            }
        }
        // The sweep's settings are its first run's (all values share the [report] section).
        let cfg = match runs.first() {
            Some((_, dir)) => match study::rundir::RunMeta::load(dir)? {
                Some(meta) => meta.report_config(dir)?,
                None => study::config::ReportConfig::default(),
            },
            None => study::config::ReportConfig::default(),
        };
        let out = report::write_sweep_report(&args.run, &cfg)
            .with_context(|| format!("cannot write the sweep report of {}", args.run.display()))?;
        print_report(
            &out.notes,
            [&out.index_html, &out.report_md, &out.summary_json],
        );
        return Ok(());
    }
    let out = report::write_report(&args.run)
        .with_context(|| format!("cannot write the report of {}", args.run.display()))?;
    print_report(
        &out.notes,
        [&out.index_html, &out.report_md, &out.summary_json],
    );
    Ok(())
}

/// The report's notes on stderr, its files on stdout.
fn print_report(notes: &[String], files: [&PathBuf; 3]) {
    for note in notes {
        eprintln!("note: {note}");
    }
    for f in files {
        println!("{}", f.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use report::findings::Comparison;
    use report::{Finding, FindingsBasis, Verdict};

    #[test]
    fn sweep_values_keep_arrays_whole() {
        assert_eq!(sweep_values("3, 8,16"), ["3", "8", "16"]);
        assert_eq!(
            sweep_values("[0.88,0.88,0.88], [0.9, 0.2, 0.1]"),
            ["[0.88,0.88,0.88]", "[0.9, 0.2, 0.1]"]
        );
        // An empty value stays, for the caller to refuse.
        assert_eq!(sweep_values("1,,2"), ["1", "", "2"]);
    }

    fn finding(verdict: Verdict, pairs: &[(&'static str, &'static str, Verdict)]) -> Finding {
        Finding {
            title: "",
            study: "",
            rule: String::new(),
            basis: FindingsBasis::Heldout,
            comparisons: pairs
                .iter()
                .map(|&(a, b, verdict)| Comparison {
                    basis: FindingsBasis::Heldout,
                    a,
                    b,
                    a_ci: None,
                    b_ci: None,
                    diff: None,
                    verdict,
                    seeds_needed: None,
                })
                .collect(),
            beside: Vec::new(),
            verdict,
            context: Vec::new(),
        }
    }

    #[test]
    fn seeds_go_only_to_the_open_pairs_of_open_findings() {
        use Verdict::*;
        let chosen = study::parse_variants("study").unwrap();
        let ids = |findings: &[Finding]| -> Vec<&str> {
            undecided_variants(findings, &chosen)
                .iter()
                .map(|v| v.id)
                .collect()
        };
        let findings = [
            // Decided against by one pair: its open pair needs no seeds.
            finding(
                NotSupported,
                &[
                    ("kp-wm", "rgb-wm", Inconclusive),
                    ("kp-only", "cnn", NotSupported),
                ],
            ),
            // Open: only its inconclusive pair gets seeds.
            finding(
                Inconclusive,
                &[
                    ("vae-only", "cnn", Inconclusive),
                    ("kp-only", "cnn", Supported),
                ],
            ),
            // Not tested (one controller by construction).
            finding(NotTested, &[("kp-wm", "kp-rnn-untrained", NotTested)]),
        ];
        assert_eq!(ids(&findings), ["vae-only", "cnn"]);
        assert!(ids(&findings[..1]).is_empty());
        assert!(ids(&findings[2..]).is_empty());
    }
}
