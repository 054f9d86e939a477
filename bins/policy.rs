//! `policy`: the policy server of the three-process stack.

use clap::Parser;
use pvi::exit::Failure;
use pvi::stack::process::{process_main, ProcessArgs};
use std::process::ExitCode;

/// Answers action queries over iceoryx2 until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "policy", version, after_help = pvi::exit::EXIT_STATUS_HELP)]
struct Cli {
    #[command(flatten)]
    args: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    process_main("policy", &cli.args, |setup, stop| {
        pvi::stack::policy_server::run_policy_server(
            &setup.config,
            setup.seed,
            &setup.run_dir,
            stop,
        )
        .map(|_| true)
        .map_err(Failure::runtime)
    })
}
