//! `shoal schema`: print message definitions, so clients in other languages can be written
//! without reading Rust.

use anyhow::{Result, bail};
use shoal_protocol::{
    Coefficients, Depth, Dvl, Estimate, EstimatorStatistics, GroundTruth, Heading, Imu, Innovation,
    Message, Odometry, PositionFix, ReferencePath, ThrusterState, VehicleStatistics,
    ros2_type_name, schema_text,
};

/// Arguments of `shoal schema`.
#[derive(clap::Args)]
pub struct SchemaArgs {
    /// Message type (`Imu`, `shoal_msgs/Imu` or `shoal_msgs/msg/Imu`). Without it, list all.
    r#type: Option<String>,
}

/// The full schema of every top-level message type.
fn schemas() -> Vec<(&'static str, &'static str)> {
    fn entry<M: Message>() -> (&'static str, &'static str) {
        (M::MSG_PATH, schema_text::<M>())
    }
    vec![
        entry::<Imu>(),
        entry::<Dvl>(),
        entry::<Depth>(),
        entry::<Heading>(),
        entry::<PositionFix>(),
        entry::<ThrusterState>(),
        entry::<GroundTruth>(),
        entry::<ReferencePath>(),
        entry::<Estimate>(),
        entry::<Innovation>(),
        entry::<Odometry>(),
        entry::<Coefficients>(),
        entry::<VehicleStatistics>(),
        entry::<EstimatorStatistics>(),
    ]
}

pub fn run(args: &SchemaArgs) -> Result<()> {
    let all = schemas();
    let Some(wanted) = &args.r#type else {
        for (path, _) in &all {
            println!("{}", ros2_type_name(path));
        }
        return Ok(());
    };
    let wanted = wanted.replace("/msg/", "/");
    let found = all
        .iter()
        .find(|(path, _)| *path == wanted || path.rsplit('/').next() == Some(wanted.as_str()));
    match found {
        Some((_, text)) => {
            print!("{text}");
            Ok(())
        }
        None => {
            let known: Vec<_> = all.iter().map(|(p, _)| *p).collect();
            bail!(
                "unknown message type {wanted:?}; known: {}",
                known.join(", ")
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use shoal_protocol::{Telemetry, TelemetryKind};

    use super::*;

    /// Every type Shoal writes (each kind of record `shoal_protocol::LogEntry` reads back)
    /// has its definition here.
    #[test]
    fn every_type_shoal_writes_is_listed() {
        let listed: Vec<&str> = schemas().iter().map(|(p, _)| *p).collect();
        let written = TelemetryKind::ALL
            .iter()
            .map(|&k| Telemetry::msg_path(k))
            .chain([
                GroundTruth::MSG_PATH,
                ReferencePath::MSG_PATH,
                Estimate::MSG_PATH,
                Innovation::MSG_PATH,
                Coefficients::MSG_PATH,
                VehicleStatistics::MSG_PATH,
                EstimatorStatistics::MSG_PATH,
            ]);
        for path in written {
            assert!(listed.contains(&path), "{path} missing from `shoal schema`");
        }
    }
}
