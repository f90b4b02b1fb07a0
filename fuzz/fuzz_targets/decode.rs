//! Throws arbitrary bytes at every decoder and every key parser: they must return, not panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shoal_protocol::{
    Coefficients, Estimate, EstimatorStatistics, GroundTruth, Odometry, ReferencePath,
    TelemetryKind, Telemetry, VehicleStatistics, decode, keys,
};

fuzz_target!(|data: &[u8]| {
    for kind in TelemetryKind::ALL {
        if let Ok(msg) = Telemetry::decode(kind, data) {
            // Whatever decodes must re-encode (it passed validation).
            let mut buf = Vec::new();
            msg.encode_into(&mut buf).expect("a decoded message re-encodes");
        }
    }
    let _ = decode::<Estimate>(data);
    let _ = decode::<Coefficients>(data);
    let _ = decode::<ReferencePath>(data);
    let _ = decode::<GroundTruth>(data);
    let _ = decode::<EstimatorStatistics>(data);
    let _ = decode::<VehicleStatistics>(data);
    let _ = decode::<Odometry>(data);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = keys::parse(text);
    }
});
