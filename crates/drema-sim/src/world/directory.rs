//! The world directory on disk: `world.json` plus the PLY and OBJ files it names (paths relative
//! to it, never outside), loaded and validated, or saved atomically.

use std::path::{Path, PathBuf};

use drema_core::episode::JointState;
use drema_splat::ply::{read_ply, write_ply};
use drema_splat::tsdf::Mesh;

use super::manifest::*;
use super::model::*;
use crate::SimError;

/// Everything wrong with a world-model directory, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A file could not be read or written.
    #[error("{path}: {problem}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        problem: String,
    },
    /// `world.json` is not a valid manifest.
    #[error("{path}: {problem}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A Gaussian PLY is bad.
    #[error(transparent)]
    Splat(#[from] drema_splat::SplatError),
    /// The robot or an object cannot be simulated.
    #[error(transparent)]
    Sim(#[from] SimError),
}

pub(super) fn io(path: &Path, e: impl std::fmt::Display) -> WorldError {
    WorldError::Io {
        path: path.to_path_buf(),
        problem: e.to_string(),
    }
}

/// A relative manifest path that stays inside the world directory.
pub(super) fn inside(dir: &Path, manifest: &Path, rel: &str) -> Result<PathBuf, WorldError> {
    let p = Path::new(rel);
    if p.is_absolute()
        || p.components()
            .any(|c| matches!(c, std::path::Component::ParentDir))
    {
        return Err(WorldError::Manifest {
            path: manifest.to_path_buf(),
            problem: format!("path {rel:?} leaves the world directory"),
        });
    }
    Ok(dir.join(p))
}

impl WorldModel {
    /// Loads `dir/world.json` and everything it names.
    pub fn load(dir: &Path) -> Result<Self, WorldError> {
        let manifest_path = dir.join("world.json");
        let text = std::fs::read_to_string(&manifest_path).map_err(|e| io(&manifest_path, e))?;
        let bad = |problem: String| WorldError::Manifest {
            path: manifest_path.clone(),
            problem,
        };
        let manifest: WorldManifest =
            serde_json::from_str(&text).map_err(|e| bad(format!("not a world manifest: {e}")))?;
        if manifest.format != WORLD_FORMAT {
            return Err(bad(format!(
                "format is {:?}, expected {WORLD_FORMAT:?}",
                manifest.format
            )));
        }
        if manifest.version != WORLD_VERSION {
            return Err(bad(format!(
                "world version {} is not supported (this drema reads {WORLD_VERSION})",
                manifest.version
            )));
        }
        let mut objects = Vec::new();
        for o in &manifest.objects {
            let pose = o
                .pose
                .to_pose()
                .map_err(|e| bad(format!("object {}: {e}", o.name)))?;
            let gaussians = read_ply(&inside(dir, &manifest_path, &o.gaussians)?)?;
            let mesh_path = inside(dir, &manifest_path, &o.mesh)?;
            let mesh_text = std::fs::read_to_string(&mesh_path).map_err(|e| io(&mesh_path, e))?;
            let mesh = Mesh::from_obj(&mesh_path.display().to_string(), &mesh_text)?
                .into_iter()
                .next()
                .unwrap_or_default();
            let collider_path = inside(dir, &manifest_path, &o.collider)?;
            let collider_text =
                std::fs::read_to_string(&collider_path).map_err(|e| io(&collider_path, e))?;
            let collider = Mesh::from_obj(&collider_path.display().to_string(), &collider_text)?;
            if !(o.mass.is_finite() && o.mass > 0.0) {
                return Err(bad(format!(
                    "object {}: mass {} is not positive",
                    o.name, o.mass
                )));
            }
            objects.push(WorldObject {
                record: o.clone(),
                pose,
                gaussians,
                mesh,
                collider,
            });
        }
        let background = read_ply(&inside(dir, &manifest_path, &manifest.background)?)?;
        let robot = match &manifest.robot {
            None => None,
            Some(r) => {
                let urdf_path = inside(dir, &manifest_path, &r.urdf)?;
                let urdf = std::fs::read_to_string(&urdf_path).map_err(|e| io(&urdf_path, e))?;
                // Worlds from before descriptions drove every URDF as the Panda.
                let description = r
                    .description
                    .clone()
                    .unwrap_or_else(crate::robot::RobotDescription::panda);
                let model = robot_model(&urdf, Some(&description), &urdf_path, &[], false)?;
                let gaussians = read_ply(&inside(dir, &manifest_path, &r.gaussians)?)?;
                if r.joint_names.len() != r.joint_positions.len() {
                    return Err(bad(
                        "robot joint names and positions differ in length".into()
                    ));
                }
                Some(WorldRobot {
                    base: r
                        .base
                        .to_pose()
                        .map_err(|e| bad(format!("robot base: {e}")))?,
                    joints: JointState::from_positions(
                        r.joint_names.clone(),
                        r.joint_positions.clone(),
                    ),
                    record: r.clone(),
                    urdf,
                    model,
                    gaussians,
                })
            }
        };
        Ok(Self {
            manifest,
            objects,
            background,
            robot,
        })
    }

    /// Writes the model into `dir` atomically: everything goes to a fresh folder beside it,
    /// which then replaces `dir` (an existing `dir` must be a world directory or empty).
    pub fn save(&self, dir: &Path) -> Result<(), WorldError> {
        if dir.exists() {
            let empty = std::fs::read_dir(dir)
                .map_err(|e| io(dir, e))?
                .next()
                .is_none();
            if !empty && !dir.join("world.json").is_file() {
                return Err(io(
                    dir,
                    "exists and is not a world directory (no world.json); refusing to replace it",
                ));
            }
        }
        let parent = match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| io(&parent, e))?;
        let tmp = tempfile::Builder::new()
            .prefix(".drema-world-")
            .tempdir_in(&parent)
            .map_err(|e| io(&parent, e))?;
        let root = tmp.path();
        for sub in ["objects", "robot"] {
            std::fs::create_dir_all(root.join(sub)).map_err(|e| io(&root.join(sub), e))?;
        }
        let write = |rel: &str, bytes: &[u8]| -> Result<(), WorldError> {
            let p = root.join(rel);
            std::fs::write(&p, bytes).map_err(|e| io(&p, e))
        };
        for o in &self.objects {
            write_ply(&root.join(&o.record.gaussians), &o.gaussians)?;
            write(
                &o.record.mesh,
                o.mesh
                    .to_obj(&format!(
                        "drema world model: {} surface, object frame, metres",
                        o.record.name
                    ))
                    .as_bytes(),
            )?;
            let mut text = format!(
                "# drema world model: {} collider, {} convex parts, object frame, metres\n",
                o.record.name,
                o.collider.len()
            );
            let mut base = 0u32;
            for (k, part) in o.collider.iter().enumerate() {
                text.push_str(&format!("o part_{k}\n"));
                for v in &part.vertices {
                    text.push_str(&format!("v {:.6} {:.6} {:.6}\n", v[0], v[1], v[2]));
                }
                for t in &part.triangles {
                    text.push_str(&format!(
                        "f {} {} {}\n",
                        base + t[0] + 1,
                        base + t[1] + 1,
                        base + t[2] + 1
                    ));
                }
                base += part.vertices.len() as u32;
            }
            write(&o.record.collider, text.as_bytes())?;
        }
        write_ply(&root.join(&self.manifest.background), &self.background)?;
        if let Some(r) = &self.robot {
            let urdf = with_meshes_copied(&r.model, &r.urdf, &root.join("robot"))?;
            write(&r.record.urdf, urdf.as_bytes())?;
            write_ply(&root.join(&r.record.gaussians), &r.gaussians)?;
        }
        let json = serde_json::to_string_pretty(&self.manifest)
            .map_err(|e| io(&root.join("world.json"), e))?;
        write("world.json", json.as_bytes())?;
        let staged = tmp.keep();
        let old = parent.join(format!(
            ".drema-world-old-{}",
            dir.file_name()
                .map_or("world".into(), |n| n.to_string_lossy().into_owned())
        ));
        if dir.exists() {
            let _ = std::fs::remove_dir_all(&old);
            std::fs::rename(dir, &old).map_err(|e| io(dir, e))?;
        }
        std::fs::rename(&staged, dir).map_err(|e| io(dir, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        Ok(())
    }
}

/// The URDF text of `model` with every mesh it names copied into `robot_dir/meshes/<k>/` (the
/// whole folder of each mesh, so OBJ materials and textures come along) and referenced there
/// by relative paths: a world directory needs no package roots to load. A URDF without meshes
/// is kept as it is.
fn with_meshes_copied(
    model: &crate::robot::RobotModel,
    text: &str,
    robot_dir: &Path,
) -> Result<String, WorldError> {
    let mut urdf = model.urdf.clone();
    // Mounted tools come back from the description when the world is loaded.
    let mounts: Vec<&str> = model
        .description
        .mount
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    urdf.links.retain(|l| !mounts.contains(&l.name.as_str()));
    urdf.joints
        .retain(|j| !mounts.contains(&j.child.link.as_str()));
    let mut folders: Vec<PathBuf> = Vec::new();
    let mut any = false;
    for filename in crate::robot::mesh_filenames_mut(&mut urdf) {
        any = true;
        let file = PathBuf::from(&*filename);
        let folder = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let k = match folders.iter().position(|f| *f == folder) {
            Some(k) => k,
            None => {
                let dest = robot_dir.join("meshes").join(folders.len().to_string());
                std::fs::create_dir_all(&dest).map_err(|e| io(&dest, e))?;
                for entry in std::fs::read_dir(&folder).map_err(|e| io(&folder, e))? {
                    let entry = entry.map_err(|e| io(&folder, e))?;
                    if entry.path().is_file() {
                        std::fs::copy(entry.path(), dest.join(entry.file_name()))
                            .map_err(|e| io(&entry.path(), e))?;
                    }
                }
                folders.push(folder);
                folders.len() - 1
            }
        };
        let name = file
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        *filename = format!("meshes/{k}/{name}");
    }
    if !any {
        return Ok(text.to_string());
    }
    rapier3d_urdf::urdf_rs::write_to_string(&urdf).map_err(|e| io(&robot_dir.join("robot.urdf"), e))
}
