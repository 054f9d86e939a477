//! What every stack binary shares: its command line, config loading, and a stop flag raised by
//! SIGTERM or SIGINT.

use crate::config::ConfigError;
use crate::exit::Failure;
use crate::learn::RunConfig;
use crate::run_dir::RunDir;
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
    /// The run folder (created if it was missing; shared with the stack's other processes).
    pub run_dir: RunDir,
}

impl ProcessArgs {
    /// Loads the config (with the overrides) and checks the whole of it
    /// ([`super::check::check_run_config`]); returns it with the seed (`--seed`, else
    /// `episodes.seed`).
    pub fn load(&self) -> Result<(RunConfig, u64), ConfigError> {
        let config = super::check::load_run_config(&self.config, &self.overrides)?;
        let seed = self.seed.unwrap_or(config.episodes.seed);
        Ok((config, seed))
    }

    /// Loads and validates the config and creates the run folder.
    pub fn setup(&self) -> Result<ProcessSetup, Failure> {
        let (config, seed) = self.load()?;
        let run_dir = self.run_dir.clone().unwrap_or_else(|| {
            PathBuf::from("runs").join(format!(
                "stack-{}",
                config.stack.ipc.prefix.replace('/', "-")
            ))
        });
        let run_dir = RunDir::open(&run_dir)?;
        Ok(ProcessSetup {
            config,
            seed,
            run_dir,
        })
    }
}

/// The `main` of a stack binary: quiets iceoryx2's default-config warning, loads the setup,
/// installs the stop flag, runs `body`, and turns its outcome into an exit code with the
/// error (prefixed by `name`) on stderr: 2 for a bad config or run folder, 1 when `body`
/// fails ([`crate::exit`]). `body` returns whether the process finished its job.
pub fn process_main(
    name: &str,
    args: &ProcessArgs,
    body: impl FnOnce(&ProcessSetup, &AtomicBool) -> Result<bool, Failure>,
) -> std::process::ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let result = args.setup().and_then(|setup| {
        let stop = stop_on_signals().map_err(Failure::runtime)?;
        body(&setup, &stop)
    });
    match result {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("{name}: stopped before the end of the run");
            std::process::ExitCode::from(crate::exit::EXIT_FAILURE)
        }
        Err(failure) => failure.report(name),
    }
}

/// A signal handler could not be installed.
#[derive(Debug, thiserror::Error)]
#[error("cannot handle signal {signal}: {source}")]
pub struct SignalError {
    /// The signal number.
    pub signal: i32,
    /// The system's error.
    #[source]
    pub source: std::io::Error,
}

/// A flag that SIGTERM, SIGINT and SIGHUP raise.
///
/// When the signal comes because the parent died (a child of `pvi run` gets SIGTERM then, see
/// [`stop_with_parent`]) or the terminal hung up, the output is gone: standard output and error
/// are pointed at `/dev/null` first, so that the messages of the clean shutdown cannot fail
/// (`println!` panics on a closed pipe); the files of the run folder are written as usual.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, SignalError> {
    let flag = Arc::new(AtomicBool::new(false));
    // SAFETY: getppid has no preconditions.
    let parent = unsafe { libc::getppid() };
    // SAFETY: a C string literal; the descriptor stays open for the life of the process.
    let null = unsafe { libc::open(c"/dev/null".as_ptr(), libc::O_WRONLY | libc::O_CLOEXEC) };
    for signal in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGHUP,
    ] {
        if null >= 0 {
            // SAFETY: the action only calls getppid and dup2, which are async-signal-safe.
            unsafe {
                signal_hook::low_level::register(signal, move || {
                    // SIGHUP: the terminal is gone.
                    if signal == libc::SIGHUP || libc::getppid() != parent {
                        libc::dup2(null, libc::STDOUT_FILENO);
                        libc::dup2(null, libc::STDERR_FILENO);
                    }
                })
            }
            .map_err(|source| SignalError { signal, source })?;
        }
        signal_hook::flag::register(signal, Arc::clone(&flag))
            .map_err(|source| SignalError { signal, source })?;
    }
    Ok(flag)
}

/// Arranges for the child `command` will start to get SIGTERM when this process dies, however
/// it dies (Linux; elsewhere a no-op), so that a killed `pvi run` does not leave a plant running.
pub fn stop_with_parent(command: &mut std::process::Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: getpid has no preconditions.
        let parent = unsafe { libc::getpid() };
        // SAFETY: between fork and exec the closure calls only prctl, getppid and raise, which
        // are async-signal-safe, and allocates nothing.
        unsafe {
            command.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before the prctl took effect.
                if libc::getppid() != parent {
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = command;
}
