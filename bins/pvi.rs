//! `pvi`: the front command. Subcommands fit models offline and (later) run the learner.

use clap::{Parser, Subcommand};
use pvi::data::transitions::read_csv;
use pvi::dynamics::{DynamicsFitConfig, DynamicsModel};
use pvi::model::LearnedModel;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "pvi",
    version,
    about = "Probabilistic Value Iteration: learn to control a plant from a few trials"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fit the dynamics GPs on a transitions CSV (columns s0.., a0.., n0..) and write the model.
    Fit {
        /// Transitions file, in the format `pvi learn` writes.
        #[arg(long)]
        transitions: PathBuf,
        /// Where to write the model (JSON).
        #[arg(long)]
        out: PathBuf,
        /// Random restarts of the likelihood maximisation per state dimension.
        #[arg(long, default_value_t = 4)]
        restarts: usize,
        /// Seed of the random restarts.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fit {
            transitions,
            out,
            restarts,
            seed,
        } => fit(&transitions, &out, restarts, seed),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("pvi: {message}");
            ExitCode::FAILURE
        }
    }
}

fn fit(
    transitions: &std::path::Path,
    out: &std::path::Path,
    restarts: usize,
    seed: u64,
) -> Result<(), String> {
    let data = read_csv(transitions).map_err(|e| e.to_string())?;
    let config = DynamicsFitConfig {
        restarts,
        seed,
        ..Default::default()
    };
    let started = std::time::Instant::now();
    let dynamics = DynamicsModel::fit(&data, &config).map_err(|e| {
        format!(
            "{}: fitting the dynamics failed: {e}",
            transitions.display()
        )
    })?;
    let seconds = started.elapsed().as_secs_f64();
    let model = LearnedModel {
        version: 0,
        dynamics,
        policy: None,
    };
    model.save_json(out).map_err(|e| e.to_string())?;
    println!(
        "fitted {} state dimensions on {} transitions ({} inputs) in {seconds:.2} s -> {}",
        data.state_dim(),
        data.len(),
        data.state_dim() + data.action_dim(),
        out.display()
    );
    println!(
        "{:>4}  {:>14}  {:>11}  {:>11}  lengthscales (states, then actions)",
        "dim", "log marg. lik.", "signal_std", "noise_std"
    );
    for (j, gp) in model.dynamics.gps().iter().enumerate() {
        let h = gp.hyperparameters();
        let ls: Vec<String> = h.lengthscales.iter().map(|l| format!("{l:.4e}")).collect();
        println!(
            "{j:>4}  {:>14.4}  {:>11.4e}  {:>11.4e}  {}",
            gp.log_marginal_likelihood(),
            h.signal_std,
            h.noise_std,
            ls.join(" ")
        );
    }
    Ok(())
}
