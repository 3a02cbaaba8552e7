//! visualization_msgs: RViz markers (and sensor_msgs/CompressedImage, one of the Marker's fields).

use serde::{Deserialize, Serialize};

use super::{ColorRGBA, Duration, Header, Point, Pose, Vector3};

/// sensor_msgs/CompressedImage (a Marker field; always empty here).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

/// visualization_msgs/UVCoordinate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UVCoordinate {
    pub u: f32,
    pub v: f32,
}

/// visualization_msgs/MeshFile (a Marker field; always empty here).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}

/// visualization_msgs/Marker, every field of the Jazzy definition in its order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    #[serde(rename = "type")]
    pub marker_type: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRGBA,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UVCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const LINE_LIST: i32 = 5;
    pub const SPHERE_LIST: i32 = 7;
    pub const ADD: i32 = 0;
    pub const DELETEALL: i32 = 3;
}

/// visualization_msgs/MarkerArray (output, `grasp/markers`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, payload};
    use super::super::Time;
    use super::*;

    #[test]
    fn marker_round_trips_with_every_field() {
        let m = Marker {
            header: Header { stamp: Time::new(5, 6), frame_id: "f".into() },
            ns: "grasp_0".into(),
            id: 3,
            marker_type: Marker::LINE_LIST,
            points: vec![Point { x: 1.0, y: 2.0, z: 3.0 }; 4],
            colors: vec![ColorRGBA { r: 1.0, g: 0.5, b: 0.0, a: 1.0 }],
            texture: CompressedImage {
                format: "png".into(),
                data: vec![1, 2, 3],
                ..Default::default()
            },
            uv_coordinates: vec![UVCoordinate { u: 0.5, v: 0.25 }],
            mesh_file: MeshFile { filename: "x.stl".into(), data: vec![9] },
            mesh_use_embedded_materials: true,
            ..Default::default()
        };
        let arr = MarkerArray { markers: vec![m.clone(), Marker { id: 4, ..m }] };
        assert_eq!(back::<MarkerArray>(&payload(&arr)), arr);
    }
}
