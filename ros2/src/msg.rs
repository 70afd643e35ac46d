//! The ROS 2 messages the node speaks, as plain serde structs in their `.msg` field order
//! (CDR is positional: a field out of order is another message). Layouts are ROS 2 Jazzy's;
//! DDS type names are `<package>::msg::dds_::<Type>_`, which [`Msg::TYPE`] gives to
//! `ros2-client`.

use serde::{Deserialize, Serialize};

/// A message type of the node: its package and name (`std_msgs`, `Float64MultiArray`).
pub trait Msg {
    /// (package, type).
    const TYPE: (&'static str, &'static str);
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0 ≤ nanosec < 10⁹.
    pub nanosec: u32,
}

impl Time {
    /// The time `t` seconds after the epoch (clamped to the i32 seconds ROS 2 carries).
    pub fn from_secs(t: f64) -> Self {
        let t = t.max(0.0);
        let sec = t.floor();
        Time {
            sec: sec.min(f64::from(i32::MAX)) as i32,
            nanosec: (((t - sec) * 1e9) as u32).min(999_999_999),
        }
    }

    /// Now, on the system clock.
    pub fn now() -> Self {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Time {
            sec: d.as_secs().min(i32::MAX as u64) as i32,
            nanosec: d.subsec_nanos(),
        }
    }

    /// Seconds.
    pub fn secs(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame.
    pub frame_id: String,
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// Its label.
    pub label: String,
    /// Its size.
    pub size: u32,
    /// Its stride.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// The dimensions (none: a plain vector).
    pub dim: Vec<MultiArrayDimension>,
    /// Offset of the first value.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`: the state in (`~/state`) and the command out
/// (`~/command`), a plain vector in the model's state or input order.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// The layout (the node sends one dimension labelled with the vector's meaning and
    /// ignores it on input: `data` alone is read).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}

impl Msg for Float64MultiArray {
    const TYPE: (&'static str, &'static str) = ("std_msgs", "Float64MultiArray");
}

impl Float64MultiArray {
    /// A vector labelled `label`.
    pub fn vector(label: &str, data: &[f64]) -> Self {
        Float64MultiArray {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension {
                    label: label.to_owned(),
                    size: data.len() as u32,
                    stride: data.len() as u32,
                }],
                data_offset: 0,
            },
            data: data.to_vec(),
        }
    }
}

/// `sensor_msgs/msg/JointState`: the state in (`joint_states`), and goals (`~/goal`) and
/// parameters (`~/parameters`) as names with values.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// The joints' (or states', parameters') names.
    pub name: Vec<String>,
    /// Their positions (values).
    pub position: Vec<f64>,
    /// Their velocities (empty: none).
    pub velocity: Vec<f64>,
    /// Their efforts (empty: none).
    pub effort: Vec<f64>,
}

impl Msg for JointState {
    const TYPE: (&'static str, &'static str) = ("sensor_msgs", "JointState");
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/PointStamped`: the endpoint's target (`~/target`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Point,
}

impl Msg for PointStamped {
    const TYPE: (&'static str, &'static str) = ("geometry_msgs", "PointStamped");
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `nav_msgs/msg/Path`: the endpoint's predicted trajectory (`~/plan`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// Stamp and frame.
    pub header: Header,
    /// The poses, one per stage.
    pub poses: Vec<PoseStamped>,
}

impl Msg for Path {
    const TYPE: (&'static str, &'static str) = ("nav_msgs", "Path");
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `std_msgs/msg/ColorRGBA`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RosDuration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// `sensor_msgs/msg/CompressedImage` (empty in the node's markers).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// Its format.
    pub format: String,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/UVCoordinate`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UvCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// Its name.
    pub filename: String,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker` (Jazzy's fields): the predicted set (`~/predicted_set`),
/// a sphere about the endpoint of x̂.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace.
    pub ns: String,
    /// Id.
    pub id: i32,
    /// Shape (2: a sphere).
    #[serde(rename = "type")]
    pub kind: i32,
    /// 0: add or modify, 2: delete.
    pub action: i32,
    /// Where.
    pub pose: Pose,
    /// Size (a sphere's diameters).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRgba,
    /// How long it lives (0: for ever).
    pub lifetime: RosDuration,
    /// Re-framed every update.
    pub frame_locked: bool,
    /// Points (none).
    pub points: Vec<Point>,
    /// Their colours (none).
    pub colors: Vec<ColorRgba>,
    /// Texture resource (none).
    pub texture_resource: String,
    /// Texture (none).
    pub texture: CompressedImage,
    /// Texture coordinates (none).
    pub uv_coordinates: Vec<UvCoordinate>,
    /// Text (none).
    pub text: String,
    /// Mesh resource (none).
    pub mesh_resource: String,
    /// Mesh file (none).
    pub mesh_file: MeshFile,
    /// Use the mesh's materials.
    pub mesh_use_embedded_materials: bool,
}

impl Msg for Marker {
    const TYPE: (&'static str, &'static str) = ("visualization_msgs", "Marker");
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// The value.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus` levels.
pub mod level {
    /// OK.
    pub const OK: u8 = 0;
    /// WARN.
    pub const WARN: u8 = 1;
    /// ERROR.
    pub const ERROR: u8 = 2;
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`level`].
    pub level: u8,
    /// Who (`smpc: <model>`).
    pub name: String,
    /// What.
    pub message: String,
    /// The hardware (the model's name).
    pub hardware_id: String,
    /// The figures.
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/msg/DiagnosticArray` (`diagnostics`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp and frame.
    pub header: Header,
    /// The statuses.
    pub status: Vec<DiagnosticStatus>,
}

impl Msg for DiagnosticArray {
    const TYPE: (&'static str, &'static str) = ("diagnostic_msgs", "DiagnosticArray");
}
