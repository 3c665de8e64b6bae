//! The packages built into drema: `drema_panda`, the bundled Panda's visual meshes
//! (`assets/drema_panda/`, written by `assets/make_panda_meshes.py` from franka_description's
//! meshes), embedded in the binary so that the default robot needs no files. Mesh loaders
//! (mesh-loader, rapier3d-urdf) and the world save read meshes from paths, so the package is
//! written once to a cache folder named by its content hash and resolved there like any other
//! `package://` root.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::SimError;

/// The name of the built-in package of the bundled Panda's meshes.
pub const PANDA_PACKAGE: &str = "drema_panda";

macro_rules! embedded {
    ($($name:literal),* $(,)?) => {
        &[$(($name, include_bytes!(concat!("../../assets/drema_panda/", $name)))),*]
    };
}

/// `(path inside the package, contents)` of every file of `drema_panda`.
static FILES: &[(&str, &[u8])] = embedded!(
    "NOTICE",
    "meshes/link0.obj",
    "meshes/link0.mtl",
    "meshes/link1.obj",
    "meshes/link1.mtl",
    "meshes/link2.obj",
    "meshes/link2.mtl",
    "meshes/link3.obj",
    "meshes/link3.mtl",
    "meshes/link4.obj",
    "meshes/link4.mtl",
    "meshes/link5.obj",
    "meshes/link5.mtl",
    "meshes/link6.obj",
    "meshes/link6.mtl",
    "meshes/link7.obj",
    "meshes/link7.mtl",
    "meshes/hand.obj",
    "meshes/hand.mtl",
    "meshes/finger.obj",
    "meshes/finger.mtl",
);

/// FNV-1a over every file's path and contents: the cache folder's name, so that a new drema
/// never reads an older drema's meshes.
fn content_hash() -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, bytes) in FILES {
        for b in name.bytes().chain([0]).chain(bytes.iter().copied()) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// Where built-in packages are written: `DREMA_CACHE_DIR`, else `$XDG_CACHE_HOME/drema`, else
/// `~/.cache/drema`, else the system's temporary folder.
fn cache_dirs() -> Vec<PathBuf> {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    let mut out = Vec::new();
    if let Some(d) = env("DREMA_CACHE_DIR") {
        out.push(d);
    }
    if let Some(d) = env("XDG_CACHE_HOME") {
        out.push(d.join("drema"));
    }
    if let Some(d) = env("HOME") {
        out.push(d.join(".cache").join("drema"));
    }
    out.push(std::env::temp_dir().join("drema-cache"));
    out
}

/// Whether `root` holds every file of the package with its embedded length.
fn complete(root: &Path) -> bool {
    FILES.iter().all(|(name, bytes)| {
        std::fs::metadata(root.join(PANDA_PACKAGE).join(name))
            .is_ok_and(|m| m.is_file() && m.len() == bytes.len() as u64)
    })
}

/// Writes the package under `dir/builtin-<hash>/` (staged in a sibling folder, then renamed,
/// so a killed run leaves no half-written package; a staging folder of a killed run is
/// removed by the next). Returns the root holding `drema_panda/`.
fn materialise(dir: &Path, hash: u64) -> std::io::Result<PathBuf> {
    let root = dir.join(format!("builtin-{hash:016x}"));
    if complete(&root) {
        return Ok(root);
    }
    std::fs::create_dir_all(dir)?;
    let stage_prefix = format!(".builtin-{hash:016x}.");
    for entry in std::fs::read_dir(dir)?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        // Another process's staging folder younger than a minute may still be in use.
        let old = entry
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age.as_secs() > 60);
        if name.starts_with(&stage_prefix) && old {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let stage = dir.join(format!("{stage_prefix}{}-{nanos}", std::process::id()));
    for (name, bytes) in FILES {
        let file = stage.join(PANDA_PACKAGE).join(name);
        std::fs::create_dir_all(file.parent().expect("a file in a folder"))?;
        std::fs::write(&file, bytes)?;
    }
    if root.exists() && !complete(&root) {
        // A damaged copy (files removed or cut short by hand): replace it.
        let _ = std::fs::remove_dir_all(&root);
    }
    match std::fs::rename(&stage, &root) {
        Ok(()) => Ok(root),
        // Another process renamed its copy first: theirs is as good as ours.
        Err(_) if complete(&root) => {
            let _ = std::fs::remove_dir_all(&stage);
            Ok(root)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&stage);
            Err(e)
        }
    }
}

/// The folder holding the built-in packages (`<root>/drema_panda/…`), written on first use
/// into the first cache folder that takes it.
pub(crate) fn root() -> Result<&'static Path, SimError> {
    static ROOT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let found = ROOT.get_or_init(|| {
        let hash = content_hash();
        let mut failures = Vec::new();
        for dir in cache_dirs() {
            match materialise(&dir, hash) {
                Ok(root) => return Ok(root),
                Err(e) => failures.push(format!("{}: {e}", dir.display())),
            }
        }
        Err(failures.join("; "))
    });
    match found {
        Ok(root) => Ok(root.as_path()),
        Err(problem) => Err(SimError::Urdf {
            file: format!("package://{PANDA_PACKAGE}"),
            problem: format!(
                "the built-in meshes could not be written to any cache folder (set \
                 DREMA_CACHE_DIR to a writable one): {problem}"
            ),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_package_is_written_whole_and_a_damaged_copy_is_replaced() {
        let dir = std::env::temp_dir().join(format!("drema-builtin-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let hash = content_hash();
        let root = materialise(&dir, hash).unwrap();
        assert!(complete(&root));
        let link1 = root.join(PANDA_PACKAGE).join("meshes/link1.obj");
        assert_eq!(
            std::fs::read(&link1).unwrap(),
            FILES
                .iter()
                .find(|(n, _)| *n == "meshes/link1.obj")
                .unwrap()
                .1
        );
        // Cut short (as a killed copy or a user's edit would leave it): written again.
        std::fs::write(&link1, b"v 0 0 0\n").unwrap();
        assert!(!complete(&root));
        let again = materialise(&dir, hash).unwrap();
        assert_eq!(again, root);
        assert!(complete(&root));
        // No staging folder is left behind.
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec![format!("builtin-{hash:016x}")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
