//! `learner`: the learner service of the three-process stack.

use clap::Parser;
use pvi::stack::process::{stop_on_signals, ProcessArgs};
use std::process::ExitCode;

/// Learns from the plant's transitions and publishes models over iceoryx2 until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "learner", version)]
struct Cli {
    #[command(flatten)]
    args: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // iceoryx2 warns that it runs on its default config; errors still show.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let result = (|| {
        let setup = cli.args.setup()?;
        let stop = stop_on_signals()?;
        pvi::stack::learner_service::run_learner(&setup.config, setup.seed, &setup.run_dir, &stop)
            .map_err(|e| e.to_string())
    })();
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("learner: {message}");
            ExitCode::FAILURE
        }
    }
}
