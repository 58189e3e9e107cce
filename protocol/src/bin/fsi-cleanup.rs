//! `fsi-cleanup RUN_ID`: removes what dead processes of a run left in shared memory.
//!
//! A process that dies is cleaned up by its surviving peers; one killed after both had left
//! (e.g. during Finish) has no survivor, and a service whose last user was killed while it
//! closed the service belongs to no node at all. `scripts/run` calls this after every run. Prints
//! what it removed (nothing if nothing was stale); exits 1 if something could not be removed.

use std::process::ExitCode;

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let (Some(run_id), None) = (args.next(), args.next()) else {
        eprintln!("usage: fsi-cleanup RUN_ID");
        return ExitCode::from(2);
    };
    let (removed, failed) = protocol::transport::remove_stale_nodes_of_run(&run_id);
    if !removed.is_empty() {
        eprintln!(
            "fsi-cleanup: removed what dead processes of run `{run_id}` left ({} node(s) or service(s)): {}",
            removed.len(),
            removed.join(", ")
        );
    }
    // A node without a name (its creation was interrupted) cannot always be removed by
    // iceoryx2 0.10; it holds no shared memory, only marker files, and is not this run's alone.
    let (unnamed, failed): (Vec<_>, Vec<_>) = failed
        .into_iter()
        .partition(|name| !name.starts_with("fsi-"));
    if !unnamed.is_empty() {
        eprintln!(
            "fsi-cleanup: {} half-created node(s) without a name left marker files that iceoryx2 cannot remove (no shared memory)",
            unnamed.len()
        );
    }
    if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        eprintln!(
            "fsi-cleanup: could not remove the stale resources of {} (permissions?)",
            failed.join(", ")
        );
        ExitCode::FAILURE
    }
}
