//! `plant`: the control loop of the three-process stack (simulator or hardware bridge, from
//! the config's `[plant]` table).

use clap::Parser;
use pvi::exit::Failure;
use pvi::stack::process::{process_main, ProcessArgs};
use std::process::ExitCode;

/// Runs the plant's episodes, asking the policy server for actions over iceoryx2.
#[derive(Parser)]
#[command(name = "plant", version, after_help = pvi::exit::EXIT_STATUS_HELP)]
struct Cli {
    #[command(flatten)]
    args: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    process_main("plant", &cli.args, |setup, stop| {
        let mut plant = setup
            .config
            .make_plant(setup.seed)
            .map_err(Failure::runtime)?;
        pvi::stack::plant_loop::run_plant(&setup.config, plant.as_mut(), setup.run_dir.path(), stop)
            .map(|report| report.completed)
            .map_err(Failure::runtime)
    })
}
