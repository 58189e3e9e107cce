//! Command-line options and logging shared by the three executables.

use crate::scene::{Scene, SceneError};
use clap::Args;
use std::path::PathBuf;

/// Options every executable takes.
#[derive(Debug, Clone, Args)]
pub struct CommonArgs {
    /// Scene file (TOML).
    #[arg(long, value_name = "FILE")]
    pub scene: PathBuf,
    /// Override a scene value, e.g. `--set time.end=0.1` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Output directory (default: the scene's `output.directory`, else `out/<scene name>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run id shared by the three processes of one run; names the shared-memory services.
    #[arg(long, value_name = "ID", env = "FSI_RUN_ID")]
    pub run_id: Option<String>,
    /// Resume from the checkpoint directory DIR (`OUT/checkpoints/step-<n>`) instead of the
    /// scene's initial state; outputs after step n are cut off and then appended to.
    #[arg(long, value_name = "DIR")]
    pub restart: Option<PathBuf>,
}

impl CommonArgs {
    /// Loads and validates the scene with the overrides.
    pub fn load_scene(&self) -> Result<Scene, SceneError> {
        Scene::load(&self.scene, &self.overrides)
    }

    /// The output directory: `--out`, else the scene's.
    pub fn output_directory(&self, scene: &Scene) -> PathBuf {
        self.out.clone().unwrap_or_else(|| scene.output_directory())
    }

    /// The run id, or an error telling how to give one.
    pub fn require_run_id(&self) -> Result<&str, String> {
        self.run_id
            .as_deref()
            .ok_or_else(|| "a coupled run needs --run-id ID (or FSI_RUN_ID)".to_string())
    }
}

/// Logs to stderr through `tracing`; `RUST_LOG` overrides the default level `info`. Every
/// line carries the process role so that the three interleaved logs can be told apart.
/// Colours only on a terminal (and not with `NO_COLOR` set): the run script's `*.log`
/// files and anything piped stay plain text.
pub fn init_logging(role: &str) {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(colour)
        .with_writer(std::io::stderr)
        .with_target(false)
        .compact()
        .try_init();
    tracing::debug!(role, "logging initialised");
}

/// The body of an executable's `main`: sets up logging for `role`, runs `body`, and turns its
/// outcome into the exit status. An error is logged and printed as `<program>: error: …`
/// (with its causes, for `anyhow` errors) and exits with status 1.
pub fn run_main<E: std::fmt::Display>(
    program: &str,
    role: &str,
    body: impl FnOnce() -> Result<(), E>,
) -> std::process::ExitCode {
    init_logging(role);
    match body() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            eprintln!("{program}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
