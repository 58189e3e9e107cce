//! Fluid half of the linear added-mass model (see `fsi_tests::model`), as a participant.

use clap::Parser;
use fsi_tests::model::ModelFluid;
use protocol::cli::run_main;
use protocol::{ConnectOptions, PROTOCOL_VERSION, Timeouts, drive_fluid};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Parser)]
struct Args {
    #[arg(long, env = "FSI_RUN_ID")]
    run_id: String,
    /// Load per component (N).
    #[arg(long, default_value_t = 1.0)]
    load: f64,
    /// Added mass of the first component (kg).
    #[arg(long, default_value_t = 5.0)]
    added_mass_min: f64,
    /// Added mass of the last component (kg); equal to the minimum by default.
    #[arg(long)]
    added_mass_max: Option<f64>,
    /// Refuse a declaration with another particle count.
    #[arg(long)]
    expect_count: Option<usize>,
    #[arg(long, default_value_t = PROTOCOL_VERSION)]
    protocol_version: u32,
    #[arg(long, default_value_t = 20.0)]
    startup_timeout: f64,
    /// Busy-wait this many microseconds in every iteration (a stand-in for compute).
    #[arg(long, default_value_t = 0)]
    busy_microseconds: u64,
}

fn main() -> ExitCode {
    run_main("model-fluid", "model-fluid", || run(Args::parse()))
}

fn run(args: Args) -> Result<(), protocol::DriverError> {
    let mut model = ModelFluid::new(
        args.load,
        args.added_mass_min,
        args.added_mass_max.unwrap_or(args.added_mass_min),
    );
    model.expect_count = args.expect_count;
    model.busy = Duration::from_micros(args.busy_microseconds);
    let mut options = ConnectOptions::new(
        &args.run_id,
        Timeouts {
            startup: Duration::from_secs_f64(args.startup_timeout),
            ..Timeouts::default()
        },
    );
    options.protocol_version = args.protocol_version;
    drive_fluid(&options, &mut model)?.log();
    Ok(())
}
