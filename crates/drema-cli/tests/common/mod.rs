//! What every CLI test needs: the built `drema-cli` and a run that must succeed.

#![allow(dead_code)] // each test binary uses its own subset

use std::process::{Command, Output};

/// The `drema-cli` binary cargo built for these tests.
pub fn cli() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drema-cli"))
}

/// Runs `cmd`, failing the test with its stderr unless it exits successfully.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("drema-cli runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}
