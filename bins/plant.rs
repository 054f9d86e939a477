//! `plant`: the control loop of the three-process stack (simulator or hardware bridge, from
//! the config's `[plant]` table).

use clap::Parser;
use pvi::stack::process::{stop_on_signals, ProcessArgs};
use std::process::ExitCode;

/// Runs the plant's episodes, asking the policy server for actions over iceoryx2.
#[derive(Parser)]
#[command(name = "plant", version)]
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
        let mut plant = setup
            .config
            .make_plant(setup.seed)
            .map_err(|e| e.to_string())?;
        pvi::stack::plant_loop::run_plant(&setup.config, plant.as_mut(), &setup.run_dir, &stop)
            .map_err(|e| e.to_string())
    })();
    match result {
        Ok(report) if report.completed => ExitCode::SUCCESS,
        Ok(_) => {
            eprintln!("plant: stopped before the last episode");
            ExitCode::FAILURE
        }
        Err(message) => {
            eprintln!("plant: {message}");
            ExitCode::FAILURE
        }
    }
}
