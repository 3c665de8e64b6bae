//! Forward kinematics of any URDF as drema computes it, for comparison with other simulators:
//!
//!     cargo run -p drema-sim --example urdf_fk -- ROBOT.urdf CONFIGS.json \
//!         [--robot robot.toml] [--package-path DIR]...
//!
//! The robot is driven by its description (`--robot`), else by the one drema infers from the
//! URDF (what was assumed goes to stderr). CONFIGS.json is a list of joint states, each an
//! object `{joint name: position}` (radians or metres; joints left out are at 0, mimic joints
//! follow their leader). Prints, per configuration, every link's base-frame pose
//! `[x, y, z, qx, qy, qz, qw]` three times: from drema's f64 kinematics of the whole URDF tree
//! (`links`), from its base–TCP chain (`chain`, plus the TCP as `"tcp"`), and from the rapier
//! multibody the URDF was loaded into (`rapier`, every simulated link, f32).

use std::collections::BTreeMap;
use std::path::PathBuf;

use drema_core::episode::JointState;
use drema_core::geometry::{Pose, position, xyzw};
use drema_sim::physics::{Scene, SceneOptions};
use drema_sim::robot::{PackageResolver, RobotDescription, RobotModel};

fn flat(p: &Pose) -> Vec<f64> {
    let mut v = position(p).to_vec();
    v.extend(xyzw(&p.rotation));
    v
}

const USAGE: &str =
    "usage: urdf_fk ROBOT.urdf CONFIGS.json [--robot robot.toml] [--package-path DIR]...";

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut positional = Vec::new();
    let mut description = None;
    let mut roots = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--robot" => description = Some(PathBuf::from(args.next().ok_or(USAGE)?)),
            "--package-path" => roots.push(PathBuf::from(args.next().ok_or(USAGE)?)),
            _ => positional.push(a),
        }
    }
    let [urdf, configs] = positional.as_slice() else {
        return Err(USAGE.into());
    };
    let description = description
        .map(|p| RobotDescription::load(&p))
        .transpose()?;
    let resolver = PackageResolver::with_roots_only(roots);
    let model = RobotModel::from_urdf_file(urdf.as_ref(), &resolver, description)?;
    for note in &model.notes {
        eprintln!("note: {note}");
    }
    let configs: Vec<BTreeMap<String, f64>> =
        serde_json::from_str(&std::fs::read_to_string(configs)?)?;
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_robot(&model, Pose::identity(), &model.rest())?;
    let arm = model.arm_joint_names();
    let mut out = Vec::new();
    for config in &configs {
        let joints = JointState::from_positions(
            config.keys().cloned().collect(),
            config.values().copied().collect(),
        );
        let q: Vec<f64> = arm
            .iter()
            .map(|n| config.get(n).copied().unwrap_or(0.0))
            .collect();
        let links: BTreeMap<String, Vec<f64>> = model
            .link_poses_for(&joints)
            .iter()
            .map(|(n, p)| (n.clone(), flat(p)))
            .collect();
        let mut chain: BTreeMap<String, Vec<f64>> = model
            .chain_poses(&q)
            .iter()
            .map(|(n, p)| (n.clone(), flat(p)))
            .collect();
        chain.insert("tcp".into(), flat(&model.fk(&q)));
        scene.set_robot_configuration(&q, model.gripper_fraction(&joints).unwrap_or(1.0))?;
        let rapier: BTreeMap<String, Vec<f64>> = scene
            .link_poses()
            .iter()
            .map(|(n, p)| (n.clone(), flat(p)))
            .collect();
        out.push(serde_json::json!({ "links": links, "chain": chain, "rapier": rapier }));
    }
    println!(
        "{}",
        serde_json::json!({
            "arm_joints": arm,
            "gripper_joints": model.gripper.iter().map(|g| g.joint.name.clone()).collect::<Vec<_>>(),
            "tcp_link": model.description.tcp.link,
            "configs": out,
        })
    );
    Ok(())
}
