//! `fsi-scene`: checks a scene once for a whole run, writes the resolved scene, and prints
//! the scene-file reference.

use clap::{Parser, Subcommand};
use protocol::scene::{Scene, reference};
use std::path::PathBuf;
use std::process::ExitCode;

/// Scene files of the SPH–FEM co-simulation: validation, resolution, reference.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Validates SCENE with its overrides and prints the kind of run it asks for
    /// (`coupled`, `fluid-only` or `structure-only`); with `--write`, also writes the
    /// resolved scene (every key, defaults filled in, overrides applied) to FILE.
    Check {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Override a scene value, e.g. `--set time.end=0.1` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Where to write the resolved scene.
        #[arg(long, value_name = "FILE")]
        write: Option<PathBuf>,
    },
    /// Prints the reference of every scene key (Markdown; the content of SCENES.md).
    Keys,
    /// Prints the JSON Schema of a scene file.
    Schema,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("fsi-scene: error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<(), String> {
    match args.command {
        Command::Check {
            scene,
            overrides,
            write,
        } => {
            let loaded = Scene::load(&scene, &overrides).map_err(|e| e.to_string())?;
            let kind = loaded.kind().map_err(|e| e.to_string())?;
            if let Some(file) = write {
                std::fs::write(&file, loaded.resolved_toml(&overrides)).map_err(|e| {
                    format!("cannot write the resolved scene {}: {e}", file.display())
                })?;
            }
            println!("{kind}");
        }
        Command::Keys => print!("{}", reference::markdown()),
        Command::Schema => println!("{}", reference::json_schema()),
    }
    Ok(())
}
