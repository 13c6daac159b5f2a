//! The `clothwm` command line: argument parsing, then a call into the library crates.

mod bench_cmd;
mod cluster;
mod collect_cmd;
mod env_cmd;
mod study_cmd;
mod train_cmd;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use study::Config;
use study::config::Source;

/// clothwm: sample-efficient robot learning with structured world models, on folding a
/// cloth in half with two grippers.
#[derive(Parser)]
#[command(name = "clothwm", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The ClothFold environment: run episodes, measure speed.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Collect a dataset of rollouts (.npz, World Models layout) with a built-in policy.
    Collect(collect_cmd::CollectArgs),
    /// Run the study: train the variants, record metrics and pictures, write the report
    /// (with no arguments: the `quick` preset, all seven variants, into runs/quick).
    Experiment(study_cmd::ExperimentArgs),
    /// Write the report (report.md, index.html, figures) of a run directory.
    Report(study_cmd::ReportArgs),
    /// Train one model on its own: V (vae), M (mdrnn) or C (controller, CMA-ES in the env).
    #[command(subcommand)]
    Train(train_cmd::TrainCommand),
    /// Measure throughputs (models: V, M and C).
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
    /// Show the configuration a preset or file gives, with every default filled in.
    Config {
        #[command(flatten)]
        source: ConfigArgs,
    },
}

/// Where the configuration comes from.
#[derive(Args, Clone, Debug)]
pub struct ConfigArgs {
    /// A preset shipped with clothwm: smoke (seconds, for tests), quick (minutes on a
    /// laptop), paper (the study's numbers), paper-variations (paper on SoftGym's 1 000
    /// cloth variations), decide (quick's study with seeds added until findings 1 and 2
    /// are decided, at most about 2 h) or decide-pixels (V trained to draw the pickers, for
    /// a sweep of the picker colour).
    #[arg(long, value_name = "NAME", conflicts_with = "config")]
    preset: Option<String>,
    /// A TOML config file; keys not given take their documented defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Cloth resolution as particles along x and z, e.g. 96x58 (SoftGym's); overrides the
    /// config's spacing.
    #[arg(long, value_name = "NXxNZ", value_parser = parse_grid)]
    cloth: Option<[usize; 2]>,
    /// Set one config value after loading it, e.g. `--set cmaes.sigma0=0.5` (repeatable;
    /// any dotted key of `clothwm config`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

impl ConfigArgs {
    /// Loads the configuration these arguments name (the built-in defaults when they name
    /// no preset or file).
    pub fn load(&self) -> Result<Config> {
        self.load_or(Source::Defaults).map(|(_, config)| config)
    }

    /// Loads the configuration these arguments name, `default` when they name no preset or
    /// file, with its name (the preset's, or the file's path) for the run to record.
    pub fn load_or(&self, default: Source) -> Result<(String, Config)> {
        let source = Source::of(self.preset.as_deref(), self.config.as_deref(), default)?;
        let mut config = Config::from_source(&source)?;
        if let Some(grid) = self.cloth {
            config.env.sim.cloth.grid = Some(grid);
        }
        for set in &self.sets {
            let (key, value) = study_cmd::key_value(set, "--set")?;
            config.set(&key, &value)?;
        }
        Ok((source.name(), config))
    }
}

fn parse_grid(s: &str) -> Result<[usize; 2], String> {
    let err = || format!("`{s}` is not a grid size; write it as NXxNZ, e.g. 96x58");
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(err)?;
    let nx: usize = a.trim().parse().map_err(|_| err())?;
    let nz: usize = b.trim().parse().map_err(|_| err())?;
    if nx < 2 || nz < 2 {
        return Err(format!(
            "`{s}`: the cloth needs at least 2 particles per side"
        ));
    }
    Ok([nx, nz])
}

/// A bar of `len` steps drawn as `template` (indicatif's) says, filled with `=> `.
pub fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    indicatif::ProgressBar::new(len).with_style(
        indicatif::ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    )
}

/// Prints a command's result: one JSON object with `--json`, else what `human` prints.
pub fn print_result<S: serde::Serialize>(
    json: bool,
    result: &S,
    human: impl FnOnce(&S),
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(result)?);
    } else {
        human(result);
    }
    Ok(())
}

/// Runs `f` on a rayon pool of `threads` threads (all cores when `None`).
pub fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        builder = builder.num_threads(n);
    }
    let pool = builder.build().context("cannot start the thread pool")?;
    Ok(pool.install(f))
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Collect(args) => collect_cmd::run(args),
        Command::Experiment(args) => study_cmd::experiment(args),
        Command::Report(args) => study_cmd::report(args),
        Command::Train(cmd) => train_cmd::run(cmd),
        Command::Bench(cmd) => bench_cmd::run(cmd),
        Command::Config { source } => source.load().map(|c| print!("{}", c.to_toml())),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
