//! Loading URDFs other than the bundled Panda: package:// resolution over search roots, typed
//! errors for missing or unloadable meshes.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::path::{Path, PathBuf};

use drema_core::geometry::Pose;
use drema_sim::SimError;
use drema_sim::physics::{Scene, SceneOptions};
use drema_sim::robot::{PackageResolver, RobotConfig, RobotModel};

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

fn config() -> RobotConfig {
    RobotConfig {
        tcp_link: "tip".into(),
        gripper_joints: vec![],
        gripper_open: 0.0,
        gripper_closed: 0.0,
        rest: vec![],
        arm_armature: vec![],
    }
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
            assert_eq!(searched.len(), 2);
        }
        other => panic!("{other:?}"),
    }
    let text = err.to_string();
    assert!(
        text.contains("forearm.stl") && text.contains("share"),
        "{text}"
    );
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
    let no_tcp = RobotModel::from_urdf_str(
        &two_link_urdf("x.stl"),
        dir.path(),
        &PackageResolver::with_roots_only([]),
        RobotConfig {
            tcp_link: "hand".into(),
            ..config()
        },
    );
    assert!(no_tcp.is_err());
}
