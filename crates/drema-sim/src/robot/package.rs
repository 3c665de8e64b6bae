//! `package://` resolution of URDF mesh URIs as ROS users expect: roots from the caller
//! (`--package-path`), then `DREMA_PACKAGE_PATH`, `ROS_PACKAGE_PATH` and `AMENT_PREFIX_PATH`
//! (its `share/` folders), then the packages built into drema (`drema_panda`), then the URDF's
//! own folder (what PyBullet does with pybullet_data),
//! and never a path outside its root.

use std::path::{Component, Path, PathBuf};

use crate::SimError;

/// Finds the files behind `package://<package>/<path>` URIs: `<root>/<package>/<path>` for the
/// first root where that file exists. Roots come from the options, then `DREMA_PACKAGE_PATH`,
/// then `ROS_PACKAGE_PATH` (both `:`-separated), then `<prefix>/share` for each
/// `AMENT_PREFIX_PATH` prefix (ROS 2 installs package `p` at `<prefix>/share/p`). When no root
/// holds the file, the URDF's own folder is tried as a root (`<urdf dir>/<package>/<path>`,
/// then as the package's own root, `<urdf dir>/<path>` and `<urdf dir>/../<path>`), with a
/// note saying so. A resolved path can never leave its root.
#[derive(Debug, Clone, Default)]
pub struct PackageResolver {
    pub(super) roots: Vec<PathBuf>,
    /// Whether the URDF's own folder is tried when no root holds a package (not for a URDF
    /// that came embedded in a file and has no folder).
    pub(super) no_urdf_folder: bool,
}

impl PackageResolver {
    /// A resolver over `roots` followed by the environment's `DREMA_PACKAGE_PATH`,
    /// `ROS_PACKAGE_PATH` and `AMENT_PREFIX_PATH`.
    pub fn new(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self::with_search_paths(
            roots,
            std::env::var_os("DREMA_PACKAGE_PATH"),
            std::env::var_os("ROS_PACKAGE_PATH"),
        )
        .with_ament_prefixes(std::env::var_os("AMENT_PREFIX_PATH"))
    }

    /// A resolver over `roots`, then the entries of a `DREMA_PACKAGE_PATH`-style and a
    /// `ROS_PACKAGE_PATH`-style value (`:`-separated; empty entries ignored).
    pub fn with_search_paths(
        roots: impl IntoIterator<Item = PathBuf>,
        drema_package_path: Option<std::ffi::OsString>,
        ros_package_path: Option<std::ffi::OsString>,
    ) -> Self {
        let mut all: Vec<PathBuf> = roots.into_iter().collect();
        for value in [drema_package_path, ros_package_path].into_iter().flatten() {
            all.extend(std::env::split_paths(&value).filter(|p| !p.as_os_str().is_empty()));
        }
        Self {
            roots: all,
            no_urdf_folder: false,
        }
    }

    /// This resolver with `<prefix>/share` appended as a root for every prefix of an
    /// `AMENT_PREFIX_PATH`-style value (`:`-separated; empty entries ignored).
    pub fn with_ament_prefixes(mut self, ament_prefix_path: Option<std::ffi::OsString>) -> Self {
        if let Some(value) = ament_prefix_path {
            self.roots.extend(
                std::env::split_paths(&value)
                    .filter(|p| !p.as_os_str().is_empty())
                    .map(|p| p.join("share")),
            );
        }
        self
    }

    /// A resolver over exactly `roots` (no environment variables); for tests and tools.
    pub fn with_roots_only(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self {
            roots: roots.into_iter().collect(),
            no_urdf_folder: false,
        }
    }

    /// This resolver without the URDF-folder fallback: for a URDF that came embedded in a
    /// file (a scan's attachment), whose folder means nothing.
    pub fn without_urdf_folder(mut self) -> Self {
        self.no_urdf_folder = true;
        self
    }

    /// The roots searched, in order (the URDF's folder, tried last, is not among them).
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// Resolves a mesh reference from a URDF in `urdf_dir`: `package://` URIs through the roots,
    /// `file://` and absolute paths as they are, relative paths against `urdf_dir`.
    pub fn resolve(&self, uri: &str, urdf_dir: &Path) -> Result<PathBuf, SimError> {
        self.resolve_noting(uri, urdf_dir, &mut Vec::new())
    }

    /// [`resolve`](Self::resolve), adding a note to `notes` (once per package) when a
    /// `package://` URI was found only through the URDF's own folder.
    pub fn resolve_noting(
        &self,
        uri: &str,
        urdf_dir: &Path,
        notes: &mut Vec<String>,
    ) -> Result<PathBuf, SimError> {
        let missing = |searched: Vec<PathBuf>| SimError::MissingMesh {
            uri: uri.to_string(),
            searched,
        };
        if let Some(rest) = uri.strip_prefix("package://") {
            let rel = Path::new(rest);
            if rel.is_absolute()
                || rel
                    .components()
                    .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
            {
                return Err(SimError::PathEscapesRoot {
                    uri: uri.to_string(),
                });
            }
            let mut searched = Vec::new();
            for root in &self.roots {
                if let Some(file) = within(root, rel, uri, &mut searched)? {
                    return Ok(file);
                }
            }
            let package = rel
                .components()
                .next()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .unwrap_or_default();
            // Not in any root: a package built into drema (the bundled Panda's meshes).
            if package == super::builtin::PANDA_PACKAGE
                && let Some(file) = within(super::builtin::root()?, rel, uri, &mut searched)?
            {
                return Ok(file);
            }
            // Then the URDF's own folder, as the folder holding the package, then as the
            // package's own root (and its parent, ROS's `<package>/urdf/` layout).
            let inside: PathBuf = rel.components().skip(1).collect();
            let parent = urdf_dir.parent().filter(|p| !p.as_os_str().is_empty());
            let fallbacks = [
                Some((urdf_dir.to_path_buf(), rel.to_path_buf())),
                Some((urdf_dir.to_path_buf(), inside.clone())),
                parent.map(|p| (p.to_path_buf(), inside.clone())),
            ];
            let tried = fallbacks
                .into_iter()
                .flatten()
                .filter(|_| !self.no_urdf_folder);
            for (root, rel) in tried {
                if rel.as_os_str().is_empty() {
                    continue;
                }
                if let Some(file) = within(&root, &rel, uri, &mut searched)? {
                    let note = format!(
                        "package {package:?} is in no package root ({}); its files were found \
                         through the URDF's own folder {} (as PyBullet does) — pass \
                         --package-path or set DREMA_PACKAGE_PATH to make that explicit",
                        if self.roots.is_empty() {
                            "none given".to_string()
                        } else {
                            self.roots
                                .iter()
                                .map(|r| r.display().to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        },
                        urdf_dir.display()
                    );
                    if !notes
                        .iter()
                        .any(|n| n.contains(&format!("package {package:?}")))
                    {
                        notes.push(note);
                    }
                    return Ok(file);
                }
            }
            return Err(missing(searched));
        }
        let path = Path::new(uri.strip_prefix("file://").unwrap_or(uri));
        let path = if path.is_absolute() {
            path.to_path_buf()
        } else {
            urdf_dir.join(path)
        };
        match path.canonicalize() {
            // Absolute: the physics loader reads meshes by absolute path.
            Ok(file) if file.is_file() => Ok(file),
            _ => Err(missing(vec![path])),
        }
    }
}

/// `<root>/<rel>` when that file exists inside `root` (symlinks included); records the
/// candidate in `searched`.
fn within(
    root: &Path,
    rel: &Path,
    uri: &str,
    searched: &mut Vec<PathBuf>,
) -> Result<Option<PathBuf>, SimError> {
    let candidate = root.join(rel);
    searched.push(candidate.clone());
    if let (Ok(file), Ok(root)) = (candidate.canonicalize(), root.canonicalize()) {
        // Symlinks inside the root may not lead out of it.
        if !file.starts_with(&root) {
            return Err(SimError::PathEscapesRoot {
                uri: uri.to_string(),
            });
        }
        if file.is_file() {
            return Ok(Some(file));
        }
    }
    Ok(None)
}
