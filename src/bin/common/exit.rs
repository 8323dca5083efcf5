//! How a binary ends: its error printed with the chain of causes, and the exit status (1 for an
//! error, 3 for a stop at a kill test's fault-injection point), shared by `opal-build` and
//! `opal-train` (`#[path]` module).

use std::process::ExitCode;

/// The exit status of a stop at a fault-injection point, as the kill tests expect.
const INTERRUPTED: u8 = 3;

/// Print `result`'s error, if any, as `tool: error: …`, and the status to exit with.
pub fn exit(tool: &str, result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if matches!(e.downcast_ref::<opal::Error>(), Some(opal::Error::Interrupted(_))) => {
            eprintln!("{tool}: {e:#}");
            ExitCode::from(INTERRUPTED)
        }
        Err(e) => {
            eprintln!("{tool}: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
