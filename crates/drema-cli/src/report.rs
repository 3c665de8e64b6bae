//! What every command shares: progress bars, atomic writes of small outputs, the debug-build
//! warning of the benchmarks, and the one rule that turns a command's result into its message and
//! exit status.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

/// The exit rule of every command: success is 0; any error prints `error: ` and its chain of
/// causes on stderr (a cause whose text the message already contains is not repeated) and exits
/// with status 2 — bad input (a file, a flag, a mapping) and a failed run alike, since both leave
/// nothing written (outputs are renamed into place only when complete).
pub(crate) fn exit_code(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            ExitCode::from(2)
        }
    }
}

/// An error and its causes, `outer: inner: …`, each cause once.
fn message(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

/// Benchmarks of a debug build measure the wrong thing: say so before measuring.
pub(crate) fn warn_if_debug_build() {
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: this is a debug build; benchmark a release build (cargo run --release)"
        );
    }
}

/// A bar counting `len` steps of `what` (its length may grow as events report totals).
pub(crate) fn progress(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>14} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Writes `bytes` to `path` through a temporary file in the same folder.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("out")
    ));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

/// A bar for `generate`: `prefix [====>   ] done/total <message> elapsed`.
pub(crate) fn counter(prefix: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(1);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix);
    bar
}

#[cfg(test)]
mod tests {
    use super::message;

    #[test]
    fn a_cause_the_message_already_says_is_not_repeated() {
        let inner = anyhow::anyhow!("MCAP file ended in the middle of a record");
        let outer =
            inner.context("not a readable MCAP file: MCAP file ended in the middle of a record");
        assert_eq!(
            message(&outer),
            "not a readable MCAP file: MCAP file ended in the middle of a record"
        );
        let chained = anyhow::anyhow!("no link \"tcp\"").context("the URDF for [tcp] link");
        assert_eq!(
            message(&chained),
            "the URDF for [tcp] link: no link \"tcp\""
        );
    }
}

/// The package roots of a command that reads a URDF (`--package-path`, repeatable).
#[derive(clap::Args, Clone, Debug, Default)]
pub(crate) struct PackagePaths {
    /// A folder holding ROS packages, for the URDF's `package://<package>/…` meshes (repeatable;
    /// searched before DREMA_PACKAGE_PATH, ROS_PACKAGE_PATH and AMENT_PREFIX_PATH's share/, then
    /// the URDF's own folder where it has one).
    #[arg(long = "package-path", value_name = "DIR")]
    pub(crate) package_paths: Vec<std::path::PathBuf>,
}

impl PackagePaths {
    /// A resolver over these roots, then the environment's.
    pub(crate) fn resolver(&self) -> drema_sim::robot::PackageResolver {
        drema_sim::robot::PackageResolver::new(self.package_paths.iter().cloned())
    }
}

/// The robot of a command that takes one: `--robot robot.toml` (with its `urdf`, or
/// `--robot-urdf`), and the package roots of its `package://` meshes.
#[derive(clap::Args, Clone, Debug, Default)]
pub(crate) struct RobotArgs {
    /// The robot's description (robot.toml: base, TCP, arm joints, gripper, rest, gains; see
    /// docs/simulation.md "Bring your own arm"). Default: the bundled Franka Panda.
    #[arg(long)]
    pub(crate) robot: Option<std::path::PathBuf>,
    /// The robot's URDF (default: the `urdf` the description names, relative to it).
    #[arg(long, requires = "robot")]
    pub(crate) robot_urdf: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub(crate) packages: PackagePaths,
}

impl RobotArgs {
    /// The task robot these arguments name (the bundled Panda without `--robot`), its loading
    /// notes printed to stderr.
    pub(crate) fn task_robot(
        &self,
    ) -> anyhow::Result<std::sync::Arc<drema_tasks::tasks::TaskRobot>> {
        let Some(description) = &self.robot else {
            return Ok(drema_tasks::tasks::TaskRobot::panda());
        };
        let robot = drema_tasks::tasks::TaskRobot::load(
            description,
            self.robot_urdf.as_deref(),
            &self.packages.package_paths,
        )?;
        for note in &robot.model.notes {
            eprintln!("note: {note}");
        }
        Ok(std::sync::Arc::new(robot))
    }
}
