//! The `.msg` definitions in `protocol/msg/`, embedded at compile time, and the MCAP
//! `ros2msg` schema text built from them (the message's own definition followed by every
//! type it depends on, each under a `MSG: package/Name` line after a line of 80 `=`, the
//! layout rosbag2 writes and Foxglove and `mcap-ros2-support` read).

use std::collections::HashMap;
use std::sync::OnceLock;

use crate::codec::Message;

macro_rules! msg_files {
    ($($pkg:literal / $name:literal),* $(,)?) => {
        &[$((concat!($pkg, "/", $name), include_str!(concat!("../msg/", $pkg, "/", $name, ".msg")))),*]
    };
}

/// Every `.msg` file: (`package/Name`, text).
pub const MSG_DEFINITIONS: &[(&str, &str)] = msg_files![
    "builtin_interfaces" / "Time",
    "std_msgs" / "Header",
    "geometry_msgs" / "Vector3",
    "geometry_msgs" / "Point",
    "geometry_msgs" / "Quaternion",
    "geometry_msgs" / "Pose",
    "geometry_msgs" / "PoseWithCovariance",
    "geometry_msgs" / "Twist",
    "geometry_msgs" / "TwistWithCovariance",
    "nav_msgs" / "Odometry",
    "shoal_msgs" / "MsgHeader",
    "shoal_msgs" / "Imu",
    "shoal_msgs" / "Dvl",
    "shoal_msgs" / "Depth",
    "shoal_msgs" / "Heading",
    "shoal_msgs" / "PositionFix",
    "shoal_msgs" / "ThrusterState",
    "shoal_msgs" / "GroundTruth",
    "shoal_msgs" / "ReferencePath",
    "shoal_msgs" / "Estimate",
    "shoal_msgs" / "Coefficients",
    "shoal_msgs" / "Innovation",
    "shoal_msgs" / "VehicleStatistics",
    "shoal_msgs" / "EstimatorStatistics",
];

/// The `.msg` text of `package/Name`, if it is one of ours.
pub fn msg_definition(msg_path: &str) -> Option<&'static str> {
    MSG_DEFINITIONS
        .iter()
        .find(|(path, _)| *path == msg_path)
        .map(|(_, text)| *text)
}

/// The ROS 2 type name (`package/msg/Name`) that MCAP channels and ROS tools use.
pub fn ros2_type_name(msg_path: &str) -> String {
    match msg_path.split_once('/') {
        Some((pkg, name)) => format!("{pkg}/msg/{name}"),
        None => msg_path.to_owned(),
    }
}

/// The complex (non-primitive) field types a `.msg` text refers to, in order of appearance.
pub fn referenced_types(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        let ty = ty.split('[').next().unwrap_or(ty);
        if ty.contains('/') && !out.contains(&ty) {
            out.push(ty);
        }
    }
    out
}

/// The full `ros2msg` schema text of `M`, computed once per type and cached.
pub fn schema_text<M: Message>() -> &'static str {
    schema_text_for(M::MSG_PATH)
        .expect("every Message type has a .msg file in MSG_DEFINITIONS (checked by a test)")
}

/// The full `ros2msg` schema text of `package/Name`, if it is one of ours.
pub fn schema_text_for(msg_path: &str) -> Option<&'static str> {
    static CACHE: OnceLock<HashMap<&'static str, String>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| {
        MSG_DEFINITIONS
            .iter()
            .map(|(path, _)| (*path, build_schema(path)))
            .collect()
    });
    cache.get(msg_path).map(String::as_str)
}

fn build_schema(msg_path: &str) -> String {
    let mut deps: Vec<&str> = Vec::new();
    let mut stack: Vec<&str> = referenced_types(msg_definition(msg_path).unwrap_or(""));
    stack.reverse();
    while let Some(dep) = stack.pop() {
        if deps.contains(&dep) {
            continue;
        }
        deps.push(dep);
        let mut inner = referenced_types(msg_definition(dep).unwrap_or(""));
        inner.reverse();
        stack.extend(inner);
    }
    let mut out = msg_definition(msg_path).unwrap_or("").trim_end().to_owned();
    out.push('\n');
    for dep in deps {
        out.push_str(&"=".repeat(80));
        out.push_str("\nMSG: ");
        out.push_str(dep);
        out.push('\n');
        out.push_str(msg_definition(dep).unwrap_or("").trim_end());
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_referenced_type_is_defined() {
        for (path, text) in MSG_DEFINITIONS {
            for dep in referenced_types(text) {
                assert!(
                    msg_definition(dep).is_some(),
                    "{path} refers to {dep}, which has no .msg file"
                );
            }
        }
    }

    #[test]
    fn schema_lists_transitive_dependencies_once() {
        let s = build_schema("shoal_msgs/Estimate");
        for dep in [
            "shoal_msgs/MsgHeader",
            "builtin_interfaces/Time",
            "nav_msgs/Odometry",
            "std_msgs/Header",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(
                s.matches(&format!("\nMSG: {dep}\n")).count(),
                1,
                "{dep} in\n{s}"
            );
        }
        assert!(s.starts_with("# One filter's state estimate"));
    }

    #[test]
    fn constants_and_arrays_parse_as_types() {
        let text = "uint8 A=0\nfloat64[9] c\ngeometry_msgs/Point[] p # x\n";
        assert_eq!(referenced_types(text), vec!["geometry_msgs/Point"]);
    }

    #[test]
    fn ros2_names() {
        assert_eq!(ros2_type_name("shoal_msgs/Imu"), "shoal_msgs/msg/Imu");
    }
}
