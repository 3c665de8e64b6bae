//! drema's own JSON records and their JSON Schemas, generated from the same types that encode
//! them so the schema in every file is what the writer actually writes.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::geometry::PoseRecord;

/// Schema name of `/drema/keyframe` messages.
pub const KEYFRAME_SCHEMA: &str = "drema.Keyframe";
/// Schema name of `/drema/objects` messages.
pub const OBJECT_STATES_SCHEMA: &str = "drema.ObjectStates";

/// One keyframe action (`/drema/keyframe`), JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "drema.Keyframe")]
pub struct KeyframeRecord {
    /// Position of the keyframe in the episode, 0-based.
    pub index: u32,
    /// T_world_tcp: the target pose of the tool centre point (between the fingertips) in the
    /// world frame; metres, quaternion x, y, z, w.
    pub ee_pose: PoseRecord,
    /// true = gripper open at this keyframe, false = closed.
    pub gripper_open: bool,
    /// Whether the motion to this keyframe may ignore collisions (RLBench semantics).
    pub ignore_collisions: bool,
}

/// Every object's pose at one keyframe (`/drema/objects`), JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "drema.ObjectStates")]
pub struct ObjectStatesRecord {
    /// T_world_object by object name; metres, quaternion x, y, z, w.
    pub objects: BTreeMap<String, PoseRecord>,
}

/// Every drema JSON record's schema name and JSON Schema, as embedded in episode files.
pub fn record_schemas() -> Vec<(&'static str, Vec<u8>)> {
    vec![
        (KEYFRAME_SCHEMA, json_schema_of::<KeyframeRecord>()),
        (OBJECT_STATES_SCHEMA, json_schema_of::<ObjectStatesRecord>()),
    ]
}

/// The JSON Schema (draft 2020-12) of `T`, as bytes to store in an MCAP schema record.
pub fn json_schema_of<T: JsonSchema>() -> Vec<u8> {
    let schema = schemars::schema_for!(T);
    serde_json::to_vec_pretty(&schema).expect("a JSON Schema always serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_name_every_field() {
        let s: serde_json::Value =
            serde_json::from_slice(&json_schema_of::<KeyframeRecord>()).unwrap();
        let props = s["properties"].as_object().unwrap();
        for key in ["index", "ee_pose", "gripper_open", "ignore_collisions"] {
            assert!(props.contains_key(key), "{key} missing from {s}");
        }
        assert_eq!(s["title"], "drema.Keyframe");
        let o: serde_json::Value =
            serde_json::from_slice(&json_schema_of::<ObjectStatesRecord>()).unwrap();
        assert!(o["properties"]["objects"].is_object());
    }
}
