//! FNV-1a, the one hash in Shoal whose values must never change: it places vehicles on
//! workers (live and in replay) and derives the simulator's random streams from their
//! names, so a seeded run gives the same bytes on any machine and in any release. Written
//! out because std's hashers promise no stability and the crates that do add nothing to
//! eight lines.

/// FNV-1a (64 bit) of `bytes`.
pub fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The shard (of `shards`) of a vehicle: the same id always lands on the same one.
pub fn shard_of(vehicle: &str, shards: usize) -> usize {
    (fnv1a(vehicle.bytes()) % shards.max(1) as u64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values_and_a_stable_spread() {
        // Reference values of FNV-1a 64.
        assert_eq!(fnv1a(*b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(*b"foobar"), 0x8594_4171_f739_67e8);
        let mut counts = [0usize; 4];
        for i in 0..1000 {
            counts[shard_of(&format!("rov{i}"), 4)] += 1;
        }
        assert!(counts.iter().all(|&c| c > 150), "{counts:?}");
        assert_eq!(shard_of("rov1", 1), 0);
        assert_eq!(shard_of("rov1", 0), 0);
    }
}
