//! Checkpoints of a coupled run: every process writes its own state at an accepted step into
//! `OUT/checkpoints/step-<n>/<role>.bin` (serde + bincode), and a restarted process reads it
//! back (`--restart DIR`).
//!
//! A checkpoint directory is **complete** when it holds `coupler.bin`: the participants write
//! theirs when they commit step n, before they answer the coupler's AcceptStep, and the
//! coupler writes its own only after both answers. Files are written to a temporary name and
//! renamed, so a process killed while writing leaves no half file under the final name.

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// Layout version of the files; a checkpoint of another version is refused. Raised when a
/// participant's state changes its layout (bincode is not self-describing): 2 since the
/// fluid's walls keep their depths and separation distance, 3 since its settings hold the
/// LU's ordering.
pub const FORMAT: u32 = 3;

/// What every checkpoint file holds besides the state itself.
#[derive(Debug, Serialize, serde::Deserialize)]
struct Envelope<T> {
    format: u32,
    role: String,
    step: u64,
    time: f64,
    state: T,
}

/// Errors of writing or reading a checkpoint; each names the file.
#[derive(Debug)]
pub enum CheckpointError {
    Io { path: PathBuf, error: io::Error },
    Format { path: PathBuf, message: String },
}

impl std::fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CheckpointError::Io { path, error } => {
                write!(f, "checkpoint {}: {error}", path.display())
            }
            CheckpointError::Format { path, message } => {
                write!(f, "checkpoint {}: {message}", path.display())
            }
        }
    }
}

impl std::error::Error for CheckpointError {}

fn io_error(path: &Path) -> impl FnOnce(io::Error) -> CheckpointError + '_ {
    move |error| CheckpointError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// `OUT/checkpoints/step-<n>`.
pub fn directory(out: &Path, step: u64) -> PathBuf {
    out.join("checkpoints").join(format!("step-{step}"))
}

/// True when `step` is a checkpoint step of a run that checkpoints every `every` steps.
pub fn due(every: u64, step: u64) -> bool {
    every > 0 && step.is_multiple_of(every)
}

/// Writes `state` of `role` at `step` (time `time`) into `dir/<role>.bin`.
pub fn write<T: Serialize>(
    dir: &Path,
    role: &str,
    step: u64,
    time: f64,
    state: &T,
) -> Result<PathBuf, CheckpointError> {
    fs::create_dir_all(dir).map_err(io_error(dir))?;
    let path = dir.join(format!("{role}.bin"));
    let envelope = Envelope {
        format: FORMAT,
        role: role.to_string(),
        step,
        time,
        state,
    };
    let bytes =
        bincode::serde::encode_to_vec(&envelope, bincode::config::standard()).map_err(|e| {
            CheckpointError::Format {
                path: path.clone(),
                message: format!("cannot encode: {e}"),
            }
        })?;
    let partial = dir.join(format!(".{role}.bin.partial"));
    fs::write(&partial, &bytes).map_err(io_error(&partial))?;
    fs::rename(&partial, &path).map_err(io_error(&path))?;
    Ok(path)
}

/// Reads the state of `role` from `dir/<role>.bin`; returns (step, time, state).
pub fn read<T: DeserializeOwned>(dir: &Path, role: &str) -> Result<(u64, f64, T), CheckpointError> {
    let path = dir.join(format!("{role}.bin"));
    let bytes = fs::read(&path).map_err(io_error(&path))?;
    let format = |message: String| CheckpointError::Format {
        path: path.clone(),
        message,
    };
    let (envelope, _): (Envelope<T>, usize) =
        bincode::serde::decode_from_slice(&bytes, bincode::config::standard()).map_err(|e| {
            format(format!(
                "cannot decode ({e}): not a checkpoint of this version of the {role}"
            ))
        })?;
    if envelope.format != FORMAT || envelope.role != role {
        return Err(format(format!(
            "holds format {} of `{}`, expected format {FORMAT} of `{role}`",
            envelope.format, envelope.role
        )));
    }
    Ok((envelope.step, envelope.time, envelope.state))
}

/// The step of a checkpoint directory `…/step-<n>`.
pub fn step_of(dir: &Path) -> Option<u64> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("step-")?
        .parse()
        .ok()
}

/// The complete checkpoints of the run in `out` (those with `coupler.bin`), oldest first.
pub fn complete(out: &Path) -> Vec<(u64, PathBuf)> {
    let mut found: Vec<(u64, PathBuf)> = fs::read_dir(out.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("coupler.bin").is_file())
        .filter_map(|p| step_of(&p).map(|s| (s, p)))
        .collect();
    found.sort();
    found
}

/// Removes the checkpoints of `out` older than `keep_from` (steps), complete or not.
pub fn prune(out: &Path, keep_from: u64) {
    for entry in fs::read_dir(out.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
    {
        if step_of(&entry.path()).is_some_and(|s| s < keep_from) {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
}

/// Cuts a CSV output back to its header and the data rows for which `keep(row)` holds, as a
/// restart from a checkpoint does before appending (the crashed run may have written rows
/// past the checkpoint). `keep` sees the row's fields.
pub fn truncate_csv(path: &Path, keep: impl Fn(&[&str]) -> bool) -> Result<(), CheckpointError> {
    let text = match fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_error(path)(e)),
    };
    let mut lines = text.lines();
    let mut kept = String::with_capacity(text.len());
    if let Some(header) = lines.next() {
        kept.push_str(header);
        kept.push('\n');
    }
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if keep(&fields) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    fs::write(path, kept).map_err(io_error(path))
}

/// Keeps the header and the first `rows` data rows (outputs with one row per accepted step).
pub fn truncate_rows(path: &Path, rows: u64) -> Result<(), CheckpointError> {
    let counter = std::cell::Cell::new(0u64);
    truncate_csv(path, |_| {
        counter.set(counter.get() + 1);
        counter.get() <= rows
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_round_trips_and_a_wrong_role_is_refused() {
        let dir = std::env::temp_dir().join(format!("fsi-checkpoint-{}", std::process::id()));
        let state = (vec![1.0f64, f64::MIN_POSITIVE, -0.0], 7u64);
        write(&dir, "coupler", 40, 0.05, &state).unwrap();
        let (step, time, back): (u64, f64, (Vec<f64>, u64)) = read(&dir, "coupler").unwrap();
        assert_eq!((step, time), (40, 0.05));
        assert_eq!(
            back.0.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            state.0.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        std::fs::copy(dir.join("coupler.bin"), dir.join("fluid.bin")).unwrap();
        let e = read::<(Vec<f64>, u64)>(&dir, "fluid")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("expected format {FORMAT} of `fluid`")),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn csv_outputs_are_cut_back_to_the_checkpoint() {
        let path = std::env::temp_dir().join(format!("fsi-truncate-{}.csv", std::process::id()));
        std::fs::write(&path, "step,x\n1,a\n2,b\n3,c\n").unwrap();
        truncate_csv(&path, |f| f[0].parse::<u64>().unwrap() <= 2).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "step,x\n1,a\n2,b\n"
        );
        truncate_rows(&path, 1).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,x\n1,a\n");
        let _ = std::fs::remove_file(&path);
    }
}
