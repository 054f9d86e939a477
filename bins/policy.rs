//! `policy`: the policy server of the three-process stack.

use clap::Parser;
use pvi::stack::process::{stop_on_signals, ProcessArgs};
use std::process::ExitCode;

/// Answers action queries over iceoryx2 until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "policy", version)]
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
        pvi::stack::policy_server::run_policy_server(
            &setup.config,
            setup.seed,
            &setup.run_dir,
            &stop,
        )
        .map_err(|e| e.to_string())
    })();
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("policy: {message}");
            ExitCode::FAILURE
        }
    }
}
