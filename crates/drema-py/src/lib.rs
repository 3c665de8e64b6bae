//! drema-py: thin pyo3 bindings over drema's library crates, built by maturin into
//! `drema._drema` (abi3, CPython ≥ 3.9). Each function is a short adapter; the logic lives in
//! the Rust crates. Heavy calls release the GIL; arrays cross as numpy arrays that take over the
//! Rust buffers (no copy). The Python package (`python/drema`) wraps these in typed classes.

use std::collections::BTreeMap;
use std::path::PathBuf;

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::episode::{CameraObservation, Episode, KeyframeAction};
use drema_core::geometry::Pose;
use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

create_exception!(
    _drema,
    DremaError,
    PyException,
    "Base of every error raised by drema."
);
create_exception!(
    _drema,
    FormatError,
    DremaError,
    "An episode file is unreadable or invalid; the message names the file and the problem."
);
create_exception!(
    _drema,
    WorldError,
    DremaError,
    "A world-model directory or scan is unusable; the message names the file and the problem."
);
create_exception!(
    _drema,
    SimError,
    DremaError,
    "Simulation or generation failed; the message says why."
);

fn format_err(e: impl std::fmt::Display) -> PyErr {
    FormatError::new_err(e.to_string())
}
fn world_err(e: impl std::fmt::Display) -> PyErr {
    WorldError::new_err(e.to_string())
}
fn sim_err(e: impl std::fmt::Display) -> PyErr {
    SimError::new_err(e.to_string())
}

/// Validates the episode at `path` and returns its summary (task, topics, cameras, keyframes,
/// duration) as a JSON string. Raises `FormatError` naming the file and the problem.
#[pyfunction]
fn inspect_json(py: Python<'_>, path: PathBuf) -> PyResult<String> {
    let result = py.detach(|| {
        let reader = drema_core::format::EpisodeReader::open(&path)?;
        drema_core::format::EpisodeSummary::of(&reader)
    });
    let summary = result.map_err(format_err)?;
    serde_json::to_string(&summary).map_err(|e| DremaError::new_err(e.to_string()))
}

/// A numpy array of `shape` that owns `data` (no copy).
fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(data.into_pyarray(py).reshape(shape.to_vec())?.into_any())
}

/// `T` as a row-major 4×4 matrix.
fn matrix(pose: &Pose) -> Vec<f64> {
    let m = pose.to_homogeneous();
    (0..4)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| m[(r, c)])
        .collect()
}

fn pose_of(m: &[f64]) -> PyResult<Pose> {
    if m.len() != 16 || m.iter().any(|v| !v.is_finite()) {
        return Err(DremaError::new_err("a pose must be a finite 4×4 matrix"));
    }
    let r = nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let rotation = nalgebra::Rotation3::from_matrix(&r);
    Ok(Pose::from_parts(
        nalgebra::Translation3::new(m[3], m[7], m[11]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

fn cameras_dict<'py>(
    py: Python<'py>,
    observations: &BTreeMap<String, Vec<CameraObservation>>,
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    for (name, list) in observations {
        let d = PyDict::new(py);
        let (w, h) = list.first().map_or((0, 0), |o| {
            (o.camera.width as usize, o.camera.height as usize)
        });
        let n = list.len();
        let mut rgb = Vec::with_capacity(n * h * w * 3);
        let mut depth = Vec::with_capacity(n * h * w);
        let mut mask = Vec::with_capacity(n * h * w);
        let mut has_mask = true;
        let mut intrinsics = Vec::with_capacity(n * 4);
        let mut poses = Vec::with_capacity(n * 16);
        let mut times = Vec::with_capacity(n);
        for o in list {
            if o.camera.width as usize != w || o.camera.height as usize != h {
                return Err(format_err(format!(
                    "camera {name} changes image size between observations"
                )));
            }
            match &o.rgb {
                Some(img) => rgb.extend_from_slice(img.data()),
                None => rgb.resize(rgb.len() + h * w * 3, 0),
            }
            match &o.depth {
                Some(img) => depth.extend_from_slice(img.data()),
                None => depth.resize(depth.len() + h * w, f32::NAN),
            }
            match &o.mask {
                Some(img) => mask.extend_from_slice(img.data()),
                None => {
                    has_mask = false;
                    mask.resize(mask.len() + h * w, 0)
                }
            }
            let k = &o.camera.intrinsics;
            intrinsics.extend_from_slice(&[k.fx, k.fy, k.cx, k.cy]);
            poses.extend(matrix(&o.camera.t_world_camera));
            times.push(o.time_ns);
        }
        d.set_item("rgb", array(py, rgb, &[n, h, w, 3])?)?;
        d.set_item("depth", array(py, depth, &[n, h, w])?)?;
        if has_mask {
            d.set_item("mask", array(py, mask, &[n, h, w])?)?;
        }
        d.set_item("intrinsics", array(py, intrinsics, &[n, 4])?)?;
        d.set_item("t_world_camera", array(py, poses, &[n, 4, 4])?)?;
        d.set_item("time_ns", array(py, times, &[n])?)?;
        out.set_item(name, d)?;
    }
    Ok(out)
}

fn episode_dict<'py>(py: Python<'py>, e: &Episode) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(
        "metadata",
        serde_json::to_string(&e.metadata).map_err(|x| DremaError::new_err(x.to_string()))?,
    )?;
    let k = e.keyframes.len();
    let kf = PyDict::new(py);
    kf.set_item(
        "index",
        array(py, e.keyframes.iter().map(|k| k.index).collect(), &[k])?,
    )?;
    kf.set_item(
        "time_ns",
        array(py, e.keyframes.iter().map(|k| k.time_ns).collect(), &[k])?,
    )?;
    kf.set_item(
        "t_world_tcp",
        array(
            py,
            e.keyframes
                .iter()
                .flat_map(|k| matrix(&k.action.t_world_tcp))
                .collect(),
            &[k, 4, 4],
        )?,
    )?;
    kf.set_item(
        "gripper_open",
        array(
            py,
            e.keyframes.iter().map(|k| k.action.gripper_open).collect(),
            &[k],
        )?,
    )?;
    kf.set_item(
        "ignore_collisions",
        array(
            py,
            e.keyframes
                .iter()
                .map(|k| k.action.ignore_collisions)
                .collect(),
            &[k],
        )?,
    )?;
    // Object poses after each keyframe: name → [K, 4, 4].
    let objects = PyDict::new(py);
    let names: Vec<String> = e
        .keyframes
        .first()
        .map(|k| k.objects.keys().cloned().collect())
        .unwrap_or_default();
    for name in &names {
        let m: Vec<f64> = e
            .keyframes
            .iter()
            .flat_map(|k| {
                k.objects
                    .get(name)
                    .map_or_else(|| vec![f64::NAN; 16], matrix)
            })
            .collect();
        objects.set_item(name, array(py, m, &[k, 4, 4])?)?;
    }
    kf.set_item("objects", objects)?;
    d.set_item("keyframes", kf)?;
    let s = e.steps.len();
    let steps = PyDict::new(py);
    let joint_names: Vec<String> = e
        .steps
        .first()
        .map(|s| s.joints.names.clone())
        .unwrap_or_default();
    let j = joint_names.len();
    steps.set_item("joint_names", PyList::new(py, &joint_names)?)?;
    steps.set_item(
        "time_ns",
        array(py, e.steps.iter().map(|s| s.time_ns).collect(), &[s])?,
    )?;
    steps.set_item(
        "joint_positions",
        array(
            py,
            e.steps
                .iter()
                .flat_map(|st| {
                    joint_names
                        .iter()
                        .map(|n| st.joints.position(n).unwrap_or(f64::NAN))
                        .collect::<Vec<_>>()
                })
                .collect(),
            &[s, j],
        )?,
    )?;
    d.set_item("steps", steps)?;
    d.set_item("cameras", cameras_dict(py, &e.observations)?)?;
    d.set_item("robot_urdf", e.robot_urdf.clone())?;
    d.set_item("robot_description", e.robot_description.clone())?;
    Ok(d)
}

/// Reads a whole episode: metadata (JSON), keyframes, joint-state steps, camera observations
/// as numpy arrays. Raises `FormatError` naming the file and the problem.
#[pyfunction]
fn read_episode<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let episode = py
        .detach(|| drema_core::format::EpisodeReader::open(&path)?.read_episode())
        .map_err(format_err)?;
    episode_dict(py, &episode)
}

/// A loaded world model (`drema-cli build` output).
#[pyclass(module = "drema._drema", frozen)]
struct WorldModel {
    inner: drema_sim::world::WorldModel,
}

#[pymethods]
impl WorldModel {
    /// Loads `path/world.json` and everything it names. Raises `WorldError`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(|| drema_sim::world::WorldModel::load(&path))
            .map_err(world_err)?;
        Ok(Self { inner })
    }

    /// The manifest (world.json) as a JSON string.
    fn manifest_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.inner.manifest).map_err(|e| DremaError::new_err(e.to_string()))
    }

    /// Renders the scan-time state from `cameras` (dicts with `t_world_camera` 4×4,
    /// `intrinsics` (fx, fy, cx, cy), `width`, `height`, optional `name`) at `scale`×
    /// supersampling; returns per camera a dict of `rgb` [H, W, 3] uint8, `depth` [H, W] float32
    /// metres (0 = none), `alpha` [H, W] float32 and `labels` [H, W] uint16. `backend` is
    /// "cpu" (default), "wgpu" (any adapter, lavapipe included) or "auto" (a GPU, else the CPU).
    #[pyo3(signature = (cameras, scale = 4, backend = "cpu"))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        cameras: Vec<Bound<'py, PyDict>>,
        scale: u32,
        backend: &str,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let backend: drema_splat::render::Backend = backend.parse().map_err(DremaError::new_err)?;
        let frames = cameras
            .iter()
            .enumerate()
            .map(|(i, c)| camera_of(c, i))
            .collect::<PyResult<Vec<_>>>()?;
        let options = drema_splat::render::RenderOptions {
            supersample: scale.max(1),
            ..Default::default()
        };
        let outs = py
            .detach(|| {
                let (renderer, _) = drema_splat::render::open(backend)?;
                self.inner.render_with(renderer.as_ref(), &frames, &options)
            })
            .map_err(|e| DremaError::new_err(e.to_string()))?;
        outs.into_iter()
            .map(|o| {
                let (h, w) = (o.height as usize, o.width as usize);
                let (rgb, depth, labels) = o.to_images();
                let d = PyDict::new(py);
                d.set_item("rgb", array(py, rgb.into_data(), &[h, w, 3])?)?;
                d.set_item("depth", array(py, depth.into_data(), &[h, w])?)?;
                d.set_item("alpha", array(py, o.alpha, &[h, w])?)?;
                d.set_item("labels", array(py, labels.into_data(), &[h, w])?)?;
                Ok(d)
            })
            .collect()
    }
}

fn camera_of(c: &Bound<'_, PyDict>, i: usize) -> PyResult<CameraFrame> {
    let get = |k: &str| {
        c.get_item(k)?
            .ok_or_else(|| DremaError::new_err(format!("camera {i} has no {k:?}")))
    };
    let pose: PyReadonlyArray2<f64> = get("t_world_camera")?.extract()?;
    let pose = pose_of(pose.as_slice()?)?;
    let k: Vec<f64> = get("intrinsics")?.extract()?;
    if k.len() != 4 {
        return Err(DremaError::new_err(format!(
            "camera {i}: intrinsics must be (fx, fy, cx, cy)"
        )));
    }
    let intrinsics = PinholeIntrinsics::new(k[0], k[1], k[2], k[3]);
    intrinsics
        .validate()
        .map_err(|e| DremaError::new_err(format!("camera {i}: {e}")))?;
    let name: String = match c.get_item("name")? {
        Some(n) => n.extract()?,
        None => format!("camera_{i}"),
    };
    Ok(CameraFrame {
        name,
        t_world_camera: pose,
        intrinsics,
        width: get("width")?.extract()?,
        height: get("height")?.extract()?,
    })
}

/// Builds the world model of the scan at `scan` into `out` (see docs/world.md); `progress`
/// (optional) is called with (stage, done, total, message). `object_props` is a TOML/JSON
/// properties file, `robot_splats` a robot appearance asset (`drema-cli robot`). Returns the
/// manifest as JSON. `optimize` (iterations, or none) runs the photometric optimisation,
/// keeping every `holdout`-th view out (0: none) at 1/`downscale` of the views' resolution,
/// compositing on `fit_backend` ("cpu"; "auto": wgpu on a GPU, else the CPU; "wgpu").
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (scan, out, *, use_masks = true, density = 700.0, friction = 0.5,
    object_props = None, robot_splats = None, complete_robot = true, fill_table = true,
    progress = None, optimize = None, holdout = 8, downscale = 1, fit_backend = "cpu"))]
fn build(
    py: Python<'_>,
    scan: PathBuf,
    out: PathBuf,
    use_masks: bool,
    density: f64,
    friction: f64,
    object_props: Option<PathBuf>,
    robot_splats: Option<PathBuf>,
    complete_robot: bool,
    fill_table: bool,
    progress: Option<Py<PyAny>>,
    optimize: Option<usize>,
    holdout: usize,
    downscale: u32,
    fit_backend: &str,
) -> PyResult<String> {
    if !(1..=8).contains(&downscale) {
        return Err(DremaError::new_err("downscale must be 1 to 8"));
    }
    let compositing: drema_splat::render::Backend =
        fit_backend.parse().map_err(DremaError::new_err)?;
    let result = py.detach(|| -> Result<String, String> {
        let episode = drema_core::format::EpisodeReader::open(&scan)
            .and_then(|r| r.read_episode())
            .map_err(|e| e.to_string())?;
        let mut options = drema_sim::build::BuildOptions {
            use_masks,
            density,
            friction,
            complete_robot,
            fill_table,
            optimize: optimize.map(|iterations| {
                let mut o = drema_sim::build::OptimizeOptions {
                    holdout_every: holdout,
                    downscale,
                    ..Default::default()
                };
                o.fit.iterations = iterations;
                o.fit.compositing = compositing;
                o
            }),
            ..Default::default()
        };
        if let Some(path) = &object_props {
            options.object_props =
                drema_sim::world::read_object_props(path).map_err(|e| e.to_string())?;
        }
        if let Some(path) = &robot_splats {
            let asset = drema_sim::robot::RobotAppearance::load(path).map_err(|e| e.to_string())?;
            options.robot_splats = Some((path.display().to_string(), asset));
        }
        let mut on_event = |e: drema_sim::build::BuildEvent| {
            if let Some(cb) = &progress {
                Python::attach(|py| {
                    let stage = format!("{:?}", e.stage).to_lowercase();
                    if let Err(err) = cb.call1(py, (stage, e.done, e.total, e.message)) {
                        err.print(py);
                    }
                });
            }
        };
        let world = drema_sim::build::build(
            &episode,
            &scan.display().to_string(),
            &options,
            &mut on_event,
        )
        .map_err(|e| e.to_string())?;
        world.save(&out).map_err(|e| e.to_string())?;
        serde_json::to_string(&world.manifest).map_err(|e| e.to_string())
    });
    result.map_err(world_err)
}

/// The visual surface of every link of the URDF at `urdf`, sampled about `spacing` metres apart
/// as drema's build draws it (docs/world.md): (link names, link index per sample uint32 [N],
/// points in their link's frame float64 [N, 3] metres, colours float64 [N, 3] in 0–1).
/// `package_path` roots resolve `package://` mesh URIs before `DREMA_PACKAGE_PATH` and
/// `ROS_PACKAGE_PATH`.
#[pyfunction]
#[pyo3(signature = (urdf, spacing = 0.004, package_path = Vec::new()))]
#[allow(clippy::type_complexity)]
fn robot_surface<'py>(
    py: Python<'py>,
    urdf: PathBuf,
    spacing: f64,
    package_path: Vec<PathBuf>,
) -> PyResult<(
    Vec<String>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
)> {
    if !(spacing.is_finite() && spacing >= 0.0005) {
        return Err(DremaError::new_err("spacing must be at least 0.0005 m"));
    }
    let resolver = drema_sim::robot::PackageResolver::new(package_path);
    let surfaces = py
        .detach(|| drema_sim::robot::urdf_link_surfaces(&urdf, &resolver, spacing, 0))
        .map_err(world_err)?;
    let (mut names, mut index, mut points, mut colors) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, s) in surfaces.iter().enumerate() {
        names.push(s.link.clone());
        for p in &s.samples {
            index.push(k as u32);
            points.extend([p.position.x, p.position.y, p.position.z]);
            colors.extend(p.color);
        }
    }
    let n = index.len();
    Ok((
        names,
        array(py, index, &[n])?,
        array(py, points, &[n, 3])?,
        array(py, colors, &[n, 3])?,
    ))
}

/// Generates a dataset (see docs/generate.md): `demos` are episode files, `options_toml` the
/// gen.toml text (empty for the defaults); `progress` (optional) is called with (done, total,
/// accepted) after each candidate. Returns dataset.json's text.
#[pyfunction]
#[pyo3(signature = (world, demos, out, options_toml = String::new(), progress = None))]
fn generate(
    py: Python<'_>,
    world: PathBuf,
    demos: Vec<PathBuf>,
    out: PathBuf,
    options_toml: String,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    let options: drema_sim::imagine::GenerateOptions =
        toml::from_str(&options_toml).map_err(|e| DremaError::new_err(format!("options: {e}")))?;
    py.detach(|| -> PyResult<String> {
        let model = drema_sim::world::WorldModel::load(&world).map_err(world_err)?;
        let mut contexts = Vec::new();
        for path in &demos {
            let episode = drema_core::format::EpisodeReader::open(path)
                .and_then(|r| r.read_episode())
                .map_err(format_err)?;
            let name = path.file_name().map_or_else(
                || path.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            contexts.push(
                drema_sim::imagine::prepare_demo(&model, &name, episode, &options)
                    .map_err(sim_err)?,
            );
        }
        let on_event = |e: drema_sim::imagine::GenerateEvent| {
            if let Some(cb) = &progress {
                Python::attach(|py| {
                    if let Err(err) = cb.call1(py, (e.done, e.total, e.accepted)) {
                        err.print(py);
                    }
                });
            }
        };
        let manifest = drema_sim::imagine::generate(
            &model,
            &world.display().to_string(),
            &contexts,
            &options,
            &out,
            &on_event,
        )
        .map_err(sim_err)?;
        drema_sim::imagine::report::write_report(&manifest, &out).map_err(sim_err)?;
        serde_json::to_string(&manifest).map_err(|e| DremaError::new_err(e.to_string()))
    })
}

fn task_of(name: &str) -> PyResult<drema_tasks::tasks::TaskKind> {
    drema_tasks::tasks::TaskKind::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = drema_tasks::tasks::TaskKind::ALL
            .iter()
            .map(|t| t.name())
            .collect();
        DremaError::new_err(format!(
            "unknown task {name:?}; the tasks are {}",
            names.join(", ")
        ))
    })
}

/// Records `episodes` expert demos of `task` (seeds seed, seed+1, …) into `out`; returns the
/// files written (failed expert runs are skipped).
#[pyfunction]
#[pyo3(signature = (task, out, episodes = 1, seed = 0, size = 128))]
fn tasks_record(
    py: Python<'_>,
    task: &str,
    out: PathBuf,
    episodes: usize,
    seed: u64,
    size: u32,
) -> PyResult<Vec<PathBuf>> {
    let task = task_of(task)?;
    py.detach(|| -> PyResult<Vec<PathBuf>> {
        std::fs::create_dir_all(&out)
            .map_err(|e| DremaError::new_err(format!("{}: {e}", out.display())))?;
        let mut options = drema_tasks::record::RecordOptions::default();
        options.cameras.width = size;
        options.cameras.height = size;
        let mut files = Vec::new();
        for i in 0..episodes {
            let s = seed + i as u64;
            let instance = task.instance(
                i as u32 % task.variations(),
                s,
                drema_tasks::tasks::Placement::InDistribution,
            );
            let demo = drema_tasks::record::record_demo(&instance, &options).map_err(sim_err)?;
            if demo.success.is_ok() {
                let path = out.join(format!("{}_{s:06}.mcap", task.name()));
                drema_core::format::write_episode(&path, &demo.episode, &Default::default())
                    .map_err(format_err)?;
                files.push(path);
            }
        }
        Ok(files)
    })
}

/// Writes a scan of `task`'s scene (seed, variation) to `out` (default scan settings).
#[pyfunction]
#[pyo3(signature = (task, out, seed = 0, variation = 0))]
fn tasks_scan(py: Python<'_>, task: &str, out: PathBuf, seed: u64, variation: u32) -> PyResult<()> {
    let task = task_of(task)?;
    py.detach(|| -> PyResult<()> {
        let instance = task.instance(
            variation,
            seed,
            drema_tasks::tasks::Placement::InDistribution,
        );
        let scan =
            drema_tasks::record::record_scan(&instance, &Default::default()).map_err(sim_err)?;
        drema_core::format::write_episode(&out, &scan, &Default::default()).map_err(format_err)
    })
}

fn placement_of(placement: &str) -> PyResult<drema_tasks::tasks::Placement> {
    placement
        .parse()
        .map_err(|e: String| DremaError::new_err(e))
}

/// A shape as a dict: `kind` (`cuboid`, `sphere`, `cylinder`, `capsule`, `mesh`, `compound`)
/// and its sizes in metres (half extents, radius, half height along z; a mesh's vertices and
/// triangles; a compound's `parts`, each a `pose` (4×4 in the object frame) and a `shape`).
fn shape_dict<'py>(
    py: Python<'py>,
    shape: &drema_sim::physics::Shape,
) -> PyResult<Bound<'py, PyDict>> {
    use drema_sim::physics::Shape;
    let d = PyDict::new(py);
    match shape {
        Shape::Cuboid { half_extents } => {
            d.set_item("kind", "cuboid")?;
            d.set_item("half_extents", half_extents.to_vec())?;
        }
        Shape::Sphere { radius } => {
            d.set_item("kind", "sphere")?;
            d.set_item("radius", radius)?;
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            d.set_item("kind", "cylinder")?;
            d.set_item("radius", radius)?;
            d.set_item("half_height", half_height)?;
        }
        Shape::Capsule {
            radius,
            half_height,
        } => {
            d.set_item("kind", "capsule")?;
            d.set_item("radius", radius)?;
            d.set_item("half_height", half_height)?;
        }
        Shape::Mesh {
            vertices,
            triangles,
        } => {
            d.set_item("kind", "mesh")?;
            d.set_item(
                "vertices",
                vertices.iter().map(|v| v.to_vec()).collect::<Vec<_>>(),
            )?;
            d.set_item(
                "triangles",
                triangles.iter().map(|t| t.to_vec()).collect::<Vec<_>>(),
            )?;
        }
        Shape::Compound(parts) => {
            d.set_item("kind", "compound")?;
            let list = PyList::empty(py);
            for (pose, part) in parts {
                let p = PyDict::new(py);
                p.set_item("pose", array(py, matrix(pose), &[4, 4])?)?;
                p.set_item("shape", shape_dict(py, part)?)?;
                list.append(p)?;
            }
            d.set_item("parts", list)?;
        }
    }
    Ok(d)
}

/// One instance of `task` (its `variation`, sampled with `seed` from `placement`, `id` or
/// `ood`) as a dict, for laying the task out in another simulator: `instruction`, `variation`,
/// `objects` (label order; each `name`, `label`, `color` [r, g, b], `pose` 4×4 world, `shape`,
/// `mass_kg` (or `density` kg/m³), `friction`, `restitution`, `fixed`, `collidable`),
/// `expert` (the scripted expert's keyframes: `t_world_tcp` 4×4, `gripper_open`,
/// `ignore_collisions`) and `success` (the success condition as JSON).
#[pyfunction]
#[pyo3(signature = (task, variation, seed, placement = "id"))]
fn tasks_instance<'py>(
    py: Python<'py>,
    task: &str,
    variation: u32,
    seed: u64,
    placement: &str,
) -> PyResult<Bound<'py, PyDict>> {
    use drema_sim::physics::MassSpec;
    let instance = task_of(task)?.instance(variation, seed, placement_of(placement)?);
    let d = PyDict::new(py);
    d.set_item("task", task)?;
    d.set_item("variation", instance.variation)?;
    d.set_item("seed", instance.seed)?;
    d.set_item("instruction", &instance.instruction)?;
    let objects = PyList::empty(py);
    for o in &instance.objects {
        let od = PyDict::new(py);
        od.set_item("name", &o.spec.name)?;
        od.set_item("label", o.label)?;
        od.set_item("color", o.color.to_vec())?;
        od.set_item("pose", array(py, matrix(&o.spec.pose), &[4, 4])?)?;
        od.set_item("shape", shape_dict(py, &o.spec.shape)?)?;
        match o.spec.mass {
            MassSpec::Kilograms(kg) => od.set_item("mass_kg", kg)?,
            MassSpec::Density(rho) => od.set_item("density", rho)?,
        }
        od.set_item("friction", o.spec.friction)?;
        od.set_item("restitution", o.spec.restitution)?;
        od.set_item("fixed", o.spec.fixed)?;
        od.set_item("collidable", o.spec.collidable)?;
        objects.append(od)?;
    }
    d.set_item("objects", objects)?;
    let expert = PyList::empty(py);
    for k in &instance.expert {
        let kd = PyDict::new(py);
        kd.set_item("t_world_tcp", array(py, matrix(&k.t_world_tcp), &[4, 4])?)?;
        kd.set_item("gripper_open", k.gripper_open)?;
        kd.set_item("ignore_collisions", k.ignore_collisions)?;
        expert.append(kd)?;
    }
    d.set_item("expert", expert)?;
    d.set_item(
        "success",
        serde_json::to_string(&instance.success).map_err(|e| DremaError::new_err(e.to_string()))?,
    )?;
    Ok(d)
}

/// Checks the success condition of the instance of `task` (`variation`, `seed`, `placement`)
/// on object poses measured elsewhere (`poses`: name → 4×4 world pose). Returns None when it
/// holds and the reason when it does not.
#[pyfunction]
#[pyo3(signature = (task, variation, seed, placement, poses))]
fn tasks_check(
    task: &str,
    variation: u32,
    seed: u64,
    placement: &str,
    poses: BTreeMap<String, PyReadonlyArray2<'_, f64>>,
) -> PyResult<Option<String>> {
    let instance = task_of(task)?.instance(variation, seed, placement_of(placement)?);
    let mut states = drema_core::episode::ObjectStates::new();
    for (name, m) in poses {
        states.insert(name, pose_of(m.as_slice()?)?);
    }
    Ok(instance.success.check(&states).err())
}

/// The policy camera rig at `size` × `size` pixels: a list of dicts, fixed cameras first, each
/// `name`, `width`, `height`, `fov_y` (radians), `intrinsics` (fx, fy, cx, cy; pixel centres
/// at integers) and either `t_world_camera` (4×4, OpenCV optical frame) or, for the wrist
/// camera, `t_hand_camera` (4×4 in the robot's wrist link).
#[pyfunction]
#[pyo3(signature = (size = 128))]
fn tasks_rig(py: Python<'_>, size: u32) -> PyResult<Bound<'_, PyList>> {
    let rig = drema_sim::rig::CameraRig {
        width: size,
        height: size,
        ..Default::default()
    };
    let out = PyList::empty(py);
    let camera = |name: &str, fov: f64| -> PyResult<Bound<'_, PyDict>> {
        let d = PyDict::new(py);
        let k = PinholeIntrinsics::from_vertical_fov(fov, size, size);
        d.set_item("name", name)?;
        d.set_item("width", size)?;
        d.set_item("height", size)?;
        d.set_item("fov_y", fov)?;
        d.set_item("intrinsics", vec![k.fx, k.fy, k.cx, k.cy])?;
        Ok(d)
    };
    for (name, pose, fov) in &rig.fixed {
        let d = camera(name, *fov)?;
        d.set_item("t_world_camera", array(py, matrix(pose), &[4, 4])?)?;
        out.append(d)?;
    }
    if let Some((pose, fov)) = &rig.wrist {
        let d = camera("wrist", *fov)?;
        d.set_item("t_hand_camera", array(py, matrix(pose), &[4, 4])?)?;
        out.append(d)?;
    }
    Ok(out)
}

/// A Python callable as a drema policy.
struct PyPolicy {
    callable: Py<PyAny>,
    error: Option<PyErr>,
}

impl drema_tasks::evaluate::Policy for PyPolicy {
    fn act(&mut self, o: &drema_tasks::evaluate::PolicyObservation<'_>) -> Option<KeyframeAction> {
        if self.error.is_some() {
            return None;
        }
        Python::attach(|py| {
            let result = (|| -> PyResult<Option<KeyframeAction>> {
                let d = PyDict::new(py);
                d.set_item("keyframe_index", o.keyframe_index)?;
                d.set_item("instruction", o.instruction)?;
                let cams: BTreeMap<String, Vec<CameraObservation>> = o
                    .cameras
                    .iter()
                    .map(|(k, v)| (k.clone(), vec![v.clone()]))
                    .collect();
                d.set_item("cameras", cameras_dict(py, &cams)?)?;
                d.set_item("joint_names", PyList::new(py, &o.joints.names)?)?;
                d.set_item(
                    "joint_positions",
                    array(py, o.joints.positions.clone(), &[o.joints.positions.len()])?,
                )?;
                d.set_item("t_world_tcp", array(py, matrix(&o.tcp), &[4, 4])?)?;
                let out = self.callable.call1(py, (d,))?;
                if out.is_none(py) {
                    return Ok(None);
                }
                let out = out.bind(py);
                let pose: PyReadonlyArray2<f64> = out.get_item("t_world_tcp")?.extract()?;
                let pose = pose_of(pose.as_slice()?)?;
                Ok(Some(KeyframeAction {
                    t_world_tcp: pose,
                    gripper_open: out.get_item("gripper_open")?.extract()?,
                    ignore_collisions: out
                        .get_item("ignore_collisions")
                        .ok()
                        .and_then(|v| v.extract().ok())
                        .unwrap_or(false),
                }))
            })();
            result.unwrap_or_else(|e| {
                self.error = Some(e);
                None
            })
        })
    }
}

/// Evaluates `policy` — a callable taking an observation dict (`keyframe_index`, `instruction`,
/// `cameras` as in `read_episode` with one observation each, `joint_names`,
/// `joint_positions`, `t_world_tcp` 4×4) and returning a dict (`t_world_tcp` 4×4,
/// `gripper_open`, optional `ignore_collisions`) or None to stop — closed-loop on `episodes`
/// instances of `task`. Returns the evaluation as JSON.
#[pyfunction]
#[pyo3(signature = (task, policy, episodes = 10, seed = 1000, placement = "id", max_keyframes = 12, size = 128))]
#[allow(clippy::too_many_arguments)]
fn tasks_evaluate(
    py: Python<'_>,
    task: &str,
    policy: Py<PyAny>,
    episodes: usize,
    seed: u64,
    placement: &str,
    max_keyframes: usize,
    size: u32,
) -> PyResult<String> {
    let task = task_of(task)?;
    let placement = placement_of(placement)?;
    let mut wrapped = PyPolicy {
        callable: policy,
        error: None,
    };
    let mut options = drema_tasks::evaluate::EvaluationOptions {
        max_keyframes,
        ..Default::default()
    };
    options.cameras.width = size;
    options.cameras.height = size;
    let result = py.detach(|| {
        drema_tasks::evaluate::evaluate(&mut wrapped, task, episodes, seed, placement, &options)
    });
    if let Some(e) = wrapped.error {
        return Err(e);
    }
    let evaluation = result.map_err(sim_err)?;
    serde_json::to_string(&evaluation).map_err(|e| DremaError::new_err(e.to_string()))
}

#[pymodule]
fn _drema(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", drema_core::VERSION)?;
    m.add(
        "FORMAT_VERSION",
        drema_core::format::FORMAT_VERSION.to_string(),
    )?;
    m.add("DremaError", m.py().get_type::<DremaError>())?;
    m.add("FormatError", m.py().get_type::<FormatError>())?;
    m.add("WorldError", m.py().get_type::<WorldError>())?;
    m.add("SimError", m.py().get_type::<SimError>())?;
    m.add_class::<WorldModel>()?;
    m.add_function(wrap_pyfunction!(inspect_json, m)?)?;
    m.add_function(wrap_pyfunction!(read_episode, m)?)?;
    m.add_function(wrap_pyfunction!(build, m)?)?;
    m.add_function(wrap_pyfunction!(robot_surface, m)?)?;
    m.add_function(wrap_pyfunction!(generate, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_record, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_scan, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_instance, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_check, m)?)?;
    m.add_function(wrap_pyfunction!(tasks_rig, m)?)?;
    Ok(())
}
