//! Structure half of the linear added-mass model (see `fsi_tests::model`), as a participant.

use clap::Parser;
use fsi_tests::model::ModelStructure;
use protocol::cli::run_main;
use protocol::{ConnectOptions, PROTOCOL_VERSION, Timeouts, drive_structure};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Parser)]
struct Args {
    #[arg(long, env = "FSI_RUN_ID")]
    run_id: String,
    #[arg(long, default_value_t = 50)]
    count: usize,
    #[arg(long, default_value_t = 2)]
    dimension: usize,
    /// Mass per component (kg).
    #[arg(long, default_value_t = 1.0)]
    mass: f64,
    /// Stiffness per component (N/m).
    #[arg(long, default_value_t = 1000.0)]
    stiffness: f64,
    /// Announce this protocol version (to test refusal).
    #[arg(long, default_value_t = PROTOCOL_VERSION)]
    protocol_version: u32,
    /// Return a NaN velocity at this step (to test the non-finite check).
    #[arg(long)]
    poison_step: Option<u64>,
    #[arg(long, default_value_t = 20.0)]
    startup_timeout: f64,
}

fn main() -> ExitCode {
    run_main("model-structure", "model-structure", || run(Args::parse()))
}

fn run(args: Args) -> Result<(), protocol::DriverError> {
    let mut model = ModelStructure::new(args.dimension, args.count, args.mass, args.stiffness);
    model.poison_step = args.poison_step;
    let mut options = ConnectOptions::new(
        &args.run_id,
        Timeouts {
            startup: Duration::from_secs_f64(args.startup_timeout),
            ..Timeouts::default()
        },
    );
    options.protocol_version = args.protocol_version;
    drive_structure(&options, &mut model)?.log();
    Ok(())
}
