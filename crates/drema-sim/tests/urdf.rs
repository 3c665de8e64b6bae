//! Loading URDFs other than the bundled Panda: package:// resolution over search roots, typed
//! errors for missing or unloadable meshes.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::path::{Path, PathBuf};

use drema_core::geometry::Pose;
use drema_sim::SimError;
use drema_sim::physics::{Scene, SceneOptions};
use drema_sim::robot::{PackageResolver, RobotDescription, RobotModel};

/// A two-link arm whose links use a mesh at `mesh_uri` and a box.
fn two_link_urdf(mesh_uri: &str) -> String {
    format!(
        r#"<robot name="two_link">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="arm"><collision><geometry><mesh filename="{mesh_uri}"/></geometry></collision>
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="arm"/><child link="tip"/><origin xyz="0.3 0 0"/></joint>
</robot>"#
    )
}

fn config() -> Option<RobotDescription> {
    Some(RobotDescription::without_gripper("tip"))
}

/// A closed tetrahedron as ASCII STL.
const TETRA_STL: &str = "solid t
facet normal 0 0 -1
outer loop
vertex 0 0 0
vertex 0.1 0 0
vertex 0 0.1 0
endloop
endfacet
facet normal 0 -1 0
outer loop
vertex 0 0 0
vertex 0 0 0.1
vertex 0.1 0 0
endloop
endfacet
facet normal -1 0 0
outer loop
vertex 0 0 0
vertex 0 0.1 0
vertex 0 0 0.1
endloop
endfacet
facet normal 1 1 1
outer loop
vertex 0.1 0 0
vertex 0 0 0.1
vertex 0 0.1 0
endloop
endfacet
endsolid t
";

fn package_tree() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("share");
    std::fs::create_dir_all(root.join("my_robot/meshes")).unwrap();
    std::fs::write(root.join("my_robot/meshes/arm.stl"), TETRA_STL).unwrap();
    (dir, root)
}

fn write_urdf(dir: &Path, mesh_uri: &str) -> PathBuf {
    let path = dir.join("robot.urdf");
    std::fs::write(&path, two_link_urdf(mesh_uri)).unwrap();
    path
}

#[test]
fn package_uris_resolve_through_search_roots_and_every_link_gets_a_collider() {
    let (dir, root) = package_tree();
    let urdf = write_urdf(dir.path(), "package://my_robot/meshes/arm.stl");
    // Found through a ROS_PACKAGE_PATH-style value listing a wrong root first.
    let search = std::env::join_paths([dir.path().join("nowhere"), root.clone()]).unwrap();
    let resolver = PackageResolver::with_search_paths([], None, Some(search));
    let model = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap();
    assert_eq!(model.dof(), 1);
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_robot(&model, Pose::identity(), &[0.5]).unwrap();
    let links: Vec<String> = scene.link_poses().into_iter().map(|l| l.0).collect();
    assert_eq!(links, vec!["base", "arm"]);
    // The TCP 0.3 m along the arm, turned 0.5 rad about z.
    let tcp = scene.tcp_pose().unwrap().translation.vector;
    assert!((tcp.x - 0.3 * 0.5f64.cos()).abs() < 1e-5 && (tcp.y - 0.3 * 0.5f64.sin()).abs() < 1e-5);
}

/// The same tetrahedron as COLLADA 1.4 (what ROS packages ship as .dae).
const TETRA_DAE: &str = r##"<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="tetra" name="tetra"><mesh>
      <source id="tetra-pos">
        <float_array id="tetra-pos-array" count="12">0 0 0 0.1 0 0 0 0.1 0 0 0 0.1</float_array>
        <technique_common><accessor source="#tetra-pos-array" count="4" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
        </accessor></technique_common>
      </source>
      <vertices id="tetra-vtx"><input semantic="POSITION" source="#tetra-pos"/></vertices>
      <triangles count="4"><input semantic="VERTEX" source="#tetra-vtx" offset="0"/>
        <p>0 2 1 0 1 3 0 3 2 1 2 3</p></triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes><visual_scene id="scene">
    <node id="n"><instance_geometry url="#tetra"/></node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"##;

#[test]
fn collada_and_wavefront_meshes_load_too() {
    let (dir, root) = package_tree();
    std::fs::write(root.join("my_robot/meshes/arm.dae"), TETRA_DAE).unwrap();
    std::fs::write(
        root.join("my_robot/meshes/arm.obj"),
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n",
    )
    .unwrap();
    for ext in ["dae", "obj"] {
        let urdf = write_urdf(dir.path(), &format!("package://my_robot/meshes/arm.{ext}"));
        let resolver = PackageResolver::with_roots_only([root.clone()]);
        let model = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap();
        let mut scene = Scene::new(&SceneOptions::default());
        scene
            .add_robot(&model, Pose::identity(), &[0.0])
            .unwrap_or_else(|e| panic!("{ext}: {e}"));
    }
}

#[test]
fn a_missing_mesh_names_the_uri_and_every_path_searched() {
    let (dir, root) = package_tree();
    let urdf = write_urdf(dir.path(), "package://my_robot/meshes/forearm.stl");
    let resolver = PackageResolver::with_search_paths(
        [root.clone()],
        Some(dir.path().join("other").into()),
        None,
    );
    let err = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap_err();
    match &err {
        SimError::MissingMesh { uri, searched } => {
            assert_eq!(uri, "package://my_robot/meshes/forearm.stl");
            // Both roots, then the URDF's own folder: as the folder holding the package, as
            // the package's root, and its parent as the package's root.
            assert_eq!(searched.len(), 5, "{searched:?}");
            assert_eq!(searched[0], root.join("my_robot/meshes/forearm.stl"));
            assert_eq!(searched[2], dir.path().join("my_robot/meshes/forearm.stl"));
            assert_eq!(searched[3], dir.path().join("meshes/forearm.stl"));
        }
        other => panic!("{other:?}"),
    }
    let text = err.to_string();
    for needle in [
        "forearm.stl",
        "share",
        "--package-path",
        "DREMA_PACKAGE_PATH",
        "ROS_PACKAGE_PATH",
        "AMENT_PREFIX_PATH",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
}

#[test]
fn a_package_uri_cannot_climb_out_of_its_root() {
    let (dir, root) = package_tree();
    std::fs::write(dir.path().join("outside.stl"), TETRA_STL).unwrap();
    let urdf = write_urdf(dir.path(), "package://my_robot/../../outside.stl");
    let resolver = PackageResolver::with_roots_only([root]);
    let err = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap_err();
    assert!(matches!(err, SimError::PathEscapesRoot { .. }), "{err:?}");
}

#[test]
fn a_mesh_that_does_not_load_is_a_typed_error_not_a_silently_missing_collider() {
    let (dir, root) = package_tree();
    std::fs::write(
        root.join("my_robot/meshes/broken.stl"),
        b"\x00\x01 definitely not an STL",
    )
    .unwrap();
    let urdf = write_urdf(dir.path(), "package://my_robot/meshes/broken.stl");
    let resolver = PackageResolver::with_roots_only([root]);
    let model = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap();
    let mut scene = Scene::new(&SceneOptions::default());
    let err = scene
        .add_robot(&model, Pose::identity(), &[0.0])
        .unwrap_err();
    match &err {
        SimError::MissingCollider { link, detail } => {
            assert_eq!(link, "arm");
            assert!(detail.contains("broken.stl"), "{detail}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_bad_urdf_is_a_typed_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.urdf");
    std::fs::write(
        &path,
        "<robot name='x'><link name='a'/><joint name='j' type='revolute'>",
    )
    .unwrap();
    let err = RobotModel::from_urdf_file(&path, &PackageResolver::with_roots_only([]), config())
        .unwrap_err();
    assert!(
        matches!(err, SimError::Urdf { .. }) && err.to_string().contains("bad.urdf"),
        "{err}"
    );
    let missing = RobotModel::from_urdf_file(
        &dir.path().join("none.urdf"),
        &PackageResolver::with_roots_only([]),
        config(),
    )
    .unwrap_err();
    assert!(missing.to_string().contains("none.urdf"));
    std::fs::write(dir.path().join("x.stl"), TETRA_STL).unwrap();
    let no_tcp = RobotModel::from_urdf_str(
        &two_link_urdf("x.stl"),
        dir.path(),
        &PackageResolver::with_roots_only([]),
        Some(RobotDescription::without_gripper("hand")),
    );
    let text = no_tcp.unwrap_err().to_string();
    assert!(
        text.contains("\"hand\"") && text.contains("TCP link"),
        "{text}"
    );
}

#[test]
fn ament_prefixes_are_searched_in_their_share_folders() {
    let (dir, _) = package_tree();
    std::fs::create_dir_all(dir.path().join("elsewhere")).unwrap();
    let urdf = write_urdf(
        &dir.path().join("elsewhere"),
        "package://my_robot/meshes/arm.stl",
    );
    // ROS 2 installs package `my_robot` at <prefix>/share/my_robot: the prefix is dir.
    let prefixes =
        std::env::join_paths([dir.path().join("nowhere"), dir.path().to_path_buf()]).unwrap();
    let resolver = PackageResolver::with_roots_only([]).with_ament_prefixes(Some(prefixes));
    assert_eq!(resolver.roots()[1], dir.path().join("share"));
    let model = RobotModel::from_urdf_file(&urdf, &resolver, config()).unwrap();
    assert!(model.notes.is_empty(), "{:?}", model.notes);
}

#[test]
fn a_package_in_no_root_is_found_beside_the_urdf_as_pybullet_does_with_a_note() {
    // pybullet_data's layout: franka_panda/panda.urdf names package://meshes/… and the
    // meshes folder sits beside it.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("meshes")).unwrap();
    std::fs::write(dir.path().join("meshes/arm.stl"), TETRA_STL).unwrap();
    let urdf = write_urdf(dir.path(), "package://meshes/arm.stl");
    let model =
        RobotModel::from_urdf_file(&urdf, &PackageResolver::with_roots_only([]), config()).unwrap();
    assert_eq!(model.notes.len(), 1, "{:?}", model.notes);
    assert!(
        model.notes[0].contains("\"meshes\"") && model.notes[0].contains("--package-path"),
        "{}",
        model.notes[0]
    );
    // ROS's layout: <package>/urdf/robot.urdf names package://<package>/meshes/…
    let ros = tempfile::tempdir().unwrap();
    let package = ros.path().join("my_robot");
    std::fs::create_dir_all(package.join("urdf")).unwrap();
    std::fs::create_dir_all(package.join("meshes")).unwrap();
    std::fs::write(package.join("meshes/arm.stl"), TETRA_STL).unwrap();
    let urdf = write_urdf(&package.join("urdf"), "package://my_robot/meshes/arm.stl");
    let model =
        RobotModel::from_urdf_file(&urdf, &PackageResolver::with_roots_only([]), config()).unwrap();
    let arm = &model.urdf.links[1].collision[0].geometry;
    assert!(
        matches!(arm, rapier3d_urdf::urdf_rs::Geometry::Mesh { filename, .. }
            if filename.ends_with("my_robot/meshes/arm.stl")),
        "{arm:?}"
    );
}

/// A two-finger gripper arm: two revolute arm joints, a hand, a driven prismatic finger and a
/// second finger that mimics it (the Panda's pattern), all primitives.
fn gripper_arm_urdf() -> &'static str {
    r#"<robot name="gripper_arm">
  <link name="world"/>
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="upper"><collision><geometry><box size="0.05 0.05 0.3"/></geometry></collision></link>
  <link name="hand"><collision><geometry><box size="0.05 0.1 0.02"/></geometry></collision></link>
  <link name="left"><collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision></link>
  <link name="right"><collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision></link>
  <link name="hand_tcp"/>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/><origin xyz="0 0 0.2"/></joint>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="hand"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
  <joint name="finger_left" type="prismatic"><parent link="hand"/><child link="left"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.03" effort="20" velocity="0.2"/></joint>
  <joint name="finger_right" type="prismatic"><parent link="hand"/><child link="right"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.03" effort="20" velocity="0.2"/>
    <mimic joint="finger_left"/></joint>
  <joint name="grasp" type="fixed"><parent link="hand"/><child link="hand_tcp"/><origin xyz="0 0 0.05"/></joint>
</robot>"#
}

fn load_gripper_arm(description: Option<&str>) -> Result<RobotModel, SimError> {
    let d = description
        .map(|t| RobotDescription::from_toml(t, "robot.toml"))
        .transpose()?;
    RobotModel::from_urdf_str(
        gripper_arm_urdf(),
        Path::new("."),
        &PackageResolver::with_roots_only([]),
        d,
    )
}

#[test]
fn without_a_description_the_chain_gripper_and_tcp_are_inferred_and_said() {
    let model = load_gripper_arm(None).unwrap();
    assert_eq!(model.arm_joint_names(), ["shoulder", "elbow"]);
    assert_eq!(model.description.tcp.link, "hand_tcp");
    let names: Vec<&str> = model
        .gripper
        .iter()
        .map(|g| g.joint.name.as_str())
        .collect();
    assert_eq!(names, ["finger_left", "finger_right"]);
    assert_eq!(
        (model.gripper[0].open, model.gripper[0].closed),
        (0.03, 0.0)
    );
    assert_eq!(model.gripper[1].mimics.as_ref().unwrap().0, "finger_left");
    assert_eq!(model.rest(), [0.0, 0.0]);
    // One mimic joint per drive: it keeps a drive of its own (the Panda's fingers).
    assert_eq!(
        model.description.gripper.as_ref().unwrap().mimic_effort,
        None
    );
    assert_eq!(model.gripper[1].effort, 20.0);
    let notes = model.notes.join("\n");
    for needle in ["gripper", "TCP", "hand_tcp", "rest", "no robot description"] {
        assert!(notes.contains(needle), "{needle}: {notes}");
    }
    // It simulates: the gripper opens and closes between its inferred positions.
    let mut scene = Scene::new(&SceneOptions::default());
    scene
        .add_robot(&model, Pose::identity(), &[0.0, 0.0])
        .unwrap();
    let open = scene.gripper_positions().unwrap();
    assert!(open.iter().all(|q| (q - 0.03).abs() < 1e-4), "{open:?}");
    scene.command_gripper(0.0).unwrap();
    scene.step_n(240);
    let closed = scene.gripper_positions().unwrap();
    assert!(closed.iter().all(|q| q.abs() < 2e-3), "{closed:?}");
}

#[test]
fn a_description_drives_tcp_offset_base_link_rest_and_gains() {
    let model = load_gripper_arm(Some(
        r#"
base_link = "base"
rest = [0.1, 0.2]
[tcp]
link = "hand"
xyz = [0.0, 0.0, 0.05]
[gripper]
joints = ["finger_left"]
open = [0.025]
closed = [0.0]
effort = [5.0]
[gains]
arm_stiffness = 900.0
armature = [0.1, 0.1]
"#,
    ))
    .unwrap();
    assert!(model.notes.is_empty(), "{:?}", model.notes);
    // The base frame is `base`, 0.2 m above the URDF's root.
    assert!((model.t_root_base.translation.vector.z - 0.2).abs() < 1e-12);
    let links: std::collections::BTreeMap<String, Pose> = model
        .link_poses_for(&drema_core::episode::JointState::from_positions(
            vec!["shoulder".into(), "elbow".into()],
            vec![0.0, 0.0],
        ))
        .into_iter()
        .collect();
    assert!(links["base"].translation.vector.norm() < 1e-12);
    assert!((links["world"].translation.vector.z + 0.2).abs() < 1e-12);
    // TCP offset 5 cm along the hand's z: at zero, 0.05 + 0.3 + 0.05 above the base.
    let tcp = model.fk(&[0.0, 0.0]);
    assert!((tcp.translation.vector.z - 0.40).abs() < 1e-12, "{tcp}");
    // …and it is the same point as the hand_tcp link.
    assert!((links["hand_tcp"].translation.vector - tcp.translation.vector).norm() < 1e-12);
    assert_eq!(model.rest(), [0.1, 0.2]);
    assert_eq!(model.gripper[1].open, 0.025);
    assert_eq!(model.gripper[1].effort, 5.0);
    // In physics the TCP rides on the hand with the same offset, the base where it is put.
    let mut scene = Scene::new(&SceneOptions::default());
    let base = Pose::translation(0.3, 0.0, 0.0);
    scene.add_robot(&model, base, &[0.1, 0.2]).unwrap();
    let expected = base * model.fk(&[0.1, 0.2]);
    let got = scene.tcp_pose().unwrap();
    assert!(
        (got.translation.vector - expected.translation.vector).norm() < 1e-5,
        "{got} vs {expected}"
    );
}

#[test]
fn a_linkage_of_mimic_joints_is_inferred_passive_and_said() {
    // A third jaw that also mimics the driven finger: two mimic joints for one drive.
    let urdf = gripper_arm_urdf().replace(
        "  <joint name=\"grasp\"",
        "  <link name=\"mid\"><collision><geometry><box size=\"0.01 0.01 0.04\"/></geometry></collision></link>
  <joint name=\"finger_mid\" type=\"prismatic\"><parent link=\"hand\"/><child link=\"mid\"/>
    <axis xyz=\"1 0 0\"/><limit lower=\"0\" upper=\"0.03\" effort=\"20\" velocity=\"0.2\"/>
    <mimic joint=\"finger_left\"/></joint>
  <joint name=\"grasp\"",
    );
    let model = RobotModel::from_urdf_str(
        &urdf,
        Path::new("."),
        &PackageResolver::with_roots_only([]),
        None,
    )
    .unwrap();
    assert_eq!(model.gripper.len(), 3);
    assert_eq!(
        model.description.gripper.as_ref().unwrap().mimic_effort,
        Some(0.0)
    );
    assert!(model.gripper[1..].iter().all(|g| g.effort == 0.0));
    let notes = model.notes.join("\n");
    assert!(notes.contains("2 mimic joints are passive"), "{notes}");
}

#[test]
fn passive_mimic_joints_follow_their_driven_joint_through_the_coupling_alone() {
    let model = load_gripper_arm(Some(
        r#"
[tcp]
link = "hand"
[gripper]
joints = ["finger_left"]
open = [0.03]
closed = [0.0]
effort = [20.0]
mimic_effort = 0.0
"#,
    ))
    .unwrap();
    assert_eq!(model.gripper[0].effort, 20.0);
    assert_eq!(
        model.gripper[1].effort, 0.0,
        "the mimic joint has no drive of its own"
    );
    let mut scene = Scene::new(&SceneOptions::default());
    scene
        .add_robot(&model, Pose::identity(), &[0.0, 0.0])
        .unwrap();
    scene.command_gripper(0.0).unwrap();
    scene.step_n(240);
    let closed = scene.gripper_positions().unwrap();
    // The passive finger closes with the driven one, moved by the coupling alone.
    assert!(closed.iter().all(|q| q.abs() < 2e-3), "{closed:?}");
    scene.command_gripper(1.0).unwrap();
    scene.step_n(240);
    let open = scene.gripper_positions().unwrap();
    assert!(open.iter().all(|q| (q - 0.03).abs() < 2e-3), "{open:?}");
}

#[test]
fn descriptions_that_do_not_fit_their_urdf_are_typed_errors_naming_what_is_missing() {
    let cases = [
        (
            "[tcp]\nlink = \"nose\"\n",
            vec!["\"nose\"", "TCP link", "hand_tcp"],
        ),
        (
            "base_link = \"left\"\n[tcp]\nlink = \"hand\"\n",
            vec!["does not reach the base link", "\"left\""],
        ),
        (
            "arm_joints = [\"shoulder\", \"wrist\"]\n[tcp]\nlink = \"hand\"\n",
            vec!["\"wrist\"", "arm joint", "shoulder, elbow"],
        ),
        (
            "arm_joints = [\"elbow\"]\n[tcp]\nlink = \"hand\"\n",
            vec!["arm_joints", "shoulder, elbow"],
        ),
        (
            "[tcp]\nlink = \"hand\"\n[gripper]\njoints = [\"jaw\"]\nopen = [0.1]\nclosed = [0.0]\n",
            vec!["no joint named \"jaw\"", "gripper joint", "finger_left"],
        ),
        (
            "[tcp]\nlink = \"hand\"\n[gripper]\njoints = [\"finger_left\"]\nopen = [0.1]\nclosed = []\n",
            vec!["1 joints but 1 open and 0 closed"],
        ),
        (
            "[tcp]\nlink = \"left\"\n[gripper]\njoints = [\"finger_left\"]\nopen = [0.1]\nclosed = [0.0]\n",
            vec!["lies on the chain", "finger"],
        ),
        (
            "rest = [0.0]\n[tcp]\nlink = \"hand\"\n",
            vec!["rest posture has 1 values for 2 arm joints"],
        ),
        (
            "[tcp]\nlink = \"hand\"\nxzy = [0, 0, 1]\n",
            vec!["unknown field", "xzy"],
        ),
        (
            "[tcp]\nlink = \"hand\"\n[gripper]\njoints = [\"finger_left\"]\nopen = [0.03]\nclosed = [0.0]\nmimic_effort = -1.0\n",
            vec!["mimic_effort is -1", "0 or more"],
        ),
    ];
    for (toml, needles) in cases {
        let err = load_gripper_arm(Some(toml)).unwrap_err().to_string();
        for n in needles {
            assert!(err.contains(n), "{toml:?}: {n:?} not in {err}");
        }
    }
}

#[test]
fn the_bundled_panda_is_one_description_and_round_trips_through_toml() {
    let panda = RobotModel::panda();
    let d = &panda.description;
    assert_eq!(d.tcp.link, "panda_tcp");
    assert_eq!(d.rest.as_deref(), Some(&drema_sim::robot::PANDA_REST[..]));
    let names: Vec<&str> = panda
        .gripper
        .iter()
        .map(|g| g.joint.name.as_str())
        .collect();
    assert_eq!(names, ["panda_finger_joint1", "panda_finger_joint2"]);
    assert_eq!(
        (panda.gripper[1].open, panda.gripper[1].closed),
        (0.04, 0.0)
    );
    assert_eq!(panda.wrist_link(), "panda_hand");
    let back = RobotDescription::from_toml(&d.to_toml(), "round trip").unwrap();
    assert_eq!(&back, d);
    // Inferred from the URDF alone, the Panda gets the same chain, gripper and TCP.
    let inferred = RobotModel::from_urdf_str(
        drema_sim::robot::PANDA_URDF,
        Path::new("."),
        &PackageResolver::with_roots_only([]),
        None,
    )
    .unwrap();
    assert_eq!(inferred.arm_joint_names(), panda.arm_joint_names());
    assert_eq!(inferred.description.tcp.link, "panda_tcp");
    assert_eq!(inferred.gripper.len(), 2);
}
