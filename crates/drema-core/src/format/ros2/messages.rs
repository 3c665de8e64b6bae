//! Serde mirrors of the ROS 2 messages the importer reads, in CDR field order, and their decoding.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::geometry::Pose;

// ---- serde mirrors of the ROS 2 messages (field order is the CDR layout) ----

#[derive(Debug, Clone, Deserialize)]
pub(super) struct Time {
    pub(super) sec: i32,
    pub(super) nanosec: u32,
}

impl Time {
    pub(super) fn ns(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct Header {
    pub(super) stamp: Time,
    pub(super) frame_id: String,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct Image {
    pub(super) header: Header,
    pub(super) height: u32,
    pub(super) width: u32,
    pub(super) encoding: String,
    pub(super) is_bigendian: u8,
    pub(super) step: u32,
    pub(super) data: Vec<u8>,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct CompressedImage {
    pub(super) header: Header,
    pub(super) format: String,
    pub(super) data: Vec<u8>,
}

#[derive(Debug, Clone, Deserialize)]
#[allow(dead_code)] // every field is read by CDR position
pub(super) struct RegionOfInterest {
    pub(super) x_offset: u32,
    pub(super) y_offset: u32,
    pub(super) height: u32,
    pub(super) width: u32,
    pub(super) do_rectify: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[allow(dead_code)] // every field is read by CDR position
pub(super) struct CameraInfo {
    pub(super) header: Header,
    pub(super) height: u32,
    pub(super) width: u32,
    pub(super) distortion_model: String,
    pub(super) d: Vec<f64>,
    pub(super) k: [f64; 9],
    pub(super) r: [f64; 9],
    pub(super) p: [f64; 12],
    pub(super) binning_x: u32,
    pub(super) binning_y: u32,
    pub(super) roi: RegionOfInterest,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct JointStateMsg {
    pub(super) header: Header,
    pub(super) name: Vec<String>,
    pub(super) position: Vec<f64>,
    pub(super) velocity: Vec<f64>,
    pub(super) effort: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct Vector3 {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct QuaternionMsg {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
    pub(super) w: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct Transform {
    pub(super) translation: Vector3,
    pub(super) rotation: QuaternionMsg,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct TransformStamped {
    pub(super) header: Header,
    pub(super) child_frame_id: String,
    pub(super) transform: Transform,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct TfMessage {
    pub(super) transforms: Vec<TransformStamped>,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct PoseMsg {
    pub(super) position: Vector3,
    pub(super) orientation: QuaternionMsg,
}

#[derive(Debug, Clone, Deserialize)]
pub(super) struct PoseStamped {
    pub(super) header: Header,
    pub(super) pose: PoseMsg,
}

pub(super) fn pose_of(t: &Vector3, q: &QuaternionMsg) -> Option<Pose> {
    let quat = Quaternion::new(q.w, q.x, q.y, q.z);
    let n = quat.norm();
    if !n.is_finite() || n <= 1e-9 || ![t.x, t.y, t.z].iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(quat),
    ))
}
