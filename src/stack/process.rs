//! What every stack binary shares: its command line, config loading, and a stop flag raised by
//! SIGTERM or SIGINT.

use crate::learn::RunConfig;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The command line of `plant`, `learner`, `policy`, `pvi learn` and `pvi run`.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Run config (TOML), e.g. config/robotino.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Seed (overrides episodes.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override a config key: `--set stack.ipc.prefix=bench` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run folder (for `plant`, `learner` and `policy`, which must share it: default
    /// runs/stack-<service prefix>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

/// A loaded process configuration.
#[derive(Debug, Clone)]
pub struct ProcessSetup {
    /// The run config.
    pub config: RunConfig,
    /// The seed.
    pub seed: u64,
    /// The run folder (created).
    pub run_dir: PathBuf,
}

impl ProcessArgs {
    /// Loads and validates the config and creates the run folder.
    pub fn setup(&self) -> Result<ProcessSetup, String> {
        let config: RunConfig =
            crate::config::load(&self.config, &self.overrides).map_err(|e| e.to_string())?;
        let seed = self.seed.unwrap_or(config.episodes.seed);
        let run_dir = self.run_dir.clone().unwrap_or_else(|| {
            PathBuf::from("runs").join(format!(
                "stack-{}",
                config.stack.ipc.prefix.replace('/', "-")
            ))
        });
        std::fs::create_dir_all(&run_dir).map_err(|e| format!("{}: {e}", run_dir.display()))?;
        Ok(ProcessSetup {
            config,
            seed,
            run_dir,
        })
    }
}

/// The `main` of a stack binary: quiets iceoryx2's default-config warning, loads the setup,
/// installs the stop flag, runs `body`, and turns its outcome into an exit code with the
/// error (prefixed by `name`) on stderr. `body` returns whether the process finished its job.
pub fn process_main(
    name: &str,
    args: &ProcessArgs,
    body: impl FnOnce(&ProcessSetup, &AtomicBool) -> Result<bool, String>,
) -> std::process::ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let result = args
        .setup()
        .and_then(|setup| stop_on_signals().and_then(|stop| body(&setup, &stop)));
    match result {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("{name}: stopped before the end of the run");
            std::process::ExitCode::FAILURE
        }
        Err(message) => {
            eprintln!("{name}: {message}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// A flag that SIGTERM and SIGINT raise.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, String> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, Arc::clone(&flag))
            .map_err(|e| format!("cannot handle signal {signal}: {e}"))?;
    }
    Ok(flag)
}
