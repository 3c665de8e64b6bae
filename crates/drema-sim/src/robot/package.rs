//! `package://` resolution of URDF mesh URIs: search roots from the caller, `DREMA_PACKAGE_PATH`
//! and `ROS_PACKAGE_PATH`, and never a path outside its root.

use std::path::{Component, Path, PathBuf};

use crate::SimError;

/// Finds the files behind `package://<package>/<path>` URIs: `<root>/<package>/<path>` for the
/// first root where that file exists. Roots come from the options, then `DREMA_PACKAGE_PATH`,
/// then `ROS_PACKAGE_PATH` (both `:`-separated). A resolved path can never leave its root.
#[derive(Debug, Clone, Default)]
pub struct PackageResolver {
    pub(super) roots: Vec<PathBuf>,
}

impl PackageResolver {
    /// A resolver over `roots` followed by `DREMA_PACKAGE_PATH` and `ROS_PACKAGE_PATH`.
    pub fn new(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self::with_search_paths(
            roots,
            std::env::var_os("DREMA_PACKAGE_PATH"),
            std::env::var_os("ROS_PACKAGE_PATH"),
        )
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
        Self { roots: all }
    }

    /// A resolver over exactly `roots` (no environment variables); for tests and tools.
    pub fn with_roots_only(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self {
            roots: roots.into_iter().collect(),
        }
    }

    /// The roots searched, in order.
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// Resolves a mesh reference from a URDF in `urdf_dir`: `package://` URIs through the roots,
    /// `file://` and absolute paths as they are, relative paths against `urdf_dir`.
    pub fn resolve(&self, uri: &str, urdf_dir: &Path) -> Result<PathBuf, SimError> {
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
                        return Ok(file);
                    }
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
        if path.is_file() {
            Ok(path)
        } else {
            Err(missing(vec![path]))
        }
    }
}
