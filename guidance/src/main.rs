//! `guidance`: flags in, a call to the launcher or the benchmark, an exit
//! code out.

mod calibrate;
mod grid;
mod issue_certs;
mod live_robot;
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
    /// Calibrate the simulated robot (or take a real robot's calibration,
    /// --robot ros2), then run the loop on the targets until every one is
    /// done (or the duration), and report.
    Run(Box<run::RunArgs>),
    /// Calibrate a real robot (--robot ros2) through its driver and a live
    /// tracker: rotation sweeps at several translations and the needle at
    /// several depths, driven and recorded, then `registration calibrate`.
    Calibrate(calibrate::CalibrateArgs),
    /// Benchmark the pipeline's latency over iceoryx2, crossbeam, Unix sockets
    /// and TCP, side by side in one run.
    Bench(bench::command::BenchArgs),
    /// `run` over a grid of tracking rate × latency, once per servo, through
    /// the real processes: converged, time to converge, true error and
    /// overshoot per cell.
    Grid(grid::GridArgs),
    /// Draw a sweep of the control path's cost (the panels
    /// `scripts/control-path-sweep` writes) as an SVG.
    PlotSweep(bench::command::PlotSweepArgs),
    /// Certificates for OpenIGTLink over TLS: a CA, the robot's server
    /// certificate and one per operator and viewer (EC P-256), with a
    /// stunnel client configuration for each client's computer.
    Certs(issue_certs::CertsArgs),
    /// One stage of the benchmark as a process (started by `bench`).
    #[command(hide = true)]
    BenchStage(bench::command::StageArgs),
}

/// Exit status of a run in which a process did not end cleanly.
const EXIT_UNCLEAN: u8 = 2;

fn main() -> std::process::ExitCode {
    let result = match Cli::parse().command {
        Cmd::Run(args) => run::run(&args),
        Cmd::Calibrate(args) => calibrate::calibrate(&args).map(|()| true),
        Cmd::Bench(args) => bench::command::bench(&args).map(|()| true),
        Cmd::Grid(args) => grid::grid(&args).map(|()| true),
        Cmd::PlotSweep(args) => bench::command::plot_sweep(&args).map(|()| true),
        Cmd::Certs(args) => issue_certs::issue_certs(&args).map(|()| true),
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
