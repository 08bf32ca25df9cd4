//! The ROS 2 messages the bridge exchanges, as plain serde structs in the field order of their `.msg`
//! definitions (ROS 2 Humble / Jazzy), which is what CDR, DDS's wire encoding, needs: a struct is its fields in
//! order, a sequence is a length and its elements, a fixed array its elements alone. The type names on the wire
//! (`geometry_msgs::msg::dds_::Twist_`) are made by `ros2_client::MessageTypeName` from [`TypeName`].
//!
//! ROS 2 has no code generation without a ROS installation, and the bridge needs ten types, so they are written
//! out; `tests/tests/robot_standin_ros2.py` declares the same types for Eclipse Cyclone DDS, an independent
//! implementation, and the chain test checks that the two agree on every message.

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A message's ROS 2 package and type name.
pub trait TypeName {
    const PACKAGE: &'static str;
    const NAME: &'static str;
}

macro_rules! ros2_message {
    ($type:ty, $package:literal, $name:literal) => {
        impl TypeName for $type {
            const PACKAGE: &'static str = $package;
            const NAME: &'static str = $name;
        }
        impl ros2_client::Message for $type {}
    };
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn seconds(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }

    /// The time `seconds` after the epoch of its clock (the nanoseconds rounded down).
    pub fn from_seconds(seconds: f64) -> Self {
        let sec = seconds.floor();
        let nanosec = ((seconds - sec) * 1e9).floor().clamp(0.0, 999_999_999.0);
        Self {
            sec: sec as i32,
            nanosec: nanosec as u32,
        }
    }
}

/// `std_msgs/msg/Header` (ROS 2 dropped ROS 1's `seq`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
pub type Vector3 = Point;

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}
ros2_message!(Twist, "geometry_msgs", "Twist");

/// The `float64[36]` covariance of `PoseWithCovariance` and `TwistWithCovariance`: a fixed array, so no length
/// on the wire (serde's arrays stop at 32 elements, hence the hand-written impls).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut tuple = serializer.serialize_tuple(36)?;
        for v in &self.0 {
            tuple.serialize_element(v)?;
        }
        tuple.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Elements;
        impl<'de> Visitor<'de> for Elements {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut values = [0.0; 36];
                for (i, v) in values.iter_mut().enumerate() {
                    *v = seq.next_element()?.ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(values))
            }
        }
        deserializer.deserialize_tuple(36, Elements)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}
ros2_message!(Odometry, "nav_msgs", "Odometry");

/// `sensor_msgs/msg/JointState`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}
ros2_message!(JointState, "sensor_msgs", "JointState");

/// `sensor_msgs/msg/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}
ros2_message!(LaserScan, "sensor_msgs", "LaserScan");

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}
ros2_message!(PoseStamped, "geometry_msgs", "PoseStamped");

/// `geometry_msgs/msg/PointStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    pub header: Header,
    pub point: Point,
}
ros2_message!(PointStamped, "geometry_msgs", "PointStamped");

/// `rosgraph_msgs/msg/Clock`: a simulator's time on `/clock`, for `use_sim_time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}
ros2_message!(Clock, "rosgraph_msgs", "Clock");

#[cfg(test)]
mod tests {
    use super::*;

    fn cdr<T: Serialize>(value: &T) -> String {
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(value).unwrap();
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn decode<T: serde::de::DeserializeOwned>(hex: &str) -> T {
        let bytes: Vec<u8> = (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
        cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(&bytes).unwrap().0
    }

    // Each expected encoding is what Eclipse Cyclone DDS (the `cyclonedds` Python package, with the types of
    // tests/tests/robot_standin_ros2.py) serialises for the same message, its 4-byte encapsulation header
    // (CDR little endian) removed: strings, sequences, and the alignment of f32 and f64 after them.
    const JOINT_STATE: &str = "01000000020000000100000000000000020000000200000061000000030000006263000001000000\
                               000000000000e03f0000000000000000";
    const POSE_STAMPED: &str = "0300000004000000050000006f646f6d0000000000000000000000000000f43f0000000000000000\
                                000000000000000000000000000000000000000000000000000000000000e03f000000000000f03f";
    const LASER_SCAN: &str = "0500000006000000060000006c61736572000000000040c0000000000000003f0000000000000000\
                              0000000000008040020000000000803f0000807f00000000";

    #[test]
    fn messages_encode_as_cyclone_dds_encodes_them() {
        let joints = JointState {
            header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: String::new() },
            name: vec!["a".into(), "bc".into()],
            position: vec![0.5],
            ..Default::default()
        };
        assert_eq!(cdr(&joints), JOINT_STATE);
        assert_eq!(decode::<JointState>(JOINT_STATE), joints);
        let mut pose = PoseStamped {
            header: Header { stamp: Time { sec: 3, nanosec: 4 }, frame_id: "odom".into() },
            ..Default::default()
        };
        pose.pose.position.x = 1.25;
        pose.pose.orientation.z = 0.5;
        assert_eq!(cdr(&pose), POSE_STAMPED);
        assert_eq!(decode::<PoseStamped>(POSE_STAMPED), pose);
        let scan = LaserScan {
            header: Header { stamp: Time { sec: 5, nanosec: 6 }, frame_id: "laser".into() },
            angle_min: -3.0,
            angle_increment: 0.5,
            range_max: 4.0,
            ranges: vec![1.0, f32::INFINITY],
            ..Default::default()
        };
        assert_eq!(cdr(&scan), LASER_SCAN);
        assert_eq!(decode::<LaserScan>(LASER_SCAN), scan);
    }

    #[test]
    fn a_covariance_is_36_values_without_a_length() {
        let mut odometry = Odometry::default();
        odometry.pose.covariance.0[35] = 2.0;
        let hex = cdr(&odometry.pose);
        // Pose (7 f64) then the 36 values: no sequence length between them.
        assert_eq!(hex.len(), 2 * 8 * (7 + 36));
        assert_eq!(decode::<PoseWithCovariance>(&hex), odometry.pose);
    }

    #[test]
    fn time_round_trips_through_seconds() {
        let t = Time::from_seconds(12.25);
        assert_eq!(t, Time { sec: 12, nanosec: 250_000_000 });
        assert!((t.seconds() - 12.25).abs() < 1e-12);
        assert_eq!(Time::from_seconds(-0.5), Time { sec: -1, nanosec: 500_000_000 });
    }
}
