//! Forward kinematics of any URDF as drema computes it, for comparison with other simulators:
//!
//!     cargo run -p drema-sim --example urdf_fk -- ROBOT.urdf PACKAGE_ROOT TCP_LINK CONFIGS.json
//!
//! CONFIGS.json is a list of arm joint vectors (radians, base to tip). Prints, per
//! configuration, every link's world pose `[x, y, z, qx, qy, qz, qw]` twice: from drema's f64
//! kinematic chain (`chain`, the links on the base–TCP path) and from the rapier multibody the
//! URDF was loaded into (`rapier`, every simulated link).

use std::collections::BTreeMap;
use std::path::PathBuf;

use drema_core::geometry::{Pose, position, xyzw};
use drema_sim::physics::{Scene, SceneOptions};
use drema_sim::robot::{PackageResolver, RobotConfig, RobotModel};

fn flat(p: &Pose) -> Vec<f64> {
    let mut v = position(p).to_vec();
    v.extend(xyzw(&p.rotation));
    v
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [urdf, root, tcp, configs] = args.as_slice() else {
        return Err("usage: urdf_fk ROBOT.urdf PACKAGE_ROOT TCP_LINK CONFIGS.json".into());
    };
    let resolver = PackageResolver::with_roots_only([PathBuf::from(root)]);
    let model = RobotModel::from_urdf_file(urdf.as_ref(), &resolver, RobotConfig::panda(tcp))?;
    let configs: Vec<Vec<f64>> = serde_json::from_str(&std::fs::read_to_string(configs)?)?;
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_robot(&model, Pose::identity(), &model.rest())?;
    let mut out = Vec::new();
    for q in &configs {
        scene.set_robot_configuration(q, 0.02)?;
        let chain: BTreeMap<String, Vec<f64>> = model
            .chain_poses(q)
            .iter()
            .map(|(n, p)| (n.clone(), flat(p)))
            .collect();
        let rapier: BTreeMap<String, Vec<f64>> = scene
            .link_poses()
            .iter()
            .map(|(n, p)| (n.clone(), flat(p)))
            .collect();
        out.push(serde_json::json!({ "chain": chain, "rapier": rapier }));
    }
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
