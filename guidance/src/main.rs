//! `guidance`: flags in, a call to the launcher or the benchmark, an exit
//! code out.

mod grid;
mod run;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "guidance",
    version,
    about = "needle-bridge: the guidance loop, end to end"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Calibrate the simulated robot, then run the loop on the targets until
    /// every one is done (or the duration), and report.
    Run(run::RunArgs),
    /// Benchmark the pipeline's latency over iceoryx2, crossbeam, Unix sockets
    /// and TCP, side by side in one run.
    Bench(bench::command::BenchArgs),
    /// `run` over a grid of tracking rate × latency, once per servo, through
    /// the real processes: converged, time to converge, true error and
    /// overshoot per cell.
    Grid(grid::GridArgs),
    /// One stage of the benchmark as a process (started by `bench`).
    #[command(hide = true)]
    BenchStage(bench::command::StageArgs),
}

/// Exit status of a run in which a process did not end cleanly.
const EXIT_UNCLEAN: u8 = 2;

fn main() -> std::process::ExitCode {
    let result = match Cli::parse().command {
        Cmd::Run(args) => run::run(&args),
        Cmd::Bench(args) => bench::command::bench(&args).map(|()| true),
        Cmd::Grid(args) => grid::grid(&args).map(|()| true),
        Cmd::BenchStage(args) => bench::command::stage_process(&args).map(|()| true),
    };
    match result {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::from(EXIT_UNCLEAN),
        Err(e) => {
            eprintln!("guidance: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
