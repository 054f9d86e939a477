//! `learner`: the learner service of the three-process stack.

use clap::Parser;
use pvi::exit::Failure;
use pvi::stack::process::{process_main, ProcessArgs};
use std::process::ExitCode;

/// Learns from the plant's transitions and publishes models over iceoryx2 until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "learner", version, after_help = pvi::exit::EXIT_STATUS_HELP)]
struct Cli {
    #[command(flatten)]
    args: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    process_main("learner", &cli.args, |setup, stop| {
        pvi::stack::learner_service::run_learner(&setup.config, setup.seed, &setup.run_dir, stop)
            .map(|_| true)
            .map_err(Failure::runtime)
    })
}
